"""Ctrl-C and SIGTERM during a Ray run (issue 15's untested Ray interrupts).

``heliturn regress --executor ray`` starts Ray itself here. The signal goes
to the parent only, as ``timeout``, systemd and CI cancellation send it. It
must end within seconds with the CLI's interrupt exit code, keep the runs
whose results had come back (reports marked incomplete), and leave none of
the Ray processes it started (GCS, raylet, agents, workers) behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from tests.test_signals import sigint_default

ROOT = Path(__file__).resolve().parents[1]
RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}  # loopback only, no report


def ray_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), RERUN_ANALYTICS="0", RERUN_TELEMETRY_ENABLED="false",
               MPLBACKEND="Agg", CI="1", **RAY_ENV)
    env.pop("RAY_ADDRESS", None)
    env.update(extra)
    return env


def descendants(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def alive(procs: list[psutil.Process]) -> list[psutil.Process]:
    out = []
    for p in procs:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:  # is_running checks the pid was not reused
                out.append(p)
        except psutil.Error:
            pass
    return out


def names(procs: list[psutil.Process]) -> list[str]:
    out = []
    for p in procs:
        try:
            out.append(p.name())
        except psutil.Error:
            pass
    return out


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: signal.Signals(s).name)
def test_ray_regress_stops_keeps_what_finished_and_leaves_no_ray_process(sig, tmp_path):
    pytest.importorskip("ray")
    runs, summary, junit = tmp_path / "runs", tmp_path / "s.json", tmp_path / "j.xml"
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "regress", "--executor", "ray", "--workers", "2",
                             "--quiet", "--record-dir", str(runs), "--json", str(summary), "--junit", str(junit)],
                            cwd=tmp_path, env=ray_env(), start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=sigint_default)
    seen: dict[int, psutil.Process] = {}
    try:
        t_end = time.monotonic() + 180
        # a run's recording is written when it ends: 5 of them mean one actor has finished 3 runs, and so
        # at least its first batch has come back to the parent
        while time.monotonic() < t_end and proc.poll() is None and len(list(runs.glob("*.rrd"))) < 5:
            for p in descendants(proc.pid):
                seen.setdefault(p.pid, p)
            time.sleep(0.05)
        for p in descendants(proc.pid):
            seen.setdefault(p.pid, p)
        assert proc.poll() is None, f"the suite ended before the signal: {proc.communicate()[1][-800:]}"
        started = names(list(seen.values()))
        assert "raylet" in started and "gcs_server" in started, started  # Ray was started by heliturn itself
        assert any(n.startswith("ray::") for n in started), started  # with its workers
        t0 = time.monotonic()
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=60)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    t_end = time.monotonic() + 10.0
    while alive(list(seen.values())) and time.monotonic() < t_end:
        time.sleep(0.1)
    survivors = alive(list(seen.values()))
    for p in survivors:  # leave nothing behind on the test machine either
        p.kill()
    assert not survivors, f"Ray processes alive 10 s after {signal.Signals(sig).name}: {names(survivors)}"
    assert proc.returncode == 130, err
    assert elapsed < 10.0, f"{elapsed:.1f} s to stop"  # a few seconds: the actors are killed, Ray is shut down
    assert "interrupted" in err
    got = json.loads(summary.read_text())
    assert got["incomplete"] is True and 1 <= got["total"] < got["planned"], got
    assert "incomplete" in junit.read_text()

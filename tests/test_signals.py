"""Kill each long command with each signal; nothing may survive it (issue 15, class 2).

Each command runs in its own session (process group) so that survivors can
be found by group. The signal goes to the parent only, as ``timeout``,
systemd and CI cancellation send it. After the parent has gone, no process
of the group may be alive and no UDP socket it held may still be bound.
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

ROOT = Path(__file__).resolve().parents[1]
SIGNALS = [signal.SIGINT, signal.SIGTERM, signal.SIGKILL]


def _alive_in_group(pgid: int) -> list[psutil.Process]:
    out = []
    for p in psutil.process_iter(["status"]):
        try:
            if os.getpgid(p.pid) == pgid and p.info["status"] != psutil.STATUS_ZOMBIE:
                out.append(p)
        except (ProcessLookupError, psutil.Error):
            pass
    return out


def _socket_inodes(procs: list[psutil.Process]) -> set[str]:
    inodes = set()
    for p in procs:
        try:
            for fd in os.listdir(f"/proc/{p.pid}/fd"):
                link = os.readlink(f"/proc/{p.pid}/fd/{fd}")
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            pass
    return inodes


def _bound_udp_inodes() -> set[str]:
    inodes = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        inodes.update(line.split()[9] for line in lines if len(line.split()) > 9)
    return inodes


def sigint_default() -> None:
    """preexec_fn: the child takes SIGINT as a terminal's Ctrl-C would reach it. A test runner started in the
    background (``cmd &``, nohup) ignores SIGINT, its children inherit that, and Python then installs no
    KeyboardInterrupt handler: the SIGINT cases would test nothing."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _spawn(argv: list[str], cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), RERUN_ANALYTICS="0", RERUN_TELEMETRY_ENABLED="false",
               MPLBACKEND="Agg")
    return subprocess.Popen([sys.executable, "-m", "harness.cli", *argv], cwd=cwd, env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=sigint_default)


def _wait_children(proc: subprocess.Popen, n: int, timeout_s: float = 120.0) -> list[psutil.Process]:
    parent = psutil.Process(proc.pid)
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        kids = [k for k in parent.children() if k.status() != psutil.STATUS_ZOMBIE]
        if len(kids) >= n:
            return kids
        if proc.poll() is not None:
            break
        time.sleep(0.005)
    out, err = proc.communicate(timeout=30)
    pytest.fail(f"the command never had {n} child process(es) (exit {proc.returncode}): {err[-800:]}")


def _kill_and_check(proc: subprocess.Popen, sig: int, settle_s: float = 5.0) -> tuple[int, str, float]:
    pgid = proc.pid
    t_end = time.monotonic() + 60.0
    held: set[str] = set()
    while not held and time.monotonic() < t_end and proc.poll() is None:  # until the run is flying
        held = _socket_inodes(_alive_in_group(pgid)) & _bound_udp_inodes()
        time.sleep(0.002)
    assert held, "the run held no UDP socket: the test would prove nothing"
    t0 = time.monotonic()
    os.kill(proc.pid, sig)
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(pgid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"the parent did not end within 30 s of {signal.Signals(sig).name}")
    elapsed = time.monotonic() - t0
    t_end = time.monotonic() + settle_s
    while _alive_in_group(pgid) and time.monotonic() < t_end:
        time.sleep(0.05)
    survivors = _alive_in_group(pgid)
    for p in survivors:  # leave nothing behind on the test machine either
        p.kill()
    assert not survivors, f"alive {settle_s} s after {signal.Signals(sig).name}: {[p.cmdline() for p in survivors]}"
    assert not (held & _bound_udp_inodes()), "UDP sockets of the run are still bound"
    return proc.returncode, err, elapsed


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_fly_fc_process_leaves_nothing_behind(sig, tmp_path):
    # a long loop (400 Hz, a 180 deg turn) so that the flight-control child is caught alive; a watchdog
    # longer than the wait below, so that only dying with the parent can end the child in time
    tlog, rrd = tmp_path / "run.tlog", tmp_path / "run.rrd"
    tlog.write_bytes(b"an earlier run's tlog")
    rrd.write_bytes(b"an earlier run's recording")
    proc = _spawn(["fly", "--heading-change-deg", "180", "--airspeed-kt", "60", "--control-hz", "400",
                   "--fc-process", "--watchdog-s", "30", "--tlog", str(tlog), "--save", str(rrd)], tmp_path)
    _wait_children(proc, 1)
    rc, err, _ = _kill_and_check(proc, sig)
    if sig == signal.SIGKILL:  # nothing could be renamed into place: the earlier files are whole
        assert rc == -signal.SIGKILL
        assert tlog.read_bytes() == b"an earlier run's tlog" and rrd.read_bytes() == b"an earlier run's recording"
        return
    assert rc == 130 and "interrupted" in err and str(tlog) in err
    from harness.recording import verify_rrd

    data = tlog.read_bytes()  # what was flown (8-byte time, then a MAVLink 2 packet), replacing the earlier run's
    assert len(data) > 100 and data[8] == 0xFD
    ok, out = verify_rrd(rrd)
    assert ok, out


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_regress_workers_stop_on_every_signal_and_stale_reports_go(sig, tmp_path):
    junit, summary = tmp_path / "j.xml", tmp_path / "s.json"
    junit.write_text("<testsuites><testsuite name='an earlier run'/></testsuites>")
    summary.write_text('{"total": 99, "passed": 99, "failed": 0}')
    proc = _spawn(["regress", "--workers", "2", "--quiet", "--junit", str(junit), "--json", str(summary),
                   "--filter", "*"], tmp_path)
    _wait_children(proc, 2)
    rc, err, elapsed = _kill_and_check(proc, sig)
    if sig == signal.SIGKILL:
        assert rc == -signal.SIGKILL
        assert not junit.exists() and not summary.exists()  # never an earlier run's report as this run's
        return
    assert rc == 130, err
    assert elapsed < 5.0  # about a second; slack for a loaded 2-core machine
    got = json.loads(summary.read_text())
    assert got["incomplete"] is True and got["planned"] > got["total"]
    assert "incomplete" in junit.read_text()


def _weights(tmp_path: Path) -> Path:
    w = tmp_path / "w.toml"
    w.write_text('[weights]\nwt = 10.0\nws = 1.0\n\n[provenance]\naircraft = "ah1s"\n')
    return w


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_validate_workers_stop_on_every_signal(sig, tmp_path):
    report = tmp_path / "report"
    report.mkdir()
    (report / "report.md").write_text("GO (an earlier run)")
    proc = _spawn(["validate", str(_weights(tmp_path)), "--workers", "2", "--quiet", "--report", str(report)],
                  tmp_path)
    _wait_children(proc, 2)
    rc, err, elapsed = _kill_and_check(proc, sig)
    assert not (report / "report.md").exists()  # an earlier go/no-go never stays as this run's
    if sig == signal.SIGKILL:
        assert rc == -signal.SIGKILL
        return
    assert rc == 130 and elapsed < 5.0, err
    assert json.loads((report / "incomplete.json").read_text())["incomplete"] is True


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope
    from tuning.demos import generate_self_set

    planner = TurnPlanner(load_envelope("ah1s"), 60)
    ds = generate_self_set([Weights.from_log10_ratio(r) for r in (0.8, 1.0, 1.2)], TurnRequest(70, 90), planner,
                           name="signals")
    return ds.save(tmp_path_factory.mktemp("demos") / "demos.json")


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_tune_flown_workers_stop_on_every_signal(sig, tmp_path, demos):
    good = tmp_path / "weights.toml"
    good.write_bytes(b"# the good learned weights\n")
    proc = _spawn(["tune", str(demos), "--source", "flown", "--seeds", "2", "-o", str(good)], tmp_path)
    _wait_children(proc, 2)
    rc, err, elapsed = _kill_and_check(proc, sig)
    assert good.read_bytes() == b"# the good learned weights\n"
    if sig == signal.SIGKILL:
        assert rc == -signal.SIGKILL
        return
    assert rc == 130 and "interrupted" in err and elapsed < 5.0, err


@pytest.mark.slow
def test_interrupted_flown_tune_keeps_its_finished_iterations(tmp_path, demos):
    """Ctrl-C after the first iteration: the weights file is left alone and the iterations so far are
    written beside it, marked incomplete (exit 130)."""
    good = tmp_path / "weights.toml"
    good.write_bytes(b"# the good learned weights\n")
    proc = _spawn(["tune", str(demos), "--source", "flown", "--seeds", "2", "-o", str(good)], tmp_path)
    t_end = time.monotonic() + 180
    while time.monotonic() < t_end:  # wait for the first iteration's progress line
        line = proc.stdout.readline()
        if "iteration 0" in line or not line:
            break
    assert "iteration 0" in line, "the tuner never finished an iteration"
    rc, err, _ = _kill_and_check(proc, signal.SIGINT)
    assert rc == 130 and good.read_bytes() == b"# the good learned weights\n", err
    (partial,) = tmp_path.glob("weights.*incomplete.json")
    doc = json.loads(partial.read_text())
    assert doc["incomplete"] is True and len(doc["iterations"]) >= 1 and "log10_ratio" in doc["iterations"][0]
    assert str(partial) in err

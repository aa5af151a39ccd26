"""Every remaining output is replaced atomically: baselines, JUnit and JSON reports, tlogs, recordings
(issue 15, class 3). A kill at the first write and a full disk both leave the previous file byte for byte."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PREVIOUS = b"the previous file, byte for byte\n"

# name -> (target file name, code writing it; ``target`` is the path)
WRITERS = {
    "baseline": ("baseline.json", "from harness.ci import reporting\n"
                                  "reporting.write_json({'format': 'heliturn-baseline', 'scenarios': {}}, target)"),
    "junit": ("j.xml", "from harness.ci import reporting\n"
                       "from harness.ci.reporting import Outcome\n"
                       "reporting.write_junit([Outcome(name='a', scenario='a.toml', seed=1)], target)"),
    "summary": ("s.json", "from harness.ci import reporting\nreporting.write_json({'total': 0}, target)"),
    "tlog": ("run.tlog", "from harness.sim.tlog import TlogWriter\n"
                         "w = TlogWriter(target)\nw.write(1, b'\\xfd' + bytes(20))\nw.close()"),
    "recording": ("run.rrd", "import rerun as rr\nfrom harness.recording import Recorder\n"
                             "with Recorder.open(save_path=target) as rec:\n"
                             "    rec._log('x', rr.TextDocument('new'))\n"),
}


def _script(code: str, target: Path, fault: str) -> str:
    """``fault``: 'kill' (SIGKILL at the first fsync, i.e. after the data went out, before the rename) or
    'enospc' (the disk is full when the data is flushed)."""
    return textwrap.dedent(f"""
        import errno, os, signal, sys
        sys.path.insert(0, {str(ROOT)!r})
        target = {str(target)!r}
        def fault(fd):
            if {fault!r} == 'kill':
                os.kill(os.getpid(), signal.SIGKILL)
            raise OSError(errno.ENOSPC, 'No space left on device')
        os.fsync = fault
    """) + code + "\n"


@pytest.mark.parametrize("fault", ["kill", "enospc"])
@pytest.mark.parametrize("writer", list(WRITERS))
def test_the_previous_file_survives_a_kill_or_a_full_disk(writer, fault, tmp_path):
    name, code = WRITERS[writer]
    target = tmp_path / name
    target.write_bytes(PREVIOUS)
    env = dict(os.environ, RERUN_ANALYTICS="0", RERUN_TELEMETRY_ENABLED="false", CI="1")
    res = subprocess.run([sys.executable, "-c", _script(code, target, fault)], capture_output=True, text=True,
                         env=env, timeout=120)
    if fault == "kill":
        assert res.returncode == -9, res.stderr
    else:
        assert res.returncode == 1 and "No space left" in res.stderr
        assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # no temporary file left behind
    assert target.read_bytes() == PREVIOUS


@pytest.mark.parametrize("writer", list(WRITERS))
def test_without_a_fault_the_file_is_replaced(writer, tmp_path):
    name, code = WRITERS[writer]
    target = tmp_path / "new folder" / name  # parent folders are made, for every output alike
    res = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(ROOT)!r}); "
                          f"target = {str(target)!r}\n" + code], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, RERUN_ANALYTICS="0", RERUN_TELEMETRY_ENABLED="false", CI="1"))
    assert res.returncode == 0, res.stderr
    assert target.stat().st_size > 0
    assert sorted(p.name for p in target.parent.iterdir()) == [name]


def test_a_bad_tlog_path_is_named_before_any_work(tmp_path, capsys):
    from tests.clihelp import run_cli

    rc, out, err = run_cli(["fly", "--heading-change-deg", "90", "--airspeed-kt", "70", "--tlog", str(tmp_path)],
                           capsys)
    assert rc == 2 and "--tlog path is a folder" in err and out == ""


def test_enospc_error_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    """A full disk during ``regress --json``'s write: one line naming the cause, exit 2, the old file kept."""
    from harness.ci import reporting
    from harness.cli import _is_user_error

    target = tmp_path / "s.json"
    target.write_bytes(PREVIOUS)

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as info:
        reporting.write_json({"total": 1}, target)
    assert _is_user_error(info.value)
    assert target.read_bytes() == PREVIOUS

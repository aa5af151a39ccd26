"""Outputs are replaced atomically: a kill or a full disk during a write leaves the previous file intact."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from planner.atomic import OutputPathError, atomic_write, check_output_path, write_text
from tests.clihelp import run_cli

ROOT = Path(__file__).resolve().parents[1]


def test_replaces_whole_and_makes_parent_folders(tmp_path):
    target = tmp_path / "a" / "b" / "w.toml"
    write_text(target, "first")
    write_text(target, "second")
    assert target.read_text() == "second"
    assert [p.name for p in target.parent.iterdir()] == ["w.toml"]


def test_a_kill_during_the_write_keeps_the_previous_file(tmp_path):
    target = tmp_path / "weights.toml"
    target.write_bytes(b"previous learned weights\n")
    code = ("import os, signal, sys; sys.path.insert(0, sys.argv[2]);"
            "from planner.atomic import atomic_write\n"
            "with atomic_write(sys.argv[1]) as fh:\n"
            "    fh.write('half of the new '); fh.flush(); os.kill(os.getpid(), signal.SIGKILL)\n")
    res = subprocess.run([sys.executable, "-c", code, str(target), str(ROOT)], capture_output=True)
    assert res.returncode == -9
    assert target.read_bytes() == b"previous learned weights\n"


def test_a_full_disk_keeps_the_previous_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "demos.json"
    target.write_bytes(b'{"previous": true}')

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space left"):
        with atomic_write(target) as fh:
            fh.write("x" * 1000)
    assert target.read_bytes() == b'{"previous": true}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.json"]


def test_bad_output_paths_are_named_before_any_work(tmp_path, capsys):
    with pytest.raises(OutputPathError, match="is a folder"):
        check_output_path(tmp_path)
    rc, out, err = run_cli(["plan", "--heading-change-deg", "90", "--airspeed-kt", "60", "--wt", "10", "--ws", "990",
                            "-o", str(tmp_path)], capsys)
    assert rc == 2 and str(tmp_path) in err and "folder" in err and out == ""
    (tmp_path / "log.tlog").write_bytes(b"")
    rc, out, err = run_cli(["extract", str(tmp_path / "log.tlog"), "-o", "d.json", "--save", str(tmp_path)], capsys)
    assert rc == 2 and "--save path is a folder" in err


def test_a_tune_that_does_not_converge_leaves_the_weights_file_alone(tmp_path, capsys):
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope
    from tuning.demos import generate_self_set

    req = TurnRequest(airspeed_kt=60, heading_change_deg=90)
    planner = TurnPlanner(load_envelope("ah1s"), 60)
    # every turn on the roll-rate bound: no ratio is identifiable, the tuner cannot converge
    ds = generate_self_set([Weights.from_log10_ratio(6.0)] * 3, req, planner, name="saturated")
    demos = ds.save(tmp_path / "demos.json")
    good = tmp_path / "weights.toml"
    good.write_bytes(b"# the good learned weights\n")
    rc, out, err = run_cli(["tune", str(demos), "-o", str(good)], capsys)
    assert rc == 1
    assert good.read_bytes() == b"# the good learned weights\n"
    beside = tmp_path / "weights.not-converged.toml"
    assert beside.exists() and "converged = false" in beside.read_text()
    assert "did not converge" in err and str(beside) in err

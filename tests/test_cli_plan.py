"""`heliturn plan` and `heliturn table1` through main(argv)."""

from __future__ import annotations

import json

import pytest

from harness.cli import main
from tests.clihelp import run_cli


def test_plan_json_keys(capsys):
    rc = main(["plan", "--heading-change-deg", "90", "--airspeed-kt", "60", "--wt", "10", "--ws", "990", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("success", "upsilon_deg_s", "delta_psi_deg", "duration_s", "length_m", "max_bank_deg",
                "max_roll_rate_deg_s", "solve_time_ms", "iterations"):
        assert key in out, key
    assert out["success"] is True
    assert out["delta_psi_deg"] == pytest.approx(90.0, abs=0.1)


def test_plan_human_summary_and_output_file(tmp_path, capsys):
    path = tmp_path / "plan.json"
    rc = main(["plan", "--heading-change-deg", "-45", "--airspeed-kt", "70", "--wt", "970", "--ws", "30",
               "-o", str(path)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "upsilon" in text and "max bank" in text and str(path) in text
    data = json.loads(path.read_text())
    assert len(data["trajectory"]["t"]) == 101
    assert data["summary"]["delta_psi_deg"] == pytest.approx(-45.0, abs=0.1)


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--airspeed-kt", "20"], "airspeed 20 kt is outside"),
        (["--heading-change-deg", "0"], "heading change 0 deg"),
        (["--heading-change-deg", "270"], "heading change 270 deg is out of range"),
        (["--wt", "-1"], "weight w_t must be a finite number >= 0"),
        (["--aircraft", "nosuch"], "unknown aircraft 'nosuch'"),
        (["--nodes", "2"], "nodes must be an integer"),
        (["--airspeed-kt", "fast"], "invalid float value"),
    ],
)
def test_plan_errors_exit_2_one_line(argv, match, capsys):
    base = {"--heading-change-deg": "90", "--airspeed-kt": "60", "--wt": "10", "--ws": "990"}
    base.update(dict(zip(argv[::2], argv[1::2])))
    full = ["plan"] + [x for kv in base.items() for x in kv]
    rc, _, err = run_cli(full, capsys)
    assert rc == 2
    assert match in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_plan_save_writes_a_verified_recording(tmp_path, capsys):
    from harness.recording import verify_rrd

    rrd = tmp_path / "plan.rrd"
    rc, out, err = run_cli(["plan", "--heading-change-deg", "90", "--airspeed-kt", "70", "--wt", "970", "--ws", "30",
                            "--save", str(rrd)], capsys)
    assert rc == 0, err
    ok, msg = verify_rrd(rrd)
    assert ok, msg


def test_table1_json(capsys):
    rc, out, _ = run_cli(["table1", "--json"], capsys)
    assert rc == 0
    data = json.loads(out)
    assert "definition" in data and len(data["sets"]) == 3
    for s in data["sets"]:
        for key in ("name", "true_wt", "true_ws", "learned_wt", "learned_ws", "percentage_error", "planner_solves",
                    "wall_s", "identifiable"):
            assert key in s
        assert s["identifiable"] and s["percentage_error"] < 1.33e-4

"""User errors are one line and exit 2; a bug shows its traceback and exits 3."""

from __future__ import annotations

import numpy as np
import pytest

import harness.cli as cli
from tests.clihelp import run_cli

FLY = ["fly", "--heading-change-deg", "90", "--airspeed-kt", "70"]


def _fly_raising(exc_factory):
    def cmd(args):
        raise exc_factory()
    return cmd


def test_bad_input_is_one_line_and_exit_2(capsys, tmp_path):
    rc, _, err = run_cli([*FLY, "--aircraft", str(tmp_path / "nope.toml")], capsys)
    assert rc == 2 and "unknown aircraft" in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_air_start_outside_the_profile_is_a_user_error(capsys):
    rc, _, err = run_cli(["fly", "--heading-change-deg", "90", "--airspeed-kt", "150", "--json"], capsys)
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("make", [
    lambda: ZeroDivisionError("float division by zero"),
    lambda: KeyError("tau_s"),
])
def test_a_bug_shows_its_traceback_and_exits_3(capsys, monkeypatch, make):
    monkeypatch.setattr(cli, "cmd_fly", _fly_raising(make))
    rc, _, err = run_cli(FLY, capsys)
    assert rc == 3
    assert "Traceback (most recent call last)" in err and "internal error" in err


def test_a_value_error_out_of_numpy_is_a_bug_not_user_input(capsys, monkeypatch):
    def cmd(args):
        return np.zeros(3) + np.zeros(4)  # ValueError: operands could not be broadcast

    monkeypatch.setattr(cli, "cmd_fly", cmd)
    rc, _, err = run_cli(FLY, capsys)
    assert rc == 3 and "broadcast" in err and "Traceback" in err


def test_a_value_error_heliturn_raises_on_purpose_stays_a_user_error(capsys, monkeypatch):
    from harness.ci.executor import run_jobs

    def cmd(args):
        return run_jobs(abs, [1.0], workers=0)

    monkeypatch.setattr(cli, "cmd_fly", cmd)
    rc, _, err = run_cli(FLY, capsys)
    assert rc == 2 and err.strip() == "heliturn fly: error: --workers must be >= 1, got 0"
    assert not cli._is_user_error(ValueError("raised outside heliturn"))  # no traceback from heliturn: not ours


@pytest.mark.slow
def test_fly_states_the_flight_floor_of_its_condition(capsys):
    """A plan gentler than what flight resolves is said to be so (issue 14, section 4)."""
    import json

    rc, out, err = run_cli(FLY + ["--wt", "1", "--ws", "999", "--json"], capsys)  # planned 0.37 deg/s
    res = json.loads(out)
    assert rc == 0 and res["flight_floor_deg_s"] > res["upsilon_planned_deg_s"]
    assert "below the flight floor of ah1s in calm air" in res["flight_floor_note"]
    rc, out, err = run_cli(FLY + ["--wt", "900", "--ws", "100", "--json"], capsys)
    res = json.loads(out)
    assert rc == 0 and res["flight_floor_note"] is None

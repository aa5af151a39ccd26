"""The go / no-go report without flying: what a GO rests on, limits and margins, the criterion, close calls."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.ci.report import close_calls, write_validation_report
from harness.ci.reporting import Outcome
from harness.ci.validate import (DEFAULT_MONTE_CARLO, VERDICT_GO, VERDICT_NOMINAL_PASSED, Agreement, Criterion,
                                 ValidationResult)
from planner import Weights


def _check(name, value, bound, unit, passed=None):
    passed = value <= bound if passed is None else passed
    return {"name": name, "passed": passed, "value": value, "bound": bound, "unit": unit, "message": f"{name} msg"}


def _run(name, seed, airspeed, passed=True):
    checks = [{"name": "exit_status", "passed": True, "value": "completed", "bound": "completed", "unit": "",
               "message": "ok"},
              _check("bank_error_max_deg", 1.5, 4.0, "deg"), _check("sideslip_max_deg", 0.9, 3.0, "deg"),
              _check("altitude_error_max_ft", 3.2, 20.0, "ft"), _check("airspeed_error_max_kt", airspeed, 6.0, "kt"),
              _check("final_heading_error_max_deg", 0.2, 3.0, "deg")]
    return Outcome(name=name, scenario=f"/s/{name.split('#')[0]}.toml", seed=seed, passed=passed, status="completed",
                   checks=checks, failures=[] if passed else ["airspeed error 6.004 kt exceeded bound 6.000 kt"],
                   metrics={"upsilon_flown_deg_s": 13.0})


CRIT = Criterion(rule="|mean - mean| <= eps", upsilon_compared="reconstructed and smoothed", epsilon_sigmas=1.0,
                 epsilon_sigmas_from="w.toml [criterion] epsilon_sigmas", epsilon_floor_fraction=0.05,
                 heading_match_tolerance_deg=15.0)


def _result(tmp_path, outcomes, verdict, mc):
    seeds: dict[str, list[int]] = {}
    for o in outcomes:
        seeds.setdefault(o.name.split("#")[0], []).append(o.seed)
    agreement = Agreement(13.0, len(outcomes), 13.8, 1.8, 1.8, 0.8, True)
    return ValidationResult(go=verdict == VERDICT_GO, reasons=[], outcomes=outcomes, agreement=agreement,
                            report=tmp_path / "report.md", verdict=verdict, monte_carlo=mc, seeds=seeds,
                            criterion=CRIT, epsilon_deg_s=1.8)


def test_report_states_basis_seeds_criterion_and_every_margin(tmp_path):
    runs = [_run("val_a#0", 11, 1.7), _run("val_a#1", 22, 5.9995), _run("val_b#0", 33, 6.004, passed=False)]
    md = write_validation_report(tmp_path, _result(tmp_path, runs, "NO-GO", 2), weights=Weights(900, 100),
                                 weights_file=tmp_path / "w.toml", demo_upsilons_deg_s=[12.0, 13.8, 15.6],
                                 demos=None, demos_path=None)
    text = md.read_text()
    assert text.startswith("# Weights validation: NO-GO")
    assert "2 dispersed runs per scenario (2 scenarios)" in text
    assert "| val_a | 11 22 |" in text and "| val_b | 33 |" in text
    assert "upsilon compared: reconstructed and smoothed" in text
    assert "epsilon: 1 sigma" in text and "from w.toml [criterion] epsilon_sigmas" in text
    for label in ("bank error max [deg]", "sideslip max [deg]", "altitude error max [ft]", "airspeed error max [kt]",
                  "final heading error max [deg]"):
        assert label in text
    assert "1.500 / 4.000 (+2.500)" in text
    assert "5.9995 / 6.0000 (+0.0005)" in text  # a close pass shows how close
    assert "**6.004 / 6.000 (-0.004) FAIL**" in text
    assert "## Close calls" in text and "val_a#1: airspeed error max [kt] 5.9995 within limit 6.0000 by 0.0005 kt" in text
    assert (tmp_path / "margins.png").stat().st_size > 20_000


def test_a_nominal_check_is_never_a_go(tmp_path):
    runs = [_run("val_a", 1, 1.0)]
    res = _result(tmp_path, runs, VERDICT_NOMINAL_PASSED, 0)
    assert not res.go and res.nominal
    text = write_validation_report(tmp_path, res, weights=Weights(900, 100), weights_file=tmp_path / "w.toml",
                                   demo_upsilons_deg_s=None, demos=None, demos_path=None).read_text()
    assert text.startswith("# Weights validation: NOMINAL CHECK PASSED (not a GO: no dispersed runs)")
    assert "a nominal check" in text
    doc = res.to_dict()
    assert doc["verdict"] == "NOMINAL CHECK PASSED" and doc["go"] is False and doc["nominal_check"] is True


def test_json_carries_margins_and_seeds(tmp_path):
    res = _result(tmp_path, [_run("val_a#0", 11, 5.96)], VERDICT_GO, 1)
    doc = res.to_dict()
    [run] = doc["runs"]
    air = next(c for c in run["checks"] if c["name"] == "airspeed_error_max_kt")
    assert air["margin"] == pytest.approx(0.04) and air["bound"] == 6.0
    assert doc["seeds"] == {"val_a": [11]} and doc["criterion"]["epsilon_sigmas"] == 1.0


def test_close_calls_lists_only_near_passes_closest_first():
    runs = [_run("a", 1, 5.9), _run("b", 2, 5.99), _run("c", 3, 4.0), _run("d", 4, 6.5, passed=False)]
    lines = close_calls(runs)
    assert [line.split(":")[0] for line in lines] == ["b", "a"]


def test_cli_default_count_is_validates():
    from harness.cli import VALIDATE_MONTE_CARLO, build_parser

    assert VALIDATE_MONTE_CARLO == DEFAULT_MONTE_CARLO >= 1
    args = build_parser().parse_args(["validate", "w.toml"])
    assert args.monte_carlo == DEFAULT_MONTE_CARLO

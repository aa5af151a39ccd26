"""Judging finished runs against expectations, on synthetic RunResults with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from harness.ci.expect import DemosFormatError, evaluate, load_demo_upsilons
from harness.ci.scenario import Expectations, load_scenario
from harness.sim.types import ExitStatus, RunResult
from scenarios import shipped_dir

RATE_HZ = 50
T_END_S = 40.0
TURN_S = (5.0, 30.0)

FULL = Expectations(
    bank_error_max_deg=3.0, sideslip_max_deg=2.5, altitude_error_max_ft=15.0, airspeed_error_max_kt=5.0,
    cross_track_max_m=30.0, heading_error_max_deg=5.0, bank_error_rms_deg=1.0, sideslip_rms_deg=1.0,
    final_heading_error_max_deg=2.0,
)


def synthetic(status: ExitStatus = ExitStatus.COMPLETED) -> RunResult:
    """A clean run: every error a small sinusoid well inside the FULL corridors."""
    t = np.arange(int(T_END_S * RATE_HZ) + 1) / RATE_HZ
    s = np.sin(2 * np.pi * t / 7.0)
    truth = {
        "t_s": t,
        "in_turn": (t >= TURN_S[0]) & (t <= TURN_S[1]),
        "phi_deg": 25 * s,
        "beta_deg": 0.4 * s,
        "alt_ft": 1000 + 3 * s,
        "airspeed_kt": 70 + s,
        "psi_deg": 90 * t / T_END_S,
        "bank_error_deg": 0.5 * s,
        "altitude_error_ft": 3 * s,
        "airspeed_error_kt": s,
        "cross_track_m": 4 * s,
        "heading_error_deg": 0.8 * s,
    }
    metrics = {"bank_rms_err_deg": 0.35, "sideslip_rms_deg": 0.28, "heading_change_error_deg": 0.3,
               "final_heading_error_deg": -0.3, "upsilon_flown_deg_s": 6.8, "upsilon_planned_deg_s": 6.5}
    return RunResult(status=status, message="", plan=None, truth=truth, metrics=metrics, seed=1)


def by_name(verdict, name):
    [c] = [c for c in verdict.checks if c.name == name]
    return c


def test_clean_run_passes_every_check():
    v = evaluate(FULL, synthetic())
    assert v.passed, v.summary()
    assert [c.name for c in v.checks] == [
        "exit_status", "bank_error_max_deg", "sideslip_max_deg", "altitude_error_max_ft", "airspeed_error_max_kt",
        "cross_track_max_m", "heading_error_max_deg", "bank_error_rms_deg", "sideslip_rms_deg",
        "final_heading_error_max_deg",
    ]
    c = by_name(v, "sideslip_max_deg")
    assert c.value == pytest.approx(0.4, abs=1e-3) and c.bound == 2.5 and c.unit == "deg"
    assert c.first_violation_t_s is None
    assert by_name(v, "final_heading_error_max_deg").value == pytest.approx(0.3)
    json.dumps(v.to_dict())
    assert v.summary() == "PASS (10 checks)"


def test_sideslip_spike_fails_with_value_bound_and_first_time():
    r = synthetic()
    t = r.truth["t_s"]
    beta = r.truth["beta_deg"].copy()
    beta[np.isclose(t, 2.0)] = 9.0  # before turn entry: not judged
    beta[np.isclose(t, 12.34)] = -3.1  # absolute value is judged
    beta[np.isclose(t, 20.0)] = 2.8
    r.truth["beta_deg"] = beta
    v = evaluate(FULL, r)
    assert not v.passed
    [c] = v.failures
    assert c.name == "sideslip_max_deg" and c.value == pytest.approx(3.1) and c.bound == 2.5
    assert c.first_violation_t_s == pytest.approx(12.34)
    assert c.message == "sideslip 3.10 deg exceeded bound 2.50 deg first at t=12.34 s"
    assert v.summary() == "FAIL: sideslip 3.10 deg exceeded bound 2.50 deg first at t=12.34 s"


def test_nan_inside_turn_is_a_violation():
    r = synthetic()
    alt = r.truth["altitude_error_ft"].copy()
    alt[np.isclose(r.truth["t_s"], 7.5)] = np.nan
    r.truth["altitude_error_ft"] = alt
    c = by_name(evaluate(FULL, r), "altitude_error_max_ft")
    assert not c.passed and c.first_violation_t_s == pytest.approx(7.5) and math.isnan(c.value)


def test_missing_truth_series_and_metric_fail_by_name():
    r = synthetic()
    del r.truth["cross_track_m"]
    del r.metrics["sideslip_rms_deg"]
    v = evaluate(FULL, r)
    assert {c.name for c in v.failures} == {"cross_track_max_m", "sideslip_rms_deg"}
    assert by_name(v, "cross_track_max_m").message == "cross-track error: cannot check, result.truth has no key 'cross_track_m'"
    assert by_name(v, "sideslip_rms_deg").message == "sideslip RMS: cannot check, result.metrics has no key 'sideslip_rms_deg'"
    r2 = synthetic()
    del r2.truth["in_turn"]
    assert "no key 'in_turn'" in by_name(evaluate(FULL, r2), "bank_error_max_deg").message


def test_empty_turn_mask_and_shape_mismatch_fail():
    r = synthetic()
    r.truth["in_turn"] = np.zeros_like(r.truth["in_turn"])
    assert by_name(evaluate(FULL, r), "bank_error_max_deg").message == "bank error: cannot check, in_turn marks no samples"
    r = synthetic()
    r.truth["bank_error_deg"] = r.truth["bank_error_deg"][:-1]
    c = by_name(evaluate(FULL, r), "bank_error_max_deg")
    assert not c.passed and "differ in shape" in c.message


def test_unset_expectations_are_not_checked():
    v = evaluate(Expectations(sideslip_max_deg=2.5), synthetic())
    assert [c.name for c in v.checks] == ["exit_status", "sideslip_max_deg"] and v.passed


def test_exit_status_default_completed_and_override():
    v = evaluate(Expectations(), synthetic(ExitStatus.LINK_LOST))
    assert not v.passed
    assert v.checks[0].message == "exit status 'link_lost', expected 'completed'"
    v = evaluate(Expectations(exit_status="link_lost"), synthetic(ExitStatus.LINK_LOST))
    assert v.passed and v.checks[0].message == "exit status 'link_lost' as expected"
    r = synthetic(ExitStatus.DIVERGED)
    r.message = "NaN in velocities"
    assert "(NaN in velocities)" in evaluate(Expectations(), r).checks[0].message


def test_rms_bound_exceeded():
    r = synthetic()
    r.metrics["bank_rms_err_deg"] = 1.7
    c = by_name(evaluate(FULL, r), "bank_error_rms_deg")
    assert not c.passed and c.message == "bank error RMS 1.70 deg exceeded bound 1.00 deg"
    r.metrics["final_heading_error_deg"] = float("nan")
    assert "not a finite number" in by_name(evaluate(FULL, r), "final_heading_error_max_deg").message


def test_upsilon_against_demos_deg_s_and_sigmas():
    r = synthetic()  # flown 6.8 deg/s
    demos = [6.0, 6.4, 7.0, 6.6]  # mean 6.5, sample sd 0.4163
    c = by_name(evaluate(Expectations(upsilon_epsilon_deg_s=0.5), r, demos), "upsilon_epsilon_deg_s")
    assert c.passed and c.value == pytest.approx(0.3) and c.bound == 0.5
    c = by_name(evaluate(Expectations(upsilon_epsilon_deg_s=0.2), r, demos), "upsilon_epsilon_deg_s")
    assert not c.passed and "exceeded epsilon 0.20 deg/s" in c.message
    c = by_name(evaluate(Expectations(upsilon_epsilon_sigmas=0.5), r, demos), "upsilon_epsilon_sigmas")
    assert c.bound == pytest.approx(0.5 * np.std(demos, ddof=1)) and not c.passed  # 0.3 > 0.208
    c = by_name(evaluate(Expectations(upsilon_epsilon_sigmas=1.0), r, demos), "upsilon_epsilon_sigmas")
    assert c.passed
    c = by_name(evaluate(Expectations(upsilon_epsilon_sigmas=1.0), r, [6.0]), "upsilon_epsilon_sigmas")
    assert not c.passed and "needs >= 2 demonstrations" in c.message
    c = by_name(evaluate(Expectations(upsilon_epsilon_deg_s=1.0), r), "upsilon_epsilon_deg_s")
    assert not c.passed and "no demonstration upsilons" in c.message


def test_upsilon_demos_read_from_scenario_file(tmp_path):
    (tmp_path / "demos.json").write_text(json.dumps({"demonstrations": [{"upsilon_deg_s": 6.6}, {"upsilon_deg_s": 7.0}]}))
    src = (shipped_dir() / "right90_70kt_calm.toml").read_text()
    (tmp_path / "s.toml").write_text(src + 'demos = "demos.json"\nupsilon_epsilon_deg_s = 0.1\n')
    sc = load_scenario(tmp_path / "s.toml")
    v = evaluate(sc, synthetic())
    c = by_name(v, "upsilon_epsilon_deg_s")
    assert c.passed and c.value == pytest.approx(0.0)
    assert by_name(v, "upsilon_flown_vs_planned_max_pct").value == pytest.approx(100 * 0.3 / 6.5)
    # explicit demos win over the file
    assert not by_name(evaluate(sc, synthetic(), [5.0]), "upsilon_epsilon_deg_s").passed
    (tmp_path / "demos.json").write_text('{"something": 1}')
    c = by_name(evaluate(sc, synthetic()), "upsilon_demos")
    assert not c.passed and "demos.json" in c.message


def test_load_demo_upsilons_shapes(tmp_path):
    p = tmp_path / "d.json"
    for payload in ([6.0, 7.0], {"upsilon_deg_s": [6.0, 7.0]},
                    {"demonstrations": [{"upsilon_deg_s": 6.0}, {"upsilon_deg_s": 7}]}):
        p.write_text(json.dumps(payload))
        assert load_demo_upsilons(p) == [6.0, 7.0]
    for bad in ([], ["x"], {"demonstrations": [{"u": 1}]}, "nope"):
        p.write_text(json.dumps(bad))
        with pytest.raises(DemosFormatError, match=r"d\.json"):
            load_demo_upsilons(p)


def test_upsilon_flown_vs_planned():
    r = synthetic()  # 6.8 vs 6.5 -> 4.615 %
    c = by_name(evaluate(Expectations(upsilon_flown_vs_planned_max_pct=5.0), r), "upsilon_flown_vs_planned_max_pct")
    assert c.passed and c.value == pytest.approx(4.615, abs=1e-3)
    c = by_name(evaluate(Expectations(upsilon_flown_vs_planned_max_pct=4.0), r), "upsilon_flown_vs_planned_max_pct")
    assert not c.passed
    del r.metrics["upsilon_planned_deg_s"]
    c = by_name(evaluate(Expectations(upsilon_flown_vs_planned_max_pct=4.0), r), "upsilon_flown_vs_planned_max_pct")
    assert "no key 'upsilon_planned_deg_s'" in c.message


def test_shipped_failing_scenario_fails_and_calm_one_passes_clean_run():
    failing = load_scenario(shipped_dir() / "failing" / "impossible_sideslip.toml")
    v = evaluate(failing, synthetic())
    assert not v.passed and [c.name for c in v.failures] == ["sideslip_max_deg"]
    assert by_name(v, "sideslip_max_deg").first_violation_t_s == pytest.approx(TURN_S[0])  # turn entry: |beta| = 0.39 deg there
    calm = load_scenario(shipped_dir() / "right90_70kt_calm.toml")
    assert evaluate(calm, synthetic()).passed


@pytest.mark.parametrize("value, bound, shown", [
    (5.96, 6.0, "5.96 kt within bound 6.00 kt"),
    (6.004, 6.0, "6.004 kt exceeded bound 6.000 kt"),
    (5.99996, 6.0, "5.99996 kt within bound 6.00000 kt"),
    (6.0, 6.0, "6.00 kt within bound 6.00 kt"),
    (0.443, 0.001, "0.4430 kt exceeded bound 0.0010 kt"),  # a tiny limit keeps its digits
])
def test_close_verdicts_show_enough_digits(value, bound, shown):
    r = synthetic()
    r.truth["airspeed_error_kt"] = np.where(r.truth["in_turn"], value, 0.0)
    c = by_name(evaluate(Expectations(airspeed_error_max_kt=bound), r), "airspeed_error_max_kt")
    assert shown in c.message
    assert c.passed == (value <= bound)

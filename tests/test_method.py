"""Issue 14: the selectable smoothness term, the profile matcher, the bootstrap interval, and their files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from planner import SMOOTHNESS_TERMS, PlannerConfigError, TurnPlanner, TurnRequest, Weights, load_envelope
from tuning.demos import DemoSet, generate_self_set
from tuning.method import bootstrap, fit_once, interval_report, learn, save
from tuning.profile import ProfileSource, aligned, match_profile, mean_profile, profile_rms
from tuning.tuners import PlannerSource, bracket
from tuning.weights_file import SmoothnessMismatch, check_smoothness, read_weights_file, write_weights

REQ = TurnRequest(60, 90)


@pytest.fixture(scope="module")
def planners():
    env = load_envelope()
    return {term: TurnPlanner(env, 100, smoothness=term) for term in SMOOTHNESS_TERMS}


# ------------------------------------------------------------------ smoothness terms
@pytest.mark.parametrize("term", list(SMOOTHNESS_TERMS))
def test_every_term_plans_a_turn_inside_the_envelope(planners, term):
    p = planners[term]
    res = p.plan(REQ, Weights.from_log10_ratio(0.0))
    tr = res.trajectory
    assert math.degrees(tr.delta_psi) == pytest.approx(90.0, abs=1e-6)
    assert tr.max_roll_rate <= math.radians(p.envelope.roll_rate_max_deg_s) * (1 + 1e-6)
    assert tr.max_bank <= p.envelope.effective_bank_max_rad * (1 + 1e-6)
    assert tr.meta["smoothness"] == term


def test_default_term_is_unchanged_and_the_others_differ(planners):
    w = Weights.from_log10_ratio(0.5)
    default = TurnPlanner(load_envelope(), 100).plan(REQ, w).trajectory.upsilon
    assert planners["phi_ddot_sq"].plan(REQ, w).trajectory.upsilon == pytest.approx(default, rel=1e-9)
    for term in ("abs_phi_dot", "phi_dot_sq"):
        assert abs(planners[term].plan(REQ, w).trajectory.upsilon - default) > 0.05 * default


def test_unknown_term_is_refused():
    with pytest.raises(PlannerConfigError, match=r"unknown smoothness term 'roll' \(expected one of phi_ddot_sq"):
        TurnPlanner(load_envelope(), 50, smoothness="roll")


@pytest.mark.parametrize("term", list(SMOOTHNESS_TERMS))
def test_upsilon_increases_with_the_ratio_inside_each_band(planners, term):
    # -1 .. 1 lies inside every term's unsaturated range (benchmarks/smoothness.py)
    ups = [planners[term].plan(REQ, Weights.from_log10_ratio(lr), warm=False).trajectory.upsilon
           for lr in np.linspace(-1.0, 1.0, 5)]
    assert all(b > a for a, b in zip(ups, ups[1:])), ups


def test_papers_term_rolls_at_the_roll_rate_limit(planners):
    """sum |phi_dot| is twice the peak bank whatever the roll rate: once roll rates are well above eps,
    rolling at the limit is free, and upsilon is twice the roll-rate limit (the docstring's claim)."""
    p = planners["abs_phi_dot"]
    res = p.plan(REQ, Weights.from_log10_ratio(2.0), warm=False)
    limit = math.radians(p.envelope.roll_rate_max_deg_s)
    assert res.saturation == "roll_rate"
    assert res.trajectory.upsilon == pytest.approx(2 * limit, rel=1e-3)
    assert res.trajectory.max_bank < 0.8 * p.envelope.effective_bank_max_rad  # the bank still trades


@pytest.mark.parametrize("term", list(SMOOTHNESS_TERMS))
def test_bracket_recovers_weights_under_each_term(planners, term):
    p = planners[term]
    target = p.plan(REQ, Weights.from_log10_ratio(0.5)).trajectory.upsilon
    res = bracket(target, PlannerSource(p, REQ))
    assert res.converged and res.identifiable, res.message
    assert res.weights.log10_ratio == pytest.approx(0.5, abs=1e-4)


# ------------------------------------------------------------------ profile matching
def test_profile_rms_is_zero_on_itself_and_mirror_invariant(planners):
    tr = planners["phi_ddot_sq"].plan(REQ, Weights.from_log10_ratio(1.0)).trajectory
    ref = mean_profile([tr, tr.mirrored()])
    assert profile_rms(tr, ref) == pytest.approx(0.0, abs=1e-9)
    assert profile_rms(tr.mirrored(), ref) == pytest.approx(0.0, abs=1e-9)
    a = aligned(tr)
    assert a.phi[np.argmin(np.abs(a.t))] == pytest.approx(tr.max_bank, rel=1e-9)  # the bank peak sits at t = 0
    other = planners["phi_ddot_sq"].plan(REQ, Weights.from_log10_ratio(2.0)).trajectory
    assert profile_rms(other, ref) > 0.05


@pytest.mark.parametrize("true_lr", [-3.0, 1.0, 3.0])
def test_match_profile_recovers_generating_weights(planners, true_lr):
    p = planners["phi_ddot_sq"]
    demos = generate_self_set(Weights.from_log10_ratio(true_lr), REQ, p, spread=0.0, count=2, seed=0).demonstrations
    ref = mean_profile(demos)
    res = match_profile(float(np.mean([d.upsilon for d in demos])), ProfileSource(p, REQ, ref))
    assert res.converged and res.identifiable, res.message
    assert res.match == "profile"
    assert res.weights.log10_ratio == pytest.approx(true_lr, abs=1e-3)
    assert res.profile_rms < 1e-3
    assert res.error_pct < 0.1


def test_match_profile_on_the_duration_bound_is_not_identifiable(planners):
    p = planners["phi_ddot_sq"]
    demos = [p.plan(REQ, Weights.from_log10_ratio(-7.0)).trajectory]
    assert p.plan(REQ, Weights.from_log10_ratio(-7.0)).saturation == "duration"
    res = match_profile(demos[0].upsilon, ProfileSource(p, REQ, mean_profile(demos)))
    assert not res.identifiable and not res.converged
    assert res.saturation == "duration" and "not identifiable" in res.message


def test_profile_matcher_under_bank_noise(planners):
    """The noise of the tuners' noise test (0.2 deg on the bank, degree-11 fit): the profile matcher stays
    within 0.05 decades of the generating ratio on a 40 s turn."""
    from tuning.postprocess import fit_profiles

    p = planners["phi_ddot_sq"]
    clean = generate_self_set(Weights.from_log10_ratio(-1.0), REQ, p, spread=0.02, count=5, seed=1).demonstrations
    rng = np.random.default_rng(0)
    noisy = []
    for d in clean:
        raw = type(d)(d.t, d.x, d.y, d.z, d.psi, d.phi + math.radians(0.2) * rng.standard_normal(d.t.size),
                      d.phi_dot, d.v, dict(d.meta))
        noisy.append(fit_profiles(raw)[0])
    true_lr = float(np.mean([d.meta["log10_ratio"] for d in clean]))
    res = fit_once(noisy, p, REQ, match="profile")
    assert res.identifiable
    assert abs(res.weights.log10_ratio - true_lr) < 0.05


# ------------------------------------------------------------------ bootstrap
def test_bootstrap_interval_brackets_the_answer_and_is_seeded(planners):
    p = planners["phi_ddot_sq"]
    demos = list(generate_self_set(Weights.from_log10_ratio(1.0), REQ, p, spread=0.1, count=8, seed=2).demonstrations)
    full = fit_once(demos, p, REQ)
    b1 = bootstrap(demos, p, REQ, 30, seed=5, start=full.weights)
    b2 = bootstrap(demos, p, REQ, 30, seed=5, start=full.weights)
    assert b1["identifiable"] and b1["saturated_end"] is None
    assert b1["log10_ratio_lo"] < full.weights.log10_ratio < b1["log10_ratio_hi"]
    assert b1["upsilon_lo_deg_s"] < math.degrees(full.upsilon_learned) < b1["upsilon_hi_deg_s"]
    # same resamples; the planner's warm starts differ between the runs, so equal to solver precision
    assert (b1["log10_ratio_lo"], b1["log10_ratio_hi"]) == pytest.approx((b2["log10_ratio_lo"], b2["log10_ratio_hi"]),
                                                                         abs=1e-8)
    b3 = bootstrap(demos, p, REQ, 30, seed=6, start=full.weights)
    assert abs(b3["log10_ratio_lo"] - b1["log10_ratio_lo"]) > 1e-4


def test_bootstrap_reaching_a_bound_is_not_identifiable(planners, tmp_path):
    p = planners["phi_ddot_sq"]
    # two turns on the roll-rate bound, two just inside: resamples of only the first pair saturate
    ws = [Weights.from_log10_ratio(lr) for lr in (5.0, 5.0, 3.0, 3.2)]
    ds = generate_self_set(ws, REQ, p, name="edge")
    res, sections = learn(ds, bootstrap_n=40, seed=0)
    boot = sections["bootstrap"]
    assert not boot["identifiable"] and boot["saturated_end"] == "roll_rate"
    assert not res.converged and not res.identifiable
    assert "roll_rate bound" in res.message and "not identifiable" in res.message
    path = save(tmp_path / "w.toml", res, sections)
    doc = read_weights_file(path)
    assert doc["bootstrap"]["saturated_end"] == "roll_rate" and doc["result"]["converged"] is False


def test_bootstrap_needs_two_demonstrations(planners):
    p = planners["phi_ddot_sq"]
    d = [p.plan(REQ, Weights.from_log10_ratio(0.0)).trajectory]
    with pytest.raises(ValueError, match="at least 2 demonstrations"):
        bootstrap(d, p, REQ, 10)
    with pytest.raises(ValueError, match="resamples >= 2"):
        bootstrap(d * 2, p, REQ, 1)


# ------------------------------------------------------------------ files and reports
def test_weights_file_records_and_checks_the_term(tmp_path):
    p = write_weights(tmp_path / "w.toml", Weights(900, 100), smoothness="abs_phi_dot")
    assert read_weights_file(p)["weights"]["smoothness"] == "abs_phi_dot"
    assert check_smoothness(p, "abs_phi_dot") == "abs_phi_dot"
    with pytest.raises(SmoothnessMismatch,
                       match=r"w.toml: weights.smoothness is 'abs_phi_dot' but this planner uses 'phi_ddot_sq'"):
        check_smoothness(p)
    old = tmp_path / "old.toml"
    old.write_text("[weights]\nwt = 900.0\nws = 100.0\n")
    assert check_smoothness(old) == "phi_ddot_sq"  # files from before the choice were learned with the default
    bad = tmp_path / "bad.toml"
    bad.write_text('[weights]\nwt = 900.0\nws = 100.0\nsmoothness = "jerk"\n')
    with pytest.raises(ValueError, match=r"bad.toml: weights.smoothness: expected one of"):
        check_smoothness(bad)


def test_interval_report_flags_an_interval_wider_than_the_demos():
    boot = {"n": 50, "confidence": 0.95, "log10_ratio_lo": 0.8, "log10_ratio_hi": 1.2, "upsilon_lo_deg_s": 6.0,
            "upsilon_hi_deg_s": 8.0, "identifiable": True, "saturated_end": None}
    wide = interval_report(boot, [6.5, 7.0, 7.5])  # spread 1.0 < width 2.0
    assert wide["wider_than_demos"] and "wider than the demonstrations' spread" in wide["line"]
    narrow = interval_report(boot, [4.0, 7.0, 10.0])  # spread 6 > width 2
    assert not narrow["wider_than_demos"] and "wider" not in narrow["line"]
    sat = interval_report(boot | {"identifiable": False, "saturated_end": "duration"}, [4.0, 7.0, 10.0])
    assert "reaches the duration bound" in sat["line"]
    assert interval_report(None, [1.0]) is None


def test_validation_report_shows_the_interval(tmp_path):
    from harness.ci.report import write_validation_report
    from harness.ci.validate import VERDICT_GO, ValidationResult

    boot = {"n": 50, "confidence": 0.95, "log10_ratio_lo": 0.8, "log10_ratio_hi": 1.2, "upsilon_lo_deg_s": 6.0,
            "upsilon_hi_deg_s": 8.0, "identifiable": True, "saturated_end": None}
    interval = interval_report(boot, [6.5, 7.0, 7.5])
    res = ValidationResult(go=True, reasons=[], outcomes=[], agreement=None, report=tmp_path / "report.md",
                           interval=interval, verdict=VERDICT_GO)
    md = write_validation_report(tmp_path, res, weights=Weights(900, 100), weights_file=tmp_path / "w.toml",
                                 demo_upsilons_deg_s=None, demos=None, demos_path=None)
    text = md.read_text()
    assert "# Weights validation: GO" in text
    assert "## Uncertainty of the weights" in text and "log10(w_t/w_s) [0.8000, 1.2000]" in text
    assert "wider than the demonstrations' spread" in text


def test_validate_refuses_a_mismatched_term_before_flying(tmp_path):
    from harness.ci.validate import validate

    p = write_weights(tmp_path / "w.toml", Weights(900, 100), smoothness="phi_dot_sq")
    with pytest.raises(SmoothnessMismatch, match=r"weights.smoothness is 'phi_dot_sq'"):
        validate(p, report_dir=tmp_path / "rep", progress=False)
    assert not (tmp_path / "rep").exists()


# ------------------------------------------------------------------ command line
def _demo_file(tmp_path, planners, term="phi_ddot_sq"):
    ds = generate_self_set(Weights.from_log10_ratio(0.5), REQ, planners[term], spread=0.05, count=6, seed=4)
    return str(ds.save(tmp_path / "demos.json")), ds


def test_cli_tune_profile_bootstrap_json(tmp_path, planners, capsys):
    from harness.cli import main

    demos, ds = _demo_file(tmp_path, planners, "phi_dot_sq")
    out = tmp_path / "w.toml"
    rc = main(["tune", demos, "-o", str(out), "--smoothness", "phi_dot_sq", "--match", "profile",
               "--bootstrap", "6", "--bootstrap-seed", "3", "--json"])
    assert rc == 0
    js = json.loads(capsys.readouterr().out)
    assert js["match"] == "profile" and js["smoothness"] == "phi_dot_sq"
    assert js["converged"] and js["identifiable"]
    for key in ("percentage_error", "profile_rms"):
        assert isinstance(js[key], float)
    assert js["bootstrap"]["n"] == 6 and js["bootstrap"]["seed"] == 3
    lr_true = float(np.mean([d.meta["log10_ratio"] for d in ds.demonstrations]))
    assert js["log10_ratio"] == pytest.approx(lr_true, abs=0.02)
    doc = read_weights_file(out)
    assert doc["weights"]["smoothness"] == "phi_dot_sq" and doc["bootstrap"]["n"] == 6
    assert doc["result"]["match"] == "profile"


def test_cli_tune_default_reports_both_figures(tmp_path, planners, capsys):
    from harness.cli import main

    demos, _ = _demo_file(tmp_path, planners)
    rc = main(["tune", demos, "-o", str(tmp_path / "w.toml")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "upsilon error" in text and "profile RMS" in text and "smoothness phi_ddot_sq" in text
    assert read_weights_file(tmp_path / "w.toml")["weights"]["smoothness"] == "phi_ddot_sq"


def test_cli_fly_refuses_a_mismatched_term_in_one_line(tmp_path, capsys):
    from tests.clihelp import run_cli

    p = write_weights(tmp_path / "w.toml", Weights(900, 100), smoothness="abs_phi_dot")
    rc, out, err = run_cli(["fly", "--heading-change-deg", "90", "--airspeed-kt", "70", "--weights", str(p)], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and "weights.smoothness is 'abs_phi_dot'" in err and "w.toml" in err


def test_cli_flown_source_refuses_other_terms(tmp_path, planners, capsys):
    from tests.clihelp import run_cli

    demos, _ = _demo_file(tmp_path, planners)
    rc, _, err = run_cli(["tune", demos, "-o", str(tmp_path / "w.toml"), "--source", "flown", "--match", "profile"],
                         capsys)
    assert rc == 2 and "--source flown flies the default smoothness term" in err


def test_cli_profile_match_needs_the_bracket(tmp_path, planners, capsys):
    from tests.clihelp import run_cli

    demos, _ = _demo_file(tmp_path, planners)
    rc, _, err = run_cli(["tune", demos, "-o", str(tmp_path / "w.toml"), "--match", "profile",
                          "--method", "algorithm1"], capsys)
    assert rc == 2 and "--match profile seeds its search with --method bracket" in err


def test_cli_plan_and_table1_take_the_term(capsys):
    from harness.cli import main

    assert main(["plan", "--heading-change-deg", "90", "--airspeed-kt", "60", "--wt", "1", "--ws", "1",
                 "--smoothness", "abs_phi_dot", "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["smoothness"] == "abs_phi_dot"
    assert main(["table1", "--smoothness", "phi_dot_sq", "--json"]) == 0
    t1 = json.loads(capsys.readouterr().out)
    assert t1["smoothness"] == "phi_dot_sq"
    assert [s["identifiable"] for s in t1["sets"]] == [False, True, False]  # phi_dot_sq's band is narrower

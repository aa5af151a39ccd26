"""Section 3.3 post-processing, step by step, against known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from planner import TurnPlanner, TurnRequest, Trajectory, Weights, load_envelope
from tuning.postprocess import (
    PostprocessConfig,
    align_peak_times,
    align_space,
    crop_at_inflections,
    fit_profiles,
    peak_time,
    postprocess,
    reject_multi_peak,
    reject_outliers,
    resynthesise,
    taper_ends,
    trim_level,
)


@pytest.fixture(scope="module")
def planner():
    return TurnPlanner(load_envelope("ah1s"), 100)


@pytest.fixture(scope="module")
def turn(planner):
    return planner.plan(TurnRequest(airspeed_kt=70, heading_change_deg=90), Weights(970, 30)).trajectory


def padded(tr: Trajectory, margin_s: float = 3.0, dt: float = 0.1, x0=0.0, y0=0.0, psi0=0.0, t0=0.0,
           meta=None) -> Trajectory:
    """The planned turn between straight legs, sampled at 1/dt, starting at (x0, y0) heading psi0."""
    t = np.arange(-margin_s, tr.duration + margin_s, dt)
    inside = (t >= 0) & (t <= tr.duration)
    phi = np.where(inside, np.interp(t, tr.t, tr.phi), 0.0)
    pd = np.where(inside, np.interp(t, tr.t, tr.phi_dot), 0.0)
    v = np.interp(t, tr.t, tr.v)
    psi = psi0 + np.interp(t, tr.t, tr.psi - tr.psi[0])
    x = x0 + cumulative_trapezoid(v * np.cos(psi), t, initial=0.0)
    y = y0 + cumulative_trapezoid(v * np.sin(psi), t, initial=0.0)
    return Trajectory(t - t[0] + t0, x, y, np.full_like(t, -300.0), psi, phi, pd, v, meta=dict(meta or {}))


def test_space_alignment():
    tr = padded(_steady_turn(), x0=120.0, y0=-45.0, psi0=math.radians(30), t0=50.0)
    out, rep = align_space(tr, "d")
    assert out.x[0] == 0 and out.y[0] == 0 and out.psi[0] == 0 and out.t[0] == 0
    # first leg is straight at the initial heading: it now runs along +x
    assert abs(out.y[10]) < 1e-9 and out.x[10] > 0
    # distances and the heading change are unchanged
    assert np.allclose(np.hypot(out.x, out.y), np.hypot(tr.x - tr.x[0], tr.y - tr.y[0]))
    assert out.delta_psi == pytest.approx(tr.delta_psi)
    assert rep.kept and rep.details["psi0_deg"] == pytest.approx(30)


def _steady_turn() -> Trajectory:
    t = np.linspace(0, 20, 201)
    phi = np.radians(20) * np.sin(np.pi * t / 20) ** 2
    v = np.full_like(t, 36.0)
    psi = cumulative_trapezoid(9.80665 * np.tan(phi) / v, t, initial=0.0)
    z = np.zeros_like(t)
    return Trajectory(t, z, z, z, psi, phi, np.gradient(phi, t), v)


def test_polynomial_fit_of_a_polynomial_is_exact():
    t = np.linspace(3.0, 40.0, 371)  # an offset, long window: needs the domain scaling to stay exact
    coef = [0.01, 0.02, -1e-3, 2e-5, -1e-7]
    phi = np.polynomial.Polynomial(coef)(t)
    dphi = np.polynomial.Polynomial(coef).deriv()(t)
    v = 30 + 0.1 * t - 1e-3 * t**2
    z = np.zeros_like(t)
    tr = Trajectory(t, z, z, z, z, phi, z, v)
    out, rep = fit_profiles(tr, 11)
    assert np.max(np.abs(out.phi - phi)) < 1e-9
    assert np.max(np.abs(out.phi_dot - dphi)) < 1e-9
    assert np.max(np.abs(out.v - v)) < 1e-8
    assert rep.details["bank_rms_residual_deg"] < 1e-7
    assert out.meta["smoothing"]["degree"] == 11


def test_multi_peak_rejected_single_peak_kept(turn):
    t = np.linspace(0, 30, 301)
    z = np.zeros_like(t)
    bank = np.radians(20) * (np.exp(-((t - 9) / 3) ** 2) + 0.8 * np.exp(-((t - 21) / 3) ** 2))
    two = Trajectory(t, z, z, z, np.linspace(0, 1.5, t.size), bank, z, np.full_like(t, 36.0))
    fitted, _ = fit_profiles(two)
    out, rep = reject_multi_peak(fitted, demo_id="two")
    assert out is None and not rep.kept and "2 peaks" in rep.reason and rep.details["peaks"] == 2
    one, _ = fit_profiles(align_space(padded(turn))[0])
    out, rep = reject_multi_peak(one)
    assert out is not None and rep.kept and rep.details["peaks"] == 1
    # and through the pipeline the two-peak one is discarded at that step, with the reason in the report
    kept, report = postprocess([two, padded(turn)])
    assert len(kept) == 1
    assert report.discarded["demo0"].step == "reject_multi_peak"


def test_level_lead_in_banked_slightly_the_other_way_is_not_a_peak(turn):
    """A real log's window may start in level flight with the bank 3-5 deg the other way (pseq1 at
    368 s): the smoothed bank's first sample is then a local maximum, but a wings-level one, not a
    peak of the turn."""
    t = np.linspace(0, 25, 251)
    z = np.zeros_like(t)
    bank = np.radians(35) * np.exp(-((t - 14) / 4) ** 2) + np.radians(-4.5) * np.exp(-((t - 3) / 1.0) ** 2)
    demo = Trajectory(t, z, z, z, np.linspace(0, 2.8, t.size), bank, np.gradient(bank, t), np.full_like(t, 23.0))
    fitted, _ = fit_profiles(demo)
    out, rep = reject_multi_peak(fitted, demo_id="lead-in")
    assert rep.kept and rep.details["peaks"] == 1, rep.reason
    # a real second lobe toward the turn is still a second peak
    bank2 = bank + np.radians(20) * np.exp(-((t - 3) / 1.5) ** 2)
    fitted2, _ = fit_profiles(Trajectory(t, z, z, z, np.linspace(0, 2.8, t.size), bank2, z, np.full_like(t, 23.0)))
    out, rep = reject_multi_peak(fitted2, demo_id="two lobes")
    assert out is None and rep.details["peaks"] >= 2


def test_visual_steps_keep_max_and_min_roll_rate(turn):
    d, _ = align_space(padded(turn, margin_s=4.0))
    d, _ = trim_level(d)
    fitted, _ = fit_profiles(d)
    cropped, rep = crop_at_inflections(fitted)
    assert rep.kept
    tapered, rep = taper_ends(cropped)
    assert rep.kept
    final, _ = resynthesise(tapered)
    # max and min of the smoothed roll rate (the bank polynomial's derivative, on a fine grid)
    rate = np.polynomial.Polynomial(**{k: fitted.meta["smoothing"]["bank"][k] for k in ("coef", "domain", "window")})
    fine = rate.deriv()(np.linspace(fitted.t[0], fitted.t[-1], 200001))
    for stage in (cropped, tapered, final):
        assert stage.phi_dot.max() == pytest.approx(fine.max(), abs=1e-8)
        assert stage.phi_dot.min() == pytest.approx(fine.min(), abs=1e-8)
    # the bank starts and ends at exactly zero, the roll rate too, and the join is continuous
    assert final.phi[0] == 0 and final.phi[-1] == 0
    assert abs(final.phi_dot[0]) < 1e-12 and abs(final.phi_dot[-1]) < 1e-12
    # bank and roll rate agree everywhere, across the joins too (finite difference vs mean rate)
    slope = np.diff(final.phi) / np.diff(final.t)
    assert np.max(np.abs(slope - (final.phi_dot[1:] + final.phi_dot[:-1]) / 2)) < math.radians(0.05)
    # the smoothed, re-synthesised turn is still the 90 deg, ~11.7 deg/s turn that was planned
    assert math.degrees(final.delta_psi) == pytest.approx(90, abs=2.0)
    assert final.upsilon == pytest.approx(turn.upsilon, rel=0.01)


def test_resynthesis_reproduces_an_exact_coordinated_turn(turn):
    fine = turn.resampled(2001)
    out, rep = resynthesise(fine)
    err = np.hypot(out.x - fine.x, out.y - fine.y)
    assert err.max() < 0.5  # m, over a ~640 m turn
    assert np.max(np.abs(out.psi - fine.psi)) < math.radians(0.05)
    assert rep.details["delta_psi_deg"] == pytest.approx(90, abs=0.05)


def test_peak_alignment_puts_maxima_at_same_time(planner, turn):
    other = planner.plan(TurnRequest(airspeed_kt=70, heading_change_deg=90), Weights(500, 500)).trajectory
    demos = [padded(turn, 3.0), padded(other, 6.0), padded(turn, 8.0)]
    kept, report = postprocess(demos, PostprocessConfig(outlier_min_relative=10.0))
    assert len(kept) == 3
    peaks = [peak_time(d) for d in kept]
    assert max(peaks) - min(peaks) < 1e-9
    for d in kept:  # and the sampled bank maximum sits there too (within a sample)
        assert abs(d.t[np.argmax(d.phi)] - peaks[0]) <= np.max(np.diff(d.t)) + 1e-9
    assert min(d.t[0] for d in kept) == pytest.approx(0.0, abs=1e-9)
    shifted, reps = align_peak_times(kept, align_to_s=0.0)
    assert all(peak_time(d) == 0.0 for d in shifted) and all(r.step == "align_peak_times" for r in reps)


def test_noise_barely_changes_processed_upsilon(turn):
    clean, _ = postprocess([padded(turn)])
    u0 = clean[0].upsilon
    rng = np.random.default_rng(7)
    for _ in range(5):
        d = padded(turn)
        noisy = Trajectory(d.t, d.x, d.y, d.z, d.psi, d.phi + rng.normal(0, math.radians(0.2), d.t.size),
                           d.phi_dot + rng.normal(0, math.radians(0.3), d.t.size),
                           d.v + rng.normal(0, 0.2, d.t.size))
        assert abs(noisy.upsilon - d.upsilon) / d.upsilon > 0.05  # raw upsilon is visibly hit by the noise
        out, _ = postprocess([noisy])
        assert out[0].upsilon == pytest.approx(u0, rel=0.03)


def test_outliers_rejected_by_mad_rule(planner, turn):
    wild = planner.plan(TurnRequest(airspeed_kt=70, heading_change_deg=90), Weights(999, 1)).trajectory
    demos = [padded(turn, m) for m in (2.0, 3.0, 4.0, 5.0)] + [padded(wild)]
    kept, report = postprocess(demos)
    assert len(kept) == 4
    bad = report.discarded["demo4"]
    assert bad.step == "reject_outliers" and "outlier" in bad.reason
    # below min_outlier_set the MAD test is skipped and said so
    kept2, reps = reject_outliers(kept[:2])
    assert len(kept2) == 2 and "skipped" in reps[0].reason


def test_residual_test_rejects_a_bad_fit(turn):
    d, _ = fit_profiles(align_space(padded(turn))[0])
    meta = dict(d.meta)
    meta["smoothing"] = dict(meta["smoothing"], bank_rms_residual_deg=15.0)
    bad = Trajectory(d.t, d.x, d.y, d.z, d.psi, d.phi, d.phi_dot, d.v, meta=meta)
    kept, reps = reject_outliers([bad])
    assert kept == [] and "single-peak profile" in reps[0].reason


def test_report_lists_every_step(turn):
    kept, report = postprocess([padded(turn, meta={"id": "t1"})])
    steps = [r.step for r in report.steps["t1"]]
    assert steps == ["align_space", "trim_level", "fit_profiles", "reject_multi_peak", "crop_at_inflections",
                     "taper_ends", "resynthesise", "align_peak_times", "reject_outliers"]
    assert report.kept_ids == ["t1"] and kept[0].meta["postprocessed"] is True
    assert "kept" in report.summary()[0]
    assert report.to_dict()["config"]["degree"] == 11


def test_errors_name_the_cause(turn):
    with pytest.raises(ValueError, match="meta\\['smoothing'\\] missing"):
        crop_at_inflections(turn)
    with pytest.raises(ValueError, match="PostprocessConfig.degree"):
        PostprocessConfig(degree=0)
    short = turn.resampled(8)
    with pytest.raises(ValueError, match="cannot fit a degree-11"):
        fit_profiles(short)


def test_end_to_end_from_a_noisy_flight_record(turn):
    """A logged flight with three 90 deg turns (one left) and sensor noise -> extract -> postprocess."""
    from tests.test_extract import Flight
    from tuning.extract import extract_turns
    from tuning.record import FlightRecord

    f = Flight().straight(20)
    for mirrored in (False, True, False):
        f.turn(turn, mirrored=mirrored)
        f.straight(20)
    rec = f.record("three_turns.csv")
    rng = np.random.default_rng(3)
    n = len(rec)
    noisy = FlightRecord(t=rec.t, x=rec.x + rng.normal(0, 0.5, n), y=rec.y + rng.normal(0, 0.5, n), z=rec.z,
                         vn=rec.vn + rng.normal(0, 0.1, n), ve=rec.ve + rng.normal(0, 0.1, n), vd=rec.vd,
                         phi=rec.phi + rng.normal(0, math.radians(0.2), n), theta=rec.theta,
                         psi=rec.psi + rng.normal(0, math.radians(0.2), n),
                         p=rec.p + rng.normal(0, math.radians(0.3), n), q=rec.q, r=rec.r,
                         source=rec.source, format="synthetic")
    report = extract_turns(noisy, 90, 15)
    assert [c.kept for c in report.candidates] == [True, True, True], report.summary()
    demos = [d.mirrored() if d.meta["direction"] == "left" else d for d in report.demonstrations]
    kept, pp = postprocess(demos)
    assert len(kept) == 3, pp.summary()
    for d in kept:
        assert d.upsilon == pytest.approx(turn.upsilon, rel=0.03)
        assert math.degrees(d.delta_psi) == pytest.approx(90, abs=3)
    assert len({round(d.meta["peak_time_s"], 9) for d in kept}) == 1

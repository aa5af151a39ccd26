"""Tuners: Algorithm 1 by hand, recovery of generating weights, identifiability, CV, piecewise, files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import TurnPlanner, TurnRequest, Weights, load_envelope
from tuning.tuners import (
    PlannerSource,
    SourceSample,
    accepts,
    algorithm1,
    bracket,
    cross_validate,
    heading_class,
    piecewise,
    tune,
)
from tuning.weights_file import load_weights, write_weights


@pytest.fixture(scope="module")
def planner():
    return TurnPlanner(load_envelope(), 100)


REQ = TurnRequest(60, 90)


class FakeSource:
    """upsilon = 10^(0.3 * log10 ratio) deg/s: monotone, known root."""

    def __init__(self):
        self.calls = []

    def __call__(self, w: Weights) -> SourceSample:
        self.calls.append(w)
        u = math.radians(10 ** (0.3 * w.log10_ratio))
        return SourceSample(upsilon=u, upsilon_planned=u)


def test_algorithm1_one_iteration_by_hand():
    src = FakeSource()
    target = math.radians(2.0)  # above the 1 deg/s that w=(500,500) gives
    algorithm1(target, src, initial=Weights(500, 500), scale=math.radians(1.0), max_iter=2)
    w0, w1 = src.calls[0], src.calls[1]
    assert (w0.w_t, w0.w_s) == pytest.approx((500, 500))
    g = target - math.radians(1.0)  # upsilon(demos) - upsilon(generated) = 1 deg/s
    scale = math.radians(1.0)
    ws = 500 * math.exp(math.tanh(-g / scale))
    wt = 500 * math.exp(math.tanh(g / scale))
    s = wt + ws
    assert w1.w_t == pytest.approx(1000 * wt / s, rel=1e-12)
    assert w1.w_s == pytest.approx(1000 * ws / s, rel=1e-12)
    # the prose: generated upsilon smaller than the demos' -> more length weight
    assert w1.w_t > w0.w_t and w1.w_s < w0.w_s


def test_algorithm1_scale_doubles_on_sign_change():
    src = FakeSource()
    res = algorithm1(math.radians(1.5), src, scale=math.radians(0.01), max_iter=6)
    scales = [h["scale"] for h in res.history]
    gs = [h["g_deg_s"] for h in res.history]
    assert any(gs[i] * gs[i - 1] < 0 for i in range(1, len(gs))), "the case must overshoot at least once"
    for i in range(1, len(gs)):
        # scale recorded for iteration i is after iteration i-1's update
        if i >= 2 and gs[i - 1] * gs[i - 2] < 0:
            assert scales[i] == pytest.approx(2 * scales[i - 1])


@pytest.mark.parametrize("method", ["algorithm1", "bracket"])
@pytest.mark.parametrize("true_lr", [-4.0, -2.0, 0.5, 3.0])
def test_tuners_recover_generating_weights(planner, method, true_lr):
    target = planner.plan(REQ, Weights.from_log10_ratio(true_lr)).trajectory.upsilon
    res = tune(target, PlannerSource(planner, REQ), method)
    assert res.converged and res.identifiable, res.message
    assert res.weights.log10_ratio == pytest.approx(true_lr, abs=1e-4)
    # the paper's Table 1 accuracy is 1.33e-4 .. 0.0026 percent
    assert res.error_pct < 1.33e-4
    assert abs(res.weights.w_t + res.weights.w_s - 1000) < 1e-9


def test_bracket_needs_few_solves(planner):
    target = planner.plan(REQ, Weights(10.5, 989.5)).trajectory.upsilon
    res = bracket(target, PlannerSource(planner, REQ))
    assert res.solves <= 12


@pytest.mark.parametrize("method", ["algorithm1", "bracket"])
def test_not_identifiable_above_roll_rate_limit(planner, method):
    # 45 deg/s is more than 2 * roll_rate_max = 40 deg/s: nothing the planner can produce
    res = tune(math.radians(45.0), PlannerSource(planner, REQ), method, **({"max_iter": 60} if method == "algorithm1" else {}))
    assert not res.identifiable
    assert not res.converged
    assert res.saturation == "roll_rate"
    assert "not identifiable" in res.message


def test_not_identifiable_below_smallest(planner):
    res = bracket(math.radians(0.001), PlannerSource(planner, REQ))
    assert not res.identifiable and not res.converged
    assert "below the smallest" in res.message or "duration" in res.message


def test_learned_weights_stable_under_noise(planner):
    """upsilon from a smoothed noisy profile: the learned ratio barely moves."""
    tr = planner.plan(REQ, Weights.from_log10_ratio(1.0)).trajectory
    rng = np.random.default_rng(0)
    noisy = tr.phi + np.radians(0.2) * rng.standard_normal(tr.phi.size)
    # smooth as the post-processing does: a polynomial fit of the bank angle
    from numpy.polynomial import Polynomial

    fit = Polynomial.fit(tr.t, noisy, 11)
    u_smooth = float(np.ptp(fit.deriv()(tr.t)))
    clean = bracket(tr.upsilon, PlannerSource(planner, REQ))
    noisy_res = bracket(u_smooth, PlannerSource(planner, REQ))
    assert abs(noisy_res.weights.log10_ratio - clean.weights.log10_ratio) < 0.15


def test_accepts_criterion():
    ok, diff, eps = accepts(1.0, [0.9, 1.1, 1.0], epsilon=0.05)
    assert ok and diff == pytest.approx(0.0, abs=1e-12) and eps == 0.05
    ok, diff, eps = accepts(1.3, [0.9, 1.1, 1.0], epsilon_sigmas=1.0)
    assert not ok and eps == pytest.approx(0.1)
    with pytest.raises(ValueError, match="no demonstrations"):
        accepts(1.0, [], epsilon=1)


def test_cross_validation(planner):
    ups = [planner.plan(REQ, Weights.from_log10_ratio(lr)).trajectory.upsilon for lr in (0.9, 1.0, 1.1, 0.95, 1.05)]
    cv = cross_validate(ups, lambda: PlannerSource(planner, REQ), k=5)
    assert cv["k"] == 5 and len(cv["folds"]) == 5
    assert cv["train_error_pct"] < 1e-3  # each fold's training mean is met
    assert 0 < cv["test_error_pct"] < 30  # held-out turns differ from the training mean


def test_piecewise_per_heading_class(planner):
    by_class = {}
    truth = {45.0: 0.5, 90.0: 1.0, 180.0: 1.5}
    for cls, lr in truth.items():
        by_class[cls] = [planner.plan(TurnRequest(60, cls), Weights.from_log10_ratio(lr)).trajectory.upsilon]
    out = piecewise(by_class, lambda cls: PlannerSource(planner, TurnRequest(60, cls)))
    for cls, lr in truth.items():
        assert out[cls].weights.log10_ratio == pytest.approx(lr, abs=1e-4)
    assert heading_class(100) == 90.0 and heading_class(-170) == 180.0


def test_weights_file_round_trip(tmp_path):
    p = write_weights(tmp_path / "w.toml", Weights(970, 30), result={"method": "bracket", "saturation": None},
                      provenance={"demo_set_hash": "abc"}, piecewise={90.0: {"wt": 900.0, "ws": 100.0}})
    text = p.read_text()
    assert "demo_set_hash" in text and "heliturn_version" in text
    w = load_weights(p)
    assert (w.w_t, w.w_s) == pytest.approx((970, 30))
    assert load_weights(p, heading_change_deg=-95).w_s == pytest.approx(100.0)
    bad = tmp_path / "bad.toml"
    bad.write_text("[weights]\nwt = 1\n")
    with pytest.raises(ValueError, match=r"bad.toml: missing key weights.ws"):
        load_weights(bad)
    with pytest.raises(ValueError, match=r"nope.toml: weights file not found"):
        load_weights(tmp_path / "nope.toml")


def test_bracket_does_not_take_a_sources_error_for_brents(planner):
    """A source's own RuntimeError (a flown evaluation that failed) stops the search in the Brent phase too,
    instead of ending as "Brent did not converge" with the best point so far."""

    class SourceFailed(RuntimeError):
        pass

    src = PlannerSource(planner, REQ)
    target = src(Weights.from_log10_ratio(1.0)).upsilon
    calls = []

    def failing(w):
        calls.append(w)
        if len(calls) == 4:  # after the bracket (2-3 solves), inside brentq
            raise SourceFailed("a flight did not complete")
        return src(w)

    with pytest.raises(SourceFailed):
        bracket(target, failing)
    assert len(calls) == 4

"""Weight tuners: the paper's Algorithm 1 and a bracketing root-finder.

Both move ``(w_t, w_s)`` until the characteristic ``upsilon`` (Definition 3.1,
max minus min roll rate) of the turn produced with the current weights matches
the demonstrations' mean ``upsilon``. Only the ratio ``w_t / w_s`` is
identifiable; results are reported normalised to ``w_t + w_s = 1000`` as in the
paper's Table 1.

Where the turn comes from is a *trajectory source*: a callable
``source(weights) -> SourceSample``. :class:`PlannerSource` plans it (the
paper); the harness supplies a source that also flies the plan and returns the
reconstructed flown turn, so the tuner can match what the helicopter did.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

import numpy as np
from scipy.optimize import brentq

from planner import TurnPlanner, TurnRequest, Weights

LOG10_RATIO_MIN = -8.0
LOG10_RATIO_MAX = 8.0
TOTAL_WEIGHT = 1000.0
ALGORITHM1_MAX_ITER = 200  # algorithm1's default cap: at most this many source evaluations
BRACKET_MAX_SOLVES = 40  # bracket's default budget: at most this many source evaluations


@dataclass(frozen=True)
class SourceSample:
    """What a trajectory source returns for one weight pair. upsilon values in rad/s."""

    upsilon: float  # the objective the tuner matches
    upsilon_planned: float
    upsilon_flown: float | None = None
    saturation: str | None = None  # planner saturation ("roll_rate", "duration") if any
    extra: dict[str, Any] = field(default_factory=dict)


class TrajectorySource(Protocol):
    """``source(weights) -> SourceSample``. A source may set ``rel_resolution``: the relative change of
    upsilon below which its answers are noise (a flown source's); tuners stop refining there."""

    def __call__(self, weights: Weights) -> SourceSample: ...


def _resolution(source: Any) -> float:
    return float(getattr(source, "rel_resolution", 0.0) or 0.0)


class PlannerSource:
    """Planned turns only (the paper's setting)."""

    def __init__(self, planner: TurnPlanner, request: TurnRequest):
        self.planner = planner
        self.request = request
        self.calls = 0

    def __call__(self, weights: Weights) -> SourceSample:
        self.calls += 1
        res = self.planner.plan(self.request, weights)
        u = res.trajectory.upsilon
        return SourceSample(upsilon=u, upsilon_planned=u, saturation=res.saturation)


@dataclass
class TuneResult:
    """Learned weights with the history and diagnostics of how they were found."""

    weights: Weights
    method: str
    converged: bool
    identifiable: bool
    message: str
    upsilon_target: float  # rad/s
    upsilon_learned: float  # rad/s
    solves: int
    wall_s: float
    saturation: str | None = None  # which end saturates when not identifiable
    history: list[dict[str, Any]] = field(default_factory=list)
    match: str = "upsilon"  # what was matched: "upsilon" (the paper) or "profile" (tuning.profile)
    profile_rms: float | None = None  # normalised profile RMS of the learned turn vs the demos' mean profile

    @property
    def error_pct(self) -> float:
        """The paper's "percentage error in terms of the roll rate profile difference":
        ``100 * |upsilon_learned - upsilon_target| / upsilon_target``."""
        return 100.0 * abs(self.upsilon_learned - self.upsilon_target) / self.upsilon_target

    def summary(self) -> dict[str, Any]:
        return {
            "learned_wt": self.weights.w_t,
            "learned_ws": self.weights.w_s,
            "log10_ratio": self.weights.log10_ratio,
            "method": self.method,
            "match": self.match,
            "converged": self.converged,
            "identifiable": self.identifiable,
            "saturation": self.saturation,
            "message": self.message,
            "planner_solves": self.solves,
            "upsilon_target_deg_s": math.degrees(self.upsilon_target),
            "upsilon_learned_deg_s": math.degrees(self.upsilon_learned),
            "percentage_error": self.error_pct,
            "profile_rms": self.profile_rms,
            "wall_s": self.wall_s,
        }


class _Evaluator:
    """Wraps a source: counts calls, records history, remembers the envelope ends."""

    def __init__(self, source: TrajectorySource, target: float, on_iteration: Callable[[dict], None] | None):
        self.source = source
        self.target = target
        self.history: list[dict[str, Any]] = []
        self.on_iteration = on_iteration

    def __call__(self, weights: Weights, **info: Any) -> SourceSample:
        s = self.source(weights)
        row = {
            "iteration": len(self.history),
            "wt": weights.w_t,
            "ws": weights.w_s,
            "log10_ratio": weights.log10_ratio,
            "upsilon_deg_s": math.degrees(s.upsilon),
            "upsilon_planned_deg_s": math.degrees(s.upsilon_planned),
            "upsilon_flown_deg_s": None if s.upsilon_flown is None else math.degrees(s.upsilon_flown),
            "upsilon_target_deg_s": math.degrees(self.target),
            "g_deg_s": math.degrees(self.target - s.upsilon),
            "saturation": s.saturation,
        }
        row.update(info)
        self.history.append(row)
        if self.on_iteration:
            self.on_iteration(row)
        return s


def _not_identifiable_message(target: float, lo: SourceSample | None, hi: SourceSample | None, end: str) -> str:
    parts = [f"target upsilon {math.degrees(target):.4g} deg/s"]
    if end == "low" and lo is not None:
        parts.append(
            f"is below the smallest the planner produces within the envelope ({math.degrees(lo.upsilon):.4g} deg/s "
            f"at log10(w_t/w_s)={LOG10_RATIO_MIN:g}, {lo.saturation or 'smoothness'} end)"
        )
    elif hi is not None:
        parts.append(
            f"is above the largest the planner produces within the envelope ({math.degrees(hi.upsilon):.4g} deg/s "
            f"at log10(w_t/w_s)={LOG10_RATIO_MAX:g}, {hi.saturation or 'length'} end)"
        )
    return " ".join(parts) + ": weights are not identifiable"


def algorithm1(
    target_upsilon: float,
    source: TrajectorySource,
    initial: Weights = Weights(500.0, 500.0),
    scale: float | None = None,
    delta: float | None = None,
    max_iter: int = ALGORITHM1_MAX_ITER,
    on_iteration: Callable[[dict], None] | None = None,
) -> TuneResult:
    """The paper's Algorithm 1, read with its prose.

    The listing says ``g = Difference in roll rate profile (xi, xi_0)``, then
    ``ws <- ws*exp(tanh(-g/scale))``, ``wt <- wt*exp(tanh(g/scale))``, and
    ``while g < delta``. Section 3.4's prose is unambiguous: when the generated
    turn's upsilon is *smaller* than the demonstrations', give more weight to
    length and less to smoothness. We therefore read the difference as
    ``g = upsilon(demos) - upsilon(generated)`` (so ``g > 0`` raises ``w_t``)
    and keep the two update lines exactly as listed; the loop runs *while*
    ``|g| >= delta`` (the listing's ``while g < delta`` would stop at once).
    Weights are normalised to sum to 1000 after every update and ``scale``
    doubles whenever ``g`` changes sign.

    Parameters
    ----------
    target_upsilon : float
        Mean upsilon of the demonstrations [rad/s].
    scale : float, optional
        Initial scale of the update [rad/s]. Default: the target upsilon itself,
        so the first step is ``tanh(1)`` in log-weight (the prototype found a
        fixed scale very sensitive: 13 to 200 solves for the same case).
    delta : float, optional
        Stop when ``|g| < delta`` [rad/s]. Default ``1e-7 * target``.
    """
    t0 = time.perf_counter()
    if not (target_upsilon > 0 and math.isfinite(target_upsilon)):
        raise ValueError(f"target upsilon must be a positive finite number, got {target_upsilon!r}")
    scale = target_upsilon if scale is None else scale
    delta = max(1e-7, _resolution(source)) * target_upsilon if delta is None else delta
    ev = _Evaluator(source, target_upsilon, on_iteration)
    w = initial.normalized(TOTAL_WEIGHT)
    g_prev = math.inf
    converged = False
    sample = None
    message = ""
    best = None
    for _ in range(max_iter):
        sample = ev(w, scale=scale)
        g = target_upsilon - sample.upsilon
        if best is None or abs(g) < abs(best[1]):
            best = (w, g, sample)
        if abs(g) < delta:
            converged = True
            break
        if abs(w.log10_ratio) > LOG10_RATIO_MAX:
            message = f"log10(w_t/w_s) left [{LOG10_RATIO_MIN:g}, {LOG10_RATIO_MAX:g}]"
            break
        ws = w.w_s * math.exp(math.tanh(-g / scale))
        wt = w.w_t * math.exp(math.tanh(g / scale))
        w = Weights(wt, ws).normalized(TOTAL_WEIGHT)
        if g * g_prev < 0:
            scale *= 2.0
        g_prev = g
    else:
        message = f"iteration cap of {max_iter} reached with |g| = {math.degrees(abs(g)):.3g} deg/s >= delta"
    assert best is not None and sample is not None
    w_best, g_best, s_best = best
    identifiable = s_best.saturation is None
    if converged:
        message = f"converged: |g| = {math.degrees(abs(g_best)):.3g} deg/s < delta after {len(ev.history)} solves"
    if not identifiable:
        converged = False
        message = (f"solution sits on the {s_best.saturation} bound (upsilon "
                   f"{math.degrees(s_best.upsilon):.4g} deg/s vs target {math.degrees(target_upsilon):.4g}): "
                   "weights are not identifiable")
    return TuneResult(w_best, "algorithm1", converged, identifiable, message, target_upsilon, s_best.upsilon,
                      len(ev.history), time.perf_counter() - t0, s_best.saturation, ev.history)


class _SolveBudgetSpent(RuntimeError):
    """The bracketing search used up its planner solves."""


def bracket(
    target_upsilon: float,
    source: TrajectorySource,
    initial: Weights = Weights(500.0, 500.0),
    rtol: float = 1e-8,
    slope_guess: float = 0.3,
    max_solves: int = BRACKET_MAX_SOLVES,
    on_iteration: Callable[[dict], None] | None = None,
) -> TuneResult:
    """Bracketing on ``log10(w_t/w_s)``, then Brent's method.

    Uses that ``upsilon`` is monotone increasing in ``log10(w_t/w_s)`` and that
    ``log upsilon`` is close to linear in it (slope ~0.3 per decade for the
    AH-1S envelope): a secant-style step brackets the root in 2-4 solves, then
    ``scipy.optimize.brentq`` on ``log(upsilon) - log(target)`` closes it.
    Never reports convergence on a saturated solution: when the target lies
    outside what the planner produces between log10 ratios -8 and 8, or the
    root sits on the roll-rate or duration bound, the result is *not
    identifiable* and says which end saturates.
    """
    t0 = time.perf_counter()
    if not (target_upsilon > 0 and math.isfinite(target_upsilon)):
        raise ValueError(f"target upsilon must be a positive finite number, got {target_upsilon!r}")
    rtol = max(rtol, _resolution(source))
    ev = _Evaluator(source, target_upsilon, on_iteration)
    log_t = math.log(target_upsilon)
    cache: dict[float, SourceSample] = {}

    def f(lr: float) -> float:
        if lr not in cache:
            if len(ev.history) >= max_solves:
                raise _SolveBudgetSpent(f"more than {max_solves} solves")
            cache[lr] = ev(Weights.from_log10_ratio(lr, TOTAL_WEIGHT))
        return math.log(max(cache[lr].upsilon, 1e-12)) - log_t

    def result(lr: float, converged: bool, identifiable: bool, message: str, saturation: str | None) -> TuneResult:
        s = cache[lr]
        return TuneResult(Weights.from_log10_ratio(lr, TOTAL_WEIGHT), "bracket", converged, identifiable, message,
                          target_upsilon, s.upsilon, len(ev.history), time.perf_counter() - t0, saturation,
                          ev.history)

    lr0 = float(np.clip(initial.log10_ratio, LOG10_RATIO_MIN, LOG10_RATIO_MAX))
    f0 = f(lr0)
    a, fa = lr0, f0
    b = None
    slope = slope_guess * math.log(10.0)  # d ln(upsilon) / d log10(ratio)
    step_max = 3.0
    while True:
        if fa == 0:
            return result(a, True, cache[a].saturation is None, "exact match", cache[a].saturation)
        step = float(np.clip(-fa / slope * 1.15, -step_max, step_max))  # overshoot a little to bracket
        lr_next = float(np.clip(a + step, LOG10_RATIO_MIN, LOG10_RATIO_MAX))
        if lr_next == a:  # pinned at an end of the ratio range without a sign change
            end = "low" if fa > 0 else "high"
            lo = cache[a] if end == "low" else None
            hi = cache[a] if end == "high" else None
            return result(a, False, False, _not_identifiable_message(target_upsilon, lo, hi, end),
                          cache[a].saturation or ("duration" if end == "low" else "roll_rate"))
        try:
            fn = f(lr_next)
        except _SolveBudgetSpent:
            # No sign change within the budget: a flat (saturated) region around the target.
            best = min(cache, key=lambda k: abs(f(k)))
            sat = cache[best].saturation
            return result(best, False, sat is None,
                          f"no bracket of the target within {max_solves} solves"
                          + (f": upsilon sits on the {sat} bound, weights are not identifiable" if sat else ""),
                          sat)
        if fn * fa <= 0:
            b = lr_next
            break
        # update the slope estimate from the two points, keep it sane
        if lr_next != a and fn != fa:
            est = (fn - fa) / (lr_next - a)
            slope = est if est > 1e-3 else slope * 0.5
        else:  # flat: saturated region, push harder
            slope *= 0.5
        a, fa = lr_next, fn
    lo_lr, hi_lr = min(a, b), max(a, b)
    try:
        root = brentq(f, lo_lr, hi_lr, xtol=1e-10 if rtol < 1e-6 else rtol, rtol=rtol, maxiter=max_solves)
    except RuntimeError as exc:
        if type(exc) not in (RuntimeError, _SolveBudgetSpent):  # the source's own error (a flight that failed)
            raise
        best = min(cache, key=lambda k: abs(f(k)))
        return result(best, False, True, f"Brent did not converge: {exc}", cache[best].saturation)
    f(root)
    s = cache[root]
    if s.saturation is not None:
        return result(root, False, False,
                      f"the matching turn sits on the {s.saturation} bound: weights are not identifiable",
                      s.saturation)
    return result(root, True, True,
                  f"converged: upsilon {math.degrees(s.upsilon):.6g} deg/s vs target "
                  f"{math.degrees(target_upsilon):.6g} after {len(ev.history)} solves", None)


METHODS = {"algorithm1": algorithm1, "bracket": bracket}
# the most source evaluations (iterations) each method makes with its default budget: a flown tuning's
# total is not known in advance, this bounds it
EVALUATION_BUDGET = {"algorithm1": ALGORITHM1_MAX_ITER, "bracket": BRACKET_MAX_SOLVES}


def tune(target_upsilon: float, source: TrajectorySource, method: str = "bracket", **kw: Any) -> TuneResult:
    if method not in METHODS:
        raise ValueError(f"unknown tuning method {method!r} (expected one of {', '.join(METHODS)})")
    return METHODS[method](target_upsilon, source, **kw)


def accepts(upsilon_generated: float, demo_upsilons: Sequence[float], epsilon: float | None = None,
            epsilon_sigmas: float | None = None) -> tuple[bool, float, float]:
    """The paper's criterion ``|upsilon(gen) - mean(upsilon(demos))| <= epsilon``.

    ``epsilon`` directly, or as ``epsilon_sigmas`` times the demos' standard
    deviation. Returns (accepted, |difference|, epsilon used).
    """
    u = np.asarray(demo_upsilons, dtype=float)
    if u.size == 0:
        raise ValueError("no demonstrations to compare against")
    if epsilon is None:
        if epsilon_sigmas is None:
            raise ValueError("give epsilon or epsilon_sigmas")
        epsilon = epsilon_sigmas * float(u.std(ddof=1) if u.size > 1 else 0.0)
    diff = abs(upsilon_generated - float(u.mean()))
    return diff <= epsilon, diff, float(epsilon)


def cross_validate(
    demo_upsilons: Sequence[float],
    make_source: Callable[[], TrajectorySource],
    k: int = 5,
    method: str = "bracket",
    seed: int = 0,
) -> dict[str, Any]:
    """k-fold cross-validation of the learned upsilon: train on k-1 folds' mean, test on the held-out fold's.

    Errors are in rad/s and as percentages of the fold's mean upsilon.
    """
    u = np.asarray(demo_upsilons, dtype=float)
    if u.size < 2:
        raise ValueError(f"cross-validation needs at least 2 demonstrations, got {u.size}")
    k = min(k, u.size)
    idx = np.random.default_rng(seed).permutation(u.size)
    folds = np.array_split(idx, k)
    rows = []
    for i, test_idx in enumerate(folds):
        train_idx = np.concatenate([f for j, f in enumerate(folds) if j != i])
        tr, te = u[train_idx].mean(), u[test_idx].mean()
        res = tune(float(tr), make_source(), method)
        rows.append({
            "fold": i,
            "train_upsilon_deg_s": math.degrees(tr),
            "test_upsilon_deg_s": math.degrees(te),
            "learned_upsilon_deg_s": math.degrees(res.upsilon_learned),
            "train_error_pct": 100 * abs(res.upsilon_learned - tr) / tr,
            "test_error_pct": 100 * abs(res.upsilon_learned - te) / te,
            "log10_ratio": res.weights.log10_ratio,
            "identifiable": res.identifiable,
        })
    return {
        "k": k,
        "folds": rows,
        "train_error_pct": float(np.mean([r["train_error_pct"] for r in rows])),
        "test_error_pct": float(np.mean([r["test_error_pct"] for r in rows])),
    }


HEADING_CLASSES_DEG = (45.0, 90.0, 135.0, 180.0)


def heading_class(heading_change_deg: float, classes: Sequence[float] = HEADING_CLASSES_DEG) -> float:
    """The class (by magnitude) nearest to a heading change."""
    return float(min(classes, key=lambda c: abs(abs(heading_change_deg) - c)))


def piecewise(
    demos_by_class: dict[float, Sequence[float]],
    make_source: Callable[[float], TrajectorySource],
    method: str = "bracket",
) -> dict[float, TuneResult]:
    """One weight pair per heading-change class (the paper's future work).

    ``demos_by_class`` maps a class (deg) to the upsilons [rad/s] of its demos;
    ``make_source(class_deg)`` returns a source planning that class's turn.
    """
    out = {}
    for cls, ups in sorted(demos_by_class.items()):
        if len(ups) == 0:
            continue
        out[cls] = tune(float(np.mean(ups)), make_source(cls), method)
    return out

"""Matching the whole turn: the time-aligned bank and roll-rate profiles, not only upsilon.

The paper matches one scalar, ``upsilon = max(phi_dot) - min(phi_dot)``, and
names the weakness itself: the mean of a max and a min "may not be
representative of the entire set". Here the demonstrations are aligned as in
section 3.3 step 3.1 (every bank maximum at ``t = 0``), averaged into a mean
profile, and the planned turn is scored by

    E = sqrt((rms(phi_plan - phi_mean) / spread(phi_mean))^2
             + (rms(phi_dot_plan - phi_dot_mean) / spread(phi_dot_mean))^2) / sqrt(2)

with ``spread = max - min`` of the mean profile (so each channel is a
fraction of its own range, and ``E = 0.1`` is "10 % of the range, RMS") and
``rms`` the time-RMS over the reference's span, bank and roll rate taken as 0
(wings level) outside a turn. ``E`` uses every sample; ``upsilon`` uses two.

:func:`match_profile` minimises ``E`` over ``log10(w_t/w_s)``: the monotone
bracketing search on ``upsilon`` (:func:`tuning.tuners.bracket`) first, which
places the answer within a decade where upsilon is identifiable, then Brent's
bounded minimisation of ``E`` in a window around it (``E`` is unimodal there,
not monotone, so a root-finder does not apply). Where upsilon is saturated over
the whole range (the paper's own smoothness term), a coarse scan replaces the
bracket.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from scipy.optimize import minimize_scalar

from planner import Trajectory, TurnPlanner, TurnRequest, Weights

from .postprocess import peak_time
from .tuners import LOG10_RATIO_MAX, LOG10_RATIO_MIN, TOTAL_WEIGHT, SourceSample, TuneResult, bracket

GRID_SAMPLES = 400  # samples of the reference span used for the RMS integrals
WINDOW_DECADES = 1.0  # half-width of the Brent window around the upsilon answer
XATOL_DECADES = 1e-4


@dataclass(frozen=True, eq=False)
class Profile:
    """A time-aligned profile: ``t`` [s] with the bank maximum at 0, ``phi`` [rad], ``phi_dot`` [rad/s], (n,) each,
    turning right (left turns mirrored)."""

    t: np.ndarray
    phi: np.ndarray
    phi_dot: np.ndarray
    count: int = 1  # demonstrations averaged

    @property
    def span_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def spread_phi(self) -> float:
        return float(np.ptp(self.phi))

    @property
    def spread_phi_dot(self) -> float:
        return float(np.ptp(self.phi_dot))


def aligned(turn: Trajectory) -> Profile:
    """One turn as a :class:`Profile`: time from its bank maximum (section 3.3 step 3.1), right-turn sign."""
    sign = 1.0 if turn.delta_psi >= 0 else -1.0
    return Profile(turn.t - peak_time(turn), sign * turn.phi, sign * turn.phi_dot)


def mean_profile(demos: Sequence[Trajectory]) -> Profile:
    """The demonstrations' mean aligned profile on one grid spanning all of them (0 where a turn has ended)."""
    if len(demos) == 0:
        raise ValueError("mean_profile: no demonstrations")
    prof = [aligned(d) for d in demos]
    t0 = min(float(p.t[0]) for p in prof)
    t1 = max(float(p.t[-1]) for p in prof)
    if not t1 > t0:
        raise ValueError("mean_profile: the demonstrations have no duration")
    t = np.linspace(t0, t1, GRID_SAMPLES + 1)
    phi = np.mean([np.interp(t, p.t, p.phi, left=0.0, right=0.0) for p in prof], axis=0)
    pd = np.mean([np.interp(t, p.t, p.phi_dot, left=0.0, right=0.0) for p in prof], axis=0)
    return Profile(t, phi, pd, len(prof))


def profile_rms(turn: Trajectory, ref: Profile) -> float:
    """``E`` of the module docstring: the normalised RMS between ``turn`` (aligned) and ``ref`` (dimensionless)."""
    p = aligned(turn)
    if ref.spread_phi <= 0 or ref.spread_phi_dot <= 0:
        raise ValueError("profile_rms: the reference profile is flat (no turn)")
    t0, t1 = min(ref.t[0], p.t[0]), max(ref.t[-1], p.t[-1])
    n = int(math.ceil((t1 - t0) / ref.span_s * GRID_SAMPLES)) + 1
    t = np.linspace(t0, t1, max(n, 2))

    def ms(a_t: np.ndarray, a: np.ndarray, b_t: np.ndarray, b: np.ndarray) -> float:
        d = np.interp(t, a_t, a, left=0.0, right=0.0) - np.interp(t, b_t, b, left=0.0, right=0.0)
        return float(np.trapezoid(d**2, t)) / ref.span_s

    e_phi = ms(p.t, p.phi, ref.t, ref.phi) / ref.spread_phi**2
    e_pd = ms(p.t, p.phi_dot, ref.t, ref.phi_dot) / ref.spread_phi_dot**2
    return math.sqrt((e_phi + e_pd) / 2.0)


class ProfileSource:
    """Planned turns (the paper's setting), scored against a reference profile as well as by upsilon."""

    def __init__(self, planner: TurnPlanner, request: TurnRequest, ref: Profile):
        self.planner = planner
        self.request = request
        self.ref = ref
        self.calls = 0

    def __call__(self, weights: Weights) -> SourceSample:
        self.calls += 1
        res = self.planner.plan(self.request, weights)
        tr = res.trajectory
        bank_at_limit = tr.max_bank >= 0.995 * self.planner.envelope.effective_bank_max_rad
        return SourceSample(upsilon=tr.upsilon, upsilon_planned=tr.upsilon, saturation=res.saturation,
                            extra={"profile_rms": profile_rms(tr, self.ref), "bank_at_limit": bank_at_limit})


def profile_saturation(s: SourceSample) -> str | None:
    """The bound that makes the *profile* stop responding to the weights, or None.

    On the duration bound nothing changes. On the roll-rate bound upsilon is
    stuck but the peak bank and the duration still move, unless the bank is at
    its limit too (then the turn is the minimum-time turn, fixed).
    """
    if s.saturation == "duration":
        return "duration"
    if s.saturation == "roll_rate" and s.extra.get("bank_at_limit"):
        return "roll_rate"
    return None


def match_profile(target_upsilon: float, source: ProfileSource, initial: Weights = Weights(500.0, 500.0),
                  on_iteration: Callable[[dict], None] | None = None) -> TuneResult:
    """Minimise the profile error ``E`` over ``log10(w_t/w_s)`` (see the module docstring).

    ``target_upsilon`` [rad/s] is the demonstrations' mean upsilon: it seeds the
    search and is reported, it is not what is matched. Not identifiable (and
    never converged) when the best turn sits on a bound that fixes the profile
    (:func:`profile_saturation`) or the minimum is at an end of [-8, 8].
    """
    t0 = time.perf_counter()
    stage1 = bracket(target_upsilon, source, initial=initial, on_iteration=on_iteration)
    history = list(stage1.history)
    cache: dict[float, SourceSample] = {}

    def record(lr: float, s: SourceSample, stage: str) -> None:
        row = {"iteration": len(history), "wt": Weights.from_log10_ratio(lr, TOTAL_WEIGHT).w_t,
               "ws": Weights.from_log10_ratio(lr, TOTAL_WEIGHT).w_s, "log10_ratio": lr,
               "upsilon_deg_s": math.degrees(s.upsilon), "upsilon_planned_deg_s": math.degrees(s.upsilon_planned),
               "upsilon_flown_deg_s": None, "upsilon_target_deg_s": math.degrees(target_upsilon),
               "g_deg_s": math.degrees(target_upsilon - s.upsilon), "saturation": s.saturation,
               "profile_rms": s.extra["profile_rms"], "stage": stage}
        history.append(row)
        if on_iteration:
            on_iteration(row)

    def E(lr: float, stage: str = "brent") -> float:
        lr = float(lr)
        if lr not in cache:
            cache[lr] = source(Weights.from_log10_ratio(lr, TOTAL_WEIGHT))
            record(lr, cache[lr], stage)
        return float(cache[lr].extra["profile_rms"])

    if stage1.identifiable:
        centre = stage1.weights.log10_ratio
    else:  # upsilon does not place the answer: a coarse scan does
        grid = np.arange(LOG10_RATIO_MIN, LOG10_RATIO_MAX + 1e-9, 1.0)
        centre = float(min(grid, key=lambda lr: E(float(lr), "scan")))
    lo, hi = centre - WINDOW_DECADES, centre + WINDOW_DECADES
    for _ in range(8):  # slide the window while the minimum sits on its edge
        lo, hi = max(lo, LOG10_RATIO_MIN), min(hi, LOG10_RATIO_MAX)
        opt = minimize_scalar(E, bounds=(lo, hi), method="bounded", options={"xatol": XATOL_DECADES})
        lr = float(opt.x)
        at_lo, at_hi = lr - lo < 10 * XATOL_DECADES, hi - lr < 10 * XATOL_DECADES
        if at_lo and lo > LOG10_RATIO_MIN:
            lo, hi = lo - 2 * WINDOW_DECADES + 0.5, lo + 0.5
        elif at_hi and hi < LOG10_RATIO_MAX:
            lo, hi = hi - 0.5, hi + 2 * WINDOW_DECADES - 0.5
        else:
            break
    best = min(cache, key=lambda k: cache[k].extra["profile_rms"])
    s = cache[best]
    solves = stage1.solves + len(cache)
    w = Weights.from_log10_ratio(best, TOTAL_WEIGHT)
    e = float(s.extra["profile_rms"])
    at_end = best - LOG10_RATIO_MIN < 10 * XATOL_DECADES or LOG10_RATIO_MAX - best < 10 * XATOL_DECADES
    sat = profile_saturation(s)
    if sat is not None or at_end:
        end = sat or ("duration" if best < 0 else "roll_rate")
        return TuneResult(w, "profile", False, False,
                          f"the best-matching turn (profile RMS {e:.4g}) sits on the {end} bound: "
                          "weights are not identifiable", target_upsilon, s.upsilon, solves,
                          time.perf_counter() - t0, end, history, match="profile", profile_rms=e)
    converged = bool(getattr(opt, "success", True))
    return TuneResult(w, "profile", converged, True,
                      f"{'converged' if converged else 'not converged'}: profile RMS {e:.4g} at log10(w_t/w_s) "
                      f"{best:.5f} after {solves} solves ({stage1.solves} to bracket upsilon)",
                      target_upsilon, s.upsilon, solves, time.perf_counter() - t0, None, history,
                      match="profile", profile_rms=e)


def profile_summary(turn: Trajectory, demos: Sequence[Trajectory]) -> dict[str, Any]:
    """Both figures for one planned turn against a demonstration set: the upsilon error (the paper's
    percentage error) and the profile RMS."""
    ups = np.array([d.upsilon for d in demos])
    target = float(np.mean(ups))
    return {"upsilon_error_pct": 100.0 * abs(turn.upsilon - target) / target,
            "profile_rms": profile_rms(turn, mean_profile(demos))}


__all__ = ["Profile", "ProfileSource", "aligned", "match_profile", "mean_profile", "profile_rms",
           "profile_summary"]

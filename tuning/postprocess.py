"""Post-processing of demonstrated turns, paper section 3.3, one function per step.

Every step takes a demonstration (a :class:`~planner.types.Trajectory`) and
returns ``(processed, StepReport)``; a step that discards the demonstration
returns ``None`` and says why. :func:`postprocess` runs them in order:

1. :func:`align_space` (3.3 step 1): start at (0, 0), initial heading 0;
   :func:`trim_level` keeps only ~1 s of wings-level flight either side.
2. :func:`fit_profiles` (step 2.1): degree-11 polynomials for bank and speed;
   the roll rate becomes the analytic derivative of the bank polynomial.
   :func:`reject_multi_peak` (2.2): discard when the smoothed bank has more
   than one peak. :func:`crop_at_inflections` (2.3), :func:`taper_ends` (2.4)
   and :func:`resynthesise` (2.5) are the paper's "visual" steps; by
   construction they keep the smoothed profile's max and min roll rate
   (see :func:`taper_ends`).
3. :func:`align_peak_times` (3.1) and :func:`reject_outliers` (3.2) act on the
   whole set.

``upsilon`` of a processed demonstration is that of the *smoothed* roll rate
(the polynomial derivative), never of the raw, noisy one.

Frames and units: positions NED [m], angles [rad], speed [m/s], time [s];
bank positive right wing down; a right turn has a positive heading change.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

import numpy as np
from numpy.polynomial import Polynomial

from planner.types import G_MPS2, Trajectory

from .extract import count_peaks, require_nonnegative

Demo = Trajectory


@dataclass(frozen=True)
class PostprocessConfig:
    """Settings of section 3.3.

    Attributes
    ----------
    degree : polynomial degree for bank and speed (paper: 11).
    peak_prominence_min_deg, peak_prominence_fraction : a maximum of the smoothed
        bank (signed toward the turn) is a *peak* when its prominence is at least
        ``max(peak_prominence_min_deg, peak_prominence_fraction * peak bank)``.
    peak_saddle_fraction : a maximum other than the highest counts only when the
        smoothed bank between it and the highest falls to at most this fraction of
        the peak bank: two lobes with the bank (nearly) back to level between them
        are two turns; a dip that holds more bank is the bank eased inside one turn.
    trim_level_s : wings-level flight kept either side of the banked part before
        fitting [s] (None = fit the whole window); see :func:`trim_level`.
    level_bank_deg : |bank| at or below which flight is wings-level [deg].
    crop : run the visual steps 2.3-2.5 (crop, taper, re-synthesis).
    align_time_to_s : time at which every bank maximum is put; None = the latest
        peak time in the set (so no demonstration gets negative times).
    outlier_mad_k : a demonstration is an outlier when its upsilon or peak bank is
        further than ``k * 1.4826 * MAD`` from the set median ...
    outlier_min_relative : ... and further than this fraction of the median.
    residual_max_fraction : or when the RMS residual of the bank fit exceeds this
        fraction of the peak bank (it does not fit the single-peak profile).
    min_outlier_set : below this many demonstrations the MAD test is skipped.
    """

    degree: int = 11
    peak_prominence_min_deg: float = 1.0
    peak_prominence_fraction: float = 0.1
    peak_saddle_fraction: float = 0.25
    trim_level_s: float | None = 1.0
    level_bank_deg: float = 1.0
    crop: bool = True
    align_time_to_s: float | None = None
    outlier_mad_k: float = 3.0
    outlier_min_relative: float = 0.05
    residual_max_fraction: float = 0.2
    min_outlier_set: int = 3

    def __post_init__(self) -> None:
        if not isinstance(self.degree, int) or not 1 <= self.degree <= 30:
            raise ValueError(f"PostprocessConfig.degree must be an integer in [1, 30], got {self.degree!r}")
        for name in ("peak_prominence_min_deg", "peak_prominence_fraction", "peak_saddle_fraction", "outlier_mad_k",
                     "outlier_min_relative", "residual_max_fraction"):
            require_nonnegative(f"PostprocessConfig.{name}", getattr(self, name))


@dataclass(frozen=True)
class StepReport:
    """What one step did to one demonstration."""

    step: str
    demo_id: str
    kept: bool
    reason: str
    details: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PostprocessReport:
    """Per demonstration, the reports of every step it went through (in order)."""

    config: PostprocessConfig
    steps: dict[str, tuple[StepReport, ...]]

    @property
    def kept_ids(self) -> list[str]:
        return [d for d, reps in self.steps.items() if all(r.kept for r in reps)]

    @property
    def discarded(self) -> dict[str, StepReport]:
        """Demonstration id -> the report of the step that discarded it."""
        return {d: next(r for r in reps if not r.kept) for d, reps in self.steps.items()
                if any(not r.kept for r in reps)}

    def summary(self) -> list[str]:
        lines = []
        for d, reps in self.steps.items():
            last = reps[-1]
            lines.append(f"{d}: {'kept' if all(r.kept for r in reps) else 'DISCARDED at ' + last.step}: "
                         f"{last.reason}")
        return lines

    def to_dict(self) -> dict[str, Any]:
        return {"config": asdict(self.config),
                "steps": {d: [asdict(r) for r in reps] for d, reps in self.steps.items()}}


def demo_id(demo: Demo, index: int) -> str:
    """``meta["id"]`` when set, else ``"<source>@<t_start_log_s>"``, else the index."""
    if "id" in demo.meta:
        return str(demo.meta["id"])
    if demo.meta.get("source") and "t_start_log_s" in demo.meta:
        return f"{demo.meta['source']}@{float(demo.meta['t_start_log_s']):.2f}s"
    return f"demo{index}"


def _with(demo: Demo, meta_update: dict[str, Any] | None = None, **arrays: np.ndarray) -> Demo:
    kw = {k: arrays.get(k, getattr(demo, k)) for k in ("t", "x", "y", "z", "psi", "phi", "phi_dot", "v")}
    meta = dict(demo.meta)
    if meta_update:
        meta.update(meta_update)
    return Trajectory(**kw, meta=meta)


def _turn_sign(demo: Demo) -> float:
    return 1.0 if demo.delta_psi >= 0 else -1.0


# ---------------------------------------------------------------- step 1
def align_space(demo: Demo, demo_id: str = "") -> tuple[Demo, StepReport]:
    """Step 1.2: translate to start at (0, 0), rotate so the initial heading is 0; t starts at 0.

    Positions are rotated by ``-psi0`` about the start point, ``psi -= psi0``;
    z, bank, roll rate and speed are unchanged.
    """
    psi0 = float(demo.psi[0])
    dx, dy = demo.x - demo.x[0], demo.y - demo.y[0]
    c, s = math.cos(psi0), math.sin(psi0)
    x = c * dx + s * dy
    y = -s * dx + c * dy
    out = _with(demo, {"aligned_psi0_rad": psi0}, t=demo.t - demo.t[0], x=x, y=y, psi=demo.psi - psi0)
    return out, StepReport("align_space", demo_id, True, f"moved to (0, 0), rotated by {-math.degrees(psi0):.1f} deg",
                           {"psi0_deg": math.degrees(psi0)})


def trim_level(demo: Demo, keep_s: float = 1.0, level_bank_deg: float = 1.0,
               demo_id: str = "") -> tuple[Demo | None, StepReport]:
    """Step 1.1 (the end of "extract the turn"): keep at most ``keep_s`` of wings-level
    flight (|bank| <= ``level_bank_deg``) before the first and after the last banked sample.

    Why: a degree-11 polynomial spread over long straight margins fits the turn
    itself poorly (it rings at the window ends); trimming makes the fit
    independent of how much margin the extraction left.
    """
    banked = np.flatnonzero(np.abs(demo.phi) > math.radians(level_bank_deg))
    if banked.size == 0:
        return None, StepReport("trim_level", demo_id, False, f"bank never exceeds {level_bank_deg:g} deg")
    t_lo, t_hi = demo.t[banked[0]] - keep_s, demo.t[banked[-1]] + keep_s
    sel = (demo.t >= t_lo) & (demo.t <= t_hi)
    kw = {k: getattr(demo, k)[sel] for k in ("t", "x", "y", "z", "psi", "phi", "phi_dot", "v")}
    out = Trajectory(**kw, meta=dict(demo.meta))
    return out, StepReport("trim_level", demo_id, True,
                           f"kept {out.t[0]:.1f}-{out.t[-1]:.1f} s ({int(np.count_nonzero(~sel))} level samples trimmed)",
                           {"t_start_s": float(out.t[0]), "t_end_s": float(out.t[-1])})


# ---------------------------------------------------------------- step 2
def _poly(meta: dict[str, Any], key: str) -> Polynomial:
    d = meta["smoothing"][key]
    return Polynomial(d["coef"], domain=d["domain"], window=d["window"])


def _poly_dict(p: Polynomial) -> dict[str, list[float]]:
    return {"coef": p.coef.tolist(), "domain": p.domain.tolist(), "window": p.window.tolist()}


def fit_profiles(demo: Demo, degree: int = 11, demo_id: str = "") -> tuple[Demo, StepReport]:
    """Step 2.1: least-squares polynomials of ``degree`` for bank phi(t) and speed v(t).

    ``Polynomial.fit`` maps t onto [-1, 1] first, which keeps degree 11 well
    conditioned. The returned demonstration has the fitted phi and v, and
    ``phi_dot = d/dt`` of the bank polynomial (analytic). The polynomials are
    stored in ``meta["smoothing"]`` (coefficients, domain, window) with the
    RMS residuals [deg] and [m/s].
    """
    if demo.t.size <= degree:
        raise ValueError(f"fit_profiles: {demo.t.size} samples cannot fit a degree-{degree} polynomial")
    pb = Polynomial.fit(demo.t, demo.phi, degree)
    pv = Polynomial.fit(demo.t, demo.v, degree)
    phi, v = pb(demo.t), pv(demo.t)
    res_b = float(np.sqrt(np.mean((phi - demo.phi) ** 2)))
    res_v = float(np.sqrt(np.mean((v - demo.v) ** 2)))
    smoothing = {"degree": degree, "bank": _poly_dict(pb), "speed": _poly_dict(pv),
                 "bank_rms_residual_deg": math.degrees(res_b), "speed_rms_residual_mps": res_v,
                 "raw_upsilon_deg_s": math.degrees(demo.upsilon)}
    out = _with(demo, {"smoothing": smoothing}, phi=phi, phi_dot=pb.deriv(1)(demo.t), v=v)
    return out, StepReport("fit_profiles", demo_id, True,
                           f"degree {degree}: bank RMS residual {math.degrees(res_b):.2f} deg, "
                           f"speed {res_v:.2f} m/s",
                           {"bank_rms_residual_deg": math.degrees(res_b), "speed_rms_residual_mps": res_v,
                            "upsilon_raw_deg_s": math.degrees(demo.upsilon),
                            "upsilon_smoothed_deg_s": math.degrees(out.upsilon)})


def bank_peak_prominence_rad(peak_bank_rad: float, config: PostprocessConfig) -> float:
    """The prominence a smoothed-bank maximum needs to count as a peak [rad]."""
    return max(math.radians(config.peak_prominence_min_deg), config.peak_prominence_fraction * abs(peak_bank_rad))


def reject_multi_peak(demo: Demo, config: PostprocessConfig = PostprocessConfig(),
                      demo_id: str = "") -> tuple[Demo | None, StepReport]:
    """Step 2.2: discard a demonstration whose smoothed bank has more than one peak.

    The bank is signed toward the turn (``sign(delta_psi) * phi``); a peak is a
    maximum with prominence >= :func:`bank_peak_prominence_rad` (default
    ``max(1 deg, 10 % of the peak bank)``) whose bank exceeds ``level_bank_deg``,
    evaluated on a fine grid of the bank polynomial. Without the height
    condition, a window that starts in level flight with the bank a few degrees
    the other way has a "peak" at its first sample (seen on a real log).
    """
    pb = _poly(demo.meta, "bank")
    tt = np.linspace(demo.t[0], demo.t[-1], max(2000, demo.t.size))
    signed = _turn_sign(demo) * pb(tt)
    prom = bank_peak_prominence_rad(float(np.max(signed)), config)
    # A maximum that is itself wings-level (a window edge in level flight) is not a peak of the turn.
    saddle = config.peak_saddle_fraction * float(np.max(signed))
    n = count_peaks(signed, prom, min_height=math.radians(config.level_bank_deg), max_saddle=saddle)
    details = {"peaks": n, "prominence_deg": math.degrees(prom), "saddle_max_deg": math.degrees(saddle)}
    if n != 1:
        return None, StepReport("reject_multi_peak", demo_id, False,
                                f"{n} peaks in the smoothed bank (prominence >= {math.degrees(prom):.2f} deg, "
                                f"bank between them <= {math.degrees(saddle):.2f} deg)", details)
    return demo, StepReport("reject_multi_peak", demo_id, True, "one bank peak", details)


def _peak_and_inflections(demo: Demo) -> tuple[float, float | None, float | None]:
    """Time of the bank maximum (toward the turn) and the inflection points around it.

    The inflection points are zeros of the bank polynomial's second derivative;
    before the peak the one where the roll rate toward the turn is largest,
    after it the one where it is most negative. When the smoothed bank is a
    clean bell these are the zeros nearest the peak; when it has a plateau
    (a bank-limited turn) the polynomial wiggles there add zeros of small roll
    rate, which this choice skips, so the crop keeps the profile's max and min
    roll rate.
    """
    pb = _poly(demo.meta, "bank")
    s = _turn_sign(demo)
    tt = np.linspace(demo.t[0], demo.t[-1], max(4000, demo.t.size))
    tpk = float(tt[np.argmax(s * pb(tt))])
    roots = pb.deriv(2).roots()
    real = np.sort(roots[np.abs(roots.imag) < 1e-9].real)
    real = real[(real > demo.t[0]) & (real < demo.t[-1])]
    rate = pb.deriv(1)
    before, after = real[real < tpk], real[real > tpk]
    t1 = float(before[np.argmax(s * rate(before))]) if before.size else None
    t2 = float(after[np.argmin(s * rate(after))]) if after.size else None
    return tpk, t1, t2


def crop_at_inflections(demo: Demo, demo_id: str = "") -> tuple[Demo | None, StepReport]:
    """Step 2.3: keep only ``[t1, t2]``, the inflection points of the smoothed bank
    around the peak (zeros of its second derivative, where the smoothed roll
    rate has its max and min; see :func:`_peak_and_inflections`).

    Discards the demonstration when no inflection point lies on one side of
    the peak inside the window, or when the bank at an inflection point is not
    toward the turn (no bell-shaped profile to crop).
    """
    if "smoothing" not in demo.meta:
        raise ValueError("crop_at_inflections needs a demonstration smoothed by fit_profiles (meta['smoothing'] missing)")
    tpk, t1, t2 = _peak_and_inflections(demo)
    s = _turn_sign(demo)
    pb, pv = _poly(demo.meta, "bank"), _poly(demo.meta, "speed")
    if t1 is None or t2 is None:
        side = "before" if t1 is None else "after"
        return None, StepReport("crop_at_inflections", demo_id, False,
                                f"no inflection point of the smoothed bank {side} the peak at {tpk:.1f} s")
    if s * pb(t1) <= 0 or s * pb(t2) <= 0:
        return None, StepReport("crop_at_inflections", demo_id, False,
                                "bank at an inflection point is not toward the turn")
    inner = demo.t[(demo.t > t1) & (demo.t < t2)]
    t = np.concatenate([[t1], inner, [t2]])
    interp = {k: np.interp(t, demo.t, getattr(demo, k)) for k in ("x", "y", "z", "psi")}
    out = _with(demo, {"crop_s": [t1, t2], "peak_time_s": tpk}, t=t, phi=pb(t), phi_dot=pb.deriv(1)(t),
                v=pv(t), **interp)
    return out, StepReport("crop_at_inflections", demo_id, True,
                           f"cropped to [{t1:.2f}, {t2:.2f}] s around the peak at {tpk:.2f} s",
                           {"t1_s": t1, "t2_s": t2, "peak_time_s": tpk})


def _ramp(phi_k: float, rate_k: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A ramp that carries the bank from ``phi_k`` to exactly 0, moving away from a crop point.

    ``tau`` runs away from the crop point (backwards in time before the turn,
    forwards after it) and ``rate_k = d phi / d tau`` there (opposite in sign to
    ``phi_k``). ``d phi/d tau = rate_k (1 + cos(pi tau / T)) / 2`` with
    ``T = -2 phi_k / rate_k``: its integral is exactly ``-phi_k``, its slope (the
    roll acceleration) is 0 at both ends, so it joins an inflection point
    smoothly, and its magnitude never exceeds ``|rate_k|``.
    Returns tau (0..T), bank, and ``d phi / d tau``.
    """
    T = -2.0 * phi_k / rate_k
    n = max(3, int(math.ceil(T / dt)) + 1)
    tau = np.linspace(0.0, T, n)
    rate = rate_k * (1 + np.cos(np.pi * tau / T)) / 2
    bank = phi_k + rate_k * (tau / 2 + T / (2 * np.pi) * np.sin(np.pi * tau / T))
    bank[-1] = 0.0
    return tau, bank, rate


def taper_ends(demo: Demo, demo_id: str = "") -> tuple[Demo | None, StepReport]:
    """Step 2.4: extend a cropped profile so the bank rises from 0 and decays back to 0.

    At each crop point (an inflection point) the bank is ``phi_k`` and the roll
    rate is the profile's extreme ``p_k``; a raised-cosine roll-rate ramp
    (:func:`_ramp`) runs from ``p_k`` to 0 and carries the bank from
    ``phi_k`` to exactly 0. The roll rate stays between the profile's max and
    min, so ``upsilon`` is unchanged, and the roll acceleration is continuous
    (0 at the joins). Speed is held at its crop-point value. Time restarts at 0.
    """
    dt = float(np.median(np.diff(demo.t))) if demo.t.size > 2 else 0.1
    phi1, p1 = float(demo.phi[0]), float(demo.phi_dot[0])
    phi2, p2 = float(demo.phi[-1]), float(demo.phi_dot[-1])
    if phi1 * p1 <= 0 or phi2 * p2 >= 0:
        return None, StepReport("taper_ends", demo_id, False,
                                "roll rate at the crop points does not lead the bank toward / back from the peak")
    tau1, bank1, rate1 = _ramp(phi1, -p1, dt)  # tau backwards in time: phi_dot = -d phi/d tau
    tau2, bank2, rate2 = _ramp(phi2, p2, dt)
    T1, T2 = float(tau1[-1]), float(tau2[-1])
    t0 = demo.t[0] - T1
    t = np.concatenate([(demo.t[0] - tau1[::-1])[:-1], demo.t, (demo.t[-1] + tau2)[1:]]) - t0
    phi = np.concatenate([bank1[::-1][:-1], demo.phi, bank2[1:]])
    phi_dot = np.concatenate([-rate1[::-1][:-1], demo.phi_dot, rate2[1:]])
    n1, n2 = tau1.size - 1, tau2.size - 1
    other = {k: np.concatenate([np.full(n1, getattr(demo, k)[0]), getattr(demo, k), np.full(n2, getattr(demo, k)[-1])])
             for k in ("x", "y", "z", "psi", "v")}
    meta: dict[str, Any] = {"taper_s": [T1, T2]}
    if "peak_time_s" in demo.meta:
        meta["peak_time_s"] = float(demo.meta["peak_time_s"]) - t0
    out = _with(demo, meta, t=t, phi=phi, phi_dot=phi_dot, **other)
    return out, StepReport("taper_ends", demo_id, True, f"ramps of {T1:.2f} s and {T2:.2f} s added",
                           {"ramp_in_s": T1, "ramp_out_s": T2})


def resynthesise(demo: Demo, demo_id: str = "") -> tuple[Demo, StepReport]:
    """Step 2.5: recompute heading and path from bank and speed with the coordinated-turn model.

    ``psi' = g tan(phi) / v``, ``x' = v cos(psi)``, ``y' = v sin(psi)``
    (trapezoidal), from the demonstration's first psi, x, y.
    """
    from scipy.integrate import cumulative_trapezoid  # here: a flight imports this module but never calls this

    psi = demo.psi[0] + cumulative_trapezoid(G_MPS2 * np.tan(demo.phi) / demo.v, demo.t, initial=0.0)
    x = demo.x[0] + cumulative_trapezoid(demo.v * np.cos(psi), demo.t, initial=0.0)
    y = demo.y[0] + cumulative_trapezoid(demo.v * np.sin(psi), demo.t, initial=0.0)
    before = demo.meta.get("heading_change_deg", math.degrees(demo.delta_psi))
    out = _with(demo, {"resynthesised": True}, psi=psi, x=x, y=y, z=np.full_like(demo.t, float(np.mean(demo.z))))
    return out, StepReport("resynthesise", demo_id, True,
                           f"heading change {math.degrees(out.delta_psi):+.1f} deg after re-synthesis "
                           f"({float(before):+.1f} deg measured)",
                           {"delta_psi_deg": math.degrees(out.delta_psi), "delta_psi_measured_deg": float(before)})


# ---------------------------------------------------------------- step 3
def peak_time(demo: Demo) -> float:
    """Time of the bank maximum toward the turn [s] (``meta["peak_time_s"]`` when known)."""
    if "peak_time_s" in demo.meta:
        return float(demo.meta["peak_time_s"])
    return float(demo.t[np.argmax(_turn_sign(demo) * demo.phi)])


def align_peak_times(demos: Sequence[Demo], align_to_s: float | None = None,
                     ids: Sequence[str] | None = None) -> tuple[list[Demo], list[StepReport]]:
    """Step 3.1: shift each demonstration's time so its bank maximum occurs at ``align_to_s``
    (default: the latest peak time of the set)."""
    ids = list(ids) if ids is not None else [demo_id(d, i) for i, d in enumerate(demos)]
    peaks = [peak_time(d) for d in demos]
    target = float(max(peaks)) if align_to_s is None and peaks else float(align_to_s or 0.0)
    out, reps = [], []
    for d, tp, i in zip(demos, peaks, ids):
        shift = target - tp
        out.append(_with(d, {"peak_time_s": target, "time_shift_s": shift}, t=d.t + shift))
        reps.append(StepReport("align_peak_times", i, True, f"shifted by {shift:+.2f} s (peak at {target:.2f} s)",
                               {"shift_s": shift, "peak_time_s": target}))
    return out, reps


def _robust_outliers(values: np.ndarray, k: float, min_rel: float) -> np.ndarray:
    med = float(np.median(values))
    mad = 1.4826 * float(np.median(np.abs(values - med)))
    dev = np.abs(values - med)
    return (dev > k * mad) & (dev > min_rel * abs(med))


def reject_outliers(demos: Sequence[Demo], config: PostprocessConfig = PostprocessConfig(),
                    ids: Sequence[str] | None = None) -> tuple[list[Demo], list[StepReport]]:
    """Step 3.2: discard demonstrations that do not fit the set or the assumed profile.

    Rule: a demonstration is an outlier when (a) the RMS residual of its bank
    fit exceeds ``residual_max_fraction`` of its peak bank (it is not the
    single-peak profile of the paper's Figure 3.1), or, with at least
    ``min_outlier_set`` demonstrations, (b) its upsilon or its peak bank lies
    further than ``outlier_mad_k * 1.4826 * MAD`` from the set median *and*
    further than ``outlier_min_relative`` times the median.
    """
    ids = list(ids) if ids is not None else [demo_id(d, i) for i, d in enumerate(demos)]
    ups = np.array([d.upsilon for d in demos])
    bank = np.array([d.max_bank for d in demos])
    n = len(demos)
    use_mad = n >= config.min_outlier_set
    out_u = _robust_outliers(ups, config.outlier_mad_k, config.outlier_min_relative) if use_mad else np.zeros(n, bool)
    out_b = _robust_outliers(bank, config.outlier_mad_k, config.outlier_min_relative) if use_mad else np.zeros(n, bool)
    kept, reps = [], []
    med_u = float(np.median(ups)) if n else 0.0
    med_b = float(np.median(bank)) if n else 0.0
    for j, (d, i) in enumerate(zip(demos, ids)):
        res = d.meta.get("smoothing", {}).get("bank_rms_residual_deg")
        details = {"upsilon_deg_s": math.degrees(ups[j]), "peak_bank_deg": math.degrees(bank[j]),
                   "median_upsilon_deg_s": math.degrees(med_u), "median_peak_bank_deg": math.degrees(med_b),
                   "mad_test": use_mad}
        if res is not None and res > config.residual_max_fraction * math.degrees(bank[j]):
            reason = (f"bank fit residual {res:.2f} deg > {config.residual_max_fraction:g} x peak bank "
                      f"{math.degrees(bank[j]):.1f} deg: not the assumed single-peak profile")
        elif out_u[j]:
            reason = (f"upsilon {math.degrees(ups[j]):.2f} deg/s is an outlier (median "
                      f"{math.degrees(med_u):.2f}, > {config.outlier_mad_k:g} MAD)")
        elif out_b[j]:
            reason = (f"peak bank {math.degrees(bank[j]):.1f} deg is an outlier (median "
                      f"{math.degrees(med_b):.1f}, > {config.outlier_mad_k:g} MAD)")
        else:
            kept.append(d)
            reps.append(StepReport("reject_outliers", i, True, "within the set" if use_mad else
                                   f"MAD test skipped (fewer than {config.min_outlier_set} demonstrations)", details))
            continue
        reps.append(StepReport("reject_outliers", i, False, reason, details))
    return kept, reps


# ---------------------------------------------------------------- all steps
def postprocess(demos: Sequence[Demo], config: PostprocessConfig = PostprocessConfig()
                ) -> tuple[list[Demo], PostprocessReport]:
    """Run section 3.3 in order on every demonstration; returns the survivors and the report.

    Each survivor's ``meta["id"]`` is set, ``meta["postprocessed"]`` is True,
    and its ``phi_dot`` is the smoothed (polynomial-derivative) roll rate, so
    ``.upsilon`` is the smoothed upsilon.
    """
    steps: dict[str, list[StepReport]] = {}
    survivors: list[Demo] = []
    ids: list[str] = []
    for index, demo in enumerate(demos):
        did = demo_id(demo, index)
        if did in steps:
            did = f"{did}#{index}"
        reps: list[StepReport] = []
        steps[did] = reps
        d: Demo | None = _with(demo, {"id": did})
        d, r = align_space(d, did)
        reps.append(r)
        if config.trim_level_s is not None:
            d, r = trim_level(d, config.trim_level_s, config.level_bank_deg, did)
            reps.append(r)
            if d is None:
                continue
            d = _with(d, t=d.t - d.t[0])
        try:
            d, r = fit_profiles(d, config.degree, did)
        except ValueError as exc:
            reps.append(StepReport("fit_profiles", did, False, str(exc)))
            continue
        reps.append(r)
        d, r = reject_multi_peak(d, config, did)
        reps.append(r)
        if d is None:
            continue
        if config.crop:
            for fn in (crop_at_inflections, taper_ends, resynthesise):
                d, r = fn(d, did)
                reps.append(r)
                if d is None:
                    break
            if d is None:
                continue
        survivors.append(d)
        ids.append(did)
    aligned, reps3 = align_peak_times(survivors, config.align_time_to_s, ids)
    for r in reps3:
        steps[r.demo_id].append(r)
    kept, reps4 = reject_outliers(aligned, config, ids)
    for r in reps4:
        steps[r.demo_id].append(r)
    kept = [_with(d, {"postprocessed": True}) for d in kept]
    return kept, PostprocessReport(config, {k: tuple(v) for k, v in steps.items()})


__all__ = ["PostprocessConfig", "PostprocessReport", "StepReport", "align_peak_times", "align_space",
           "bank_peak_prominence_rad", "crop_at_inflections", "demo_id", "fit_profiles", "peak_time",
           "postprocess", "reject_multi_peak", "reject_outliers", "resynthesise", "taper_ends", "trim_level"]


def smoothed_upsilon(turn: Demo, config: PostprocessConfig = PostprocessConfig()) -> float:
    """``upsilon`` [rad/s] of any turn after the same smoothing the demonstrations get.

    Steps 1.2 (space alignment), 1.1 (trim to the banked part) and 2.1 (the
    degree-``config.degree`` polynomial fit of bank, roll rate as its
    derivative); the visual steps 2.3-2.5 do not change the maximum and minimum
    roll rate, so they are skipped. Used for flown turns, so that they are
    compared with the demonstrations like for like. ``turn.phi`` must be bank
    relative to wings-level trim.
    """
    d, _ = align_space(turn)
    if config.trim_level_s is not None:
        trimmed, _ = trim_level(d, config.trim_level_s, config.level_bank_deg)
        if trimmed is not None:
            d = _with(trimmed, t=trimmed.t - trimmed.t[0])
    d, _ = fit_profiles(d, config.degree)
    return d.upsilon

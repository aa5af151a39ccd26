"""Segmentation of a :class:`FlightRecord` and extraction of coordinated turns.

Two entry points:

* :func:`segment` labels every sample with a kinematic state and groups runs
  of one label into :class:`Segment` s (``straight_level``, ``turning``,
  ``hover``, ``climb``, ``descent``, ``takeoff_landing``).
* :func:`extract_turns` finds every stretch where the aircraft yaws or banks,
  widens it to level flight on both sides plus a margin, and decides for each
  candidate whether it is a coordinated turn of the requested heading change.
  Every candidate is reported, kept or not, with the reason.

A kept turn becomes a *demonstration*: a planner :class:`~planner.types.Trajectory`
(t from 0 at the start of the window; x, y, z NED [m] as logged; psi, phi [rad];
phi_dot the Euler roll rate [rad/s]; v ground speed [m/s]) whose ``meta`` holds
the source file, format, time range in the log, heading change and direction.
Left turns are kept and flagged (``meta["direction"] == "left"``); mirror them
with :meth:`Trajectory.mirrored` to pool them with right turns.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.signal import find_peaks

from planner.kinematics import euler_roll_rate as _euler_roll_rate
from planner.types import G_MPS2, Trajectory

from .record import FlightRecord

Demonstration = Trajectory
"""A demonstration is a planner trajectory cut from a log (metadata in ``meta``)."""

LABELS = ("straight_level", "turning", "hover", "climb", "descent", "takeoff_landing")


def require_nonnegative(label: str, value: Any) -> None:
    """ValueError naming ``label`` unless ``value`` is a finite number >= 0 (the configs' field check)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ValueError(f"{label} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class SegmentConfig:
    """Thresholds of the kinematic states and of turn acceptance.

    Attributes
    ----------
    hover_speed_max_mps : ground speed below which the aircraft hovers.
    forward_speed_min_mps : a turn flown slower than this is not a forward-flight turn.
    turn_rate_min_deg_s : smoothed |heading rate| above which the aircraft is turning.
    bank_turn_min_deg : |bank| above which a forward-flying aircraft is turning.
    level_bank_max_deg : |bank| below which (and heading rate below
        ``turn_rate_min_deg_s``) flight counts as wings-level.
    climb_rate_min_mps : |vertical speed| above which the aircraft climbs/descends.
    near_ground_height_m : height above the lowest point of the log below which
        a slow aircraft is taking off or landing (used only when the log spans
        more than 3 times this height, i.e. it contains a climb from the ground).
    smooth_window_s : moving-average window for heading rate and bank [s].
    min_segment_s : segments shorter than this are absorbed into their neighbour.
    merge_gap_s : turning stretches separated by less than this are one candidate.
    min_candidate_s : yawing/banking stretches shorter than this (after merging)
        are noise, not candidates.
    margin_s : straight flight kept before and after a turn [s].
    min_margin_s : a turn with less level flight than this on either side is cut by the log.
    bank_max_deg : |bank| beyond this is a roll or loop, not a coordinated turn.
    pitch_max_deg : |pitch| beyond this is a loop.
    track_error_max_deg : ground track vs heading difference beyond this is not forward flight.
    peak_prominence_min_deg, peak_prominence_fraction : a bank peak counts when its
        prominence is at least ``max(min_deg, fraction * peak bank)``.
    coordination_min_fraction : measured peak bank must be at least this fraction of
        the coordinated-turn bank ``atan(v psi_dot / g)`` at the peak heading rate.
    """

    hover_speed_max_mps: float = 5.0
    forward_speed_min_mps: float = 10.0
    turn_rate_min_deg_s: float = 1.5
    bank_turn_min_deg: float = 3.0
    level_bank_max_deg: float = 2.0
    climb_rate_min_mps: float = 1.5
    near_ground_height_m: float = 3.0
    smooth_window_s: float = 1.0
    min_segment_s: float = 1.0
    merge_gap_s: float = 1.0
    min_candidate_s: float = 2.0
    margin_s: float = 3.0
    min_margin_s: float = 0.5
    bank_max_deg: float = 75.0
    pitch_max_deg: float = 60.0
    track_error_max_deg: float = 30.0
    peak_prominence_min_deg: float = 3.0
    peak_prominence_fraction: float = 0.15
    coordination_min_fraction: float = 0.5

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            require_nonnegative(f"SegmentConfig.{name}", value)


@dataclass(frozen=True)
class Segment:
    """A run of samples ``[i_start, i_end)`` with one kinematic label."""

    label: str
    i_start: int
    i_end: int
    t_start_s: float
    t_end_s: float
    heading_change_deg: float
    mean_speed_mps: float


@dataclass(frozen=True)
class TurnCandidate:
    """One yawing or banking stretch of a log and the verdict on it."""

    heading_change_deg: float
    peak_bank_deg: float
    mean_speed_mps: float
    t_start_s: float
    t_end_s: float
    kept: bool
    reason: str
    demonstration: Demonstration | None = None


@dataclass(frozen=True)
class ExtractionReport:
    """Everything :func:`extract_turns` found, kept or rejected."""

    source: str
    heading_change_deg: float
    tolerance_deg: float
    direction: str
    config: SegmentConfig
    segments: tuple[Segment, ...]
    candidates: tuple[TurnCandidate, ...]

    @property
    def kept(self) -> list[TurnCandidate]:
        return [c for c in self.candidates if c.kept]

    @property
    def rejected(self) -> list[TurnCandidate]:
        return [c for c in self.candidates if not c.kept]

    @property
    def demonstrations(self) -> list[Demonstration]:
        return [c.demonstration for c in self.candidates if c.demonstration is not None]

    def settings(self) -> dict[str, Any]:
        """The extraction settings (for provenance in a demonstration set)."""
        return {"heading_change_deg": self.heading_change_deg, "tolerance_deg": self.tolerance_deg,
                "direction": self.direction, "config": asdict(self.config)}

    def summary(self) -> list[str]:
        """One line per candidate."""
        return [f"{c.t_start_s:8.1f}-{c.t_end_s:8.1f} s  dpsi {c.heading_change_deg:+7.1f} deg  "
                f"bank {c.peak_bank_deg:5.1f} deg  v {c.mean_speed_mps:5.1f} m/s  "
                f"{'KEPT' if c.kept else 'rejected'}: {c.reason}" for c in self.candidates]


# ---------------------------------------------------------------- helpers
def _moving_average(a: np.ndarray, t: np.ndarray, window_s: float) -> np.ndarray:
    if a.size < 3 or window_s <= 0:
        return a.copy()
    dt = float(np.median(np.diff(t)))
    k = max(1, int(round(window_s / dt)))
    if k <= 1:
        return a.copy()
    pad = k // 2
    padded = np.pad(a, (pad, k - 1 - pad), mode="edge")
    return np.convolve(padded, np.ones(k) / k, mode="valid")


def euler_roll_rate(record: FlightRecord) -> np.ndarray:
    """Euler roll rate ``phi_dot = p + tan(theta) (q sin phi + r cos phi)`` [rad/s]."""
    return _euler_roll_rate(record.p, record.q, record.r, record.phi, record.theta)


def heading_rate(record: FlightRecord, window_s: float) -> np.ndarray:
    """Smoothed d(psi)/dt of the unwrapped heading [rad/s]."""
    if len(record) < 2:
        return np.zeros(len(record))
    return _moving_average(np.gradient(record.psi, record.t), record.t, window_s)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index runs where ``mask`` is True."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _check_record(record: FlightRecord) -> None:
    if len(record) < 3:
        raise ValueError(f"{record.source or 'flight record'}: only {len(record)} samples, need at least 3")
    if np.any(np.diff(record.t) <= 0):
        raise ValueError(f"{record.source or 'flight record'}: field t is not strictly increasing")


# ---------------------------------------------------------------- segmentation
def label_samples(record: FlightRecord, config: SegmentConfig = SegmentConfig()) -> np.ndarray:
    """Per-sample kinematic label (an array of strings from :data:`LABELS`).

    Priority: takeoff_landing > hover > turning > climb/descent > straight_level.
    """
    _check_record(record)
    c = config
    speed = _moving_average(record.ground_speed, record.t, c.smooth_window_s)
    climb = _moving_average(-record.vd, record.t, c.smooth_window_s)  # up positive
    rate = np.abs(heading_rate(record, c.smooth_window_s))
    bank = np.abs(_moving_average(record.phi, record.t, c.smooth_window_s))
    # height above the lowest point of the log (z is down); a ground proxy only
    # when the log rises well above it (a flight logged at constant height has no ground in it)
    height = np.max(record.z) - record.z
    if np.ptp(height) < 3 * c.near_ground_height_m:
        height = np.full(len(record), np.inf)
    slow = speed < c.hover_speed_max_mps
    labels = np.full(len(record), "straight_level", dtype=object)
    labels[climb > c.climb_rate_min_mps] = "climb"
    labels[climb < -c.climb_rate_min_mps] = "descent"
    turning = (rate > math.radians(c.turn_rate_min_deg_s)) | (bank > math.radians(c.bank_turn_min_deg))
    labels[turning & ~slow] = "turning"
    labels[slow] = "hover"
    labels[slow & ((np.abs(climb) > c.climb_rate_min_mps) | (height < c.near_ground_height_m))] = "takeoff_landing"
    return labels


def segment(record: FlightRecord, config: SegmentConfig = SegmentConfig()) -> list[Segment]:
    """Group the per-sample labels into segments; runs shorter than ``min_segment_s``
    are absorbed into the preceding segment (or the following one at the start)."""
    labels = label_samples(record, config)
    t = record.t
    runs: list[list[Any]] = []
    for i, lab in enumerate(labels):
        if runs and runs[-1][0] == lab:
            runs[-1][2] = i + 1
        else:
            runs.append([lab, i, i + 1])
    merged: list[list[Any]] = []
    for lab, i0, i1 in runs:
        short = t[i1 - 1] - t[i0] < config.min_segment_s
        if merged and (short or merged[-1][0] == lab):
            merged[-1][2] = i1
        else:
            merged.append([lab, i0, i1])
    if len(merged) > 1 and t[merged[0][2] - 1] - t[merged[0][1]] < config.min_segment_s:
        merged[1][1] = merged[0][1]
        merged.pop(0)
    out = []
    for lab, i0, i1 in merged:
        j = i1 - 1
        out.append(Segment(str(lab), i0, i1, float(t[i0]), float(t[j]),
                           math.degrees(record.psi[j] - record.psi[i0]),
                           float(np.mean(record.ground_speed[i0:i1]))))
    return out


# ---------------------------------------------------------------- turns
def count_peaks(profile: np.ndarray, min_prominence: float) -> int:
    """Number of maxima of ``profile`` with prominence >= ``min_prominence``
    (plateaus and a maximum at either end count as peaks)."""
    padded = np.concatenate([[-np.inf], profile, [-np.inf]])
    peaks, _ = find_peaks(padded, prominence=min_prominence)
    return int(peaks.size)


def _active_runs(record: FlightRecord, c: SegmentConfig) -> list[tuple[int, int]]:
    rate = np.abs(heading_rate(record, c.smooth_window_s))
    bank = np.abs(_moving_average(record.phi, record.t, c.smooth_window_s))
    active = (rate > math.radians(c.turn_rate_min_deg_s)) | (bank > math.radians(c.bank_turn_min_deg))
    runs = _runs(active)
    merged: list[list[int]] = []
    for i0, i1 in runs:
        if merged and record.t[i0] - record.t[merged[-1][1] - 1] < c.merge_gap_s:
            merged[-1][1] = i1
        else:
            merged.append([i0, i1])
    return [(a, b) for a, b in merged if record.t[b - 1] - record.t[a] >= c.min_candidate_s]


def _level(record: FlightRecord, c: SegmentConfig) -> np.ndarray:
    rate = np.abs(heading_rate(record, c.smooth_window_s))
    bank = np.abs(_moving_average(record.phi, record.t, c.smooth_window_s))
    return (rate <= math.radians(c.turn_rate_min_deg_s)) & (bank <= math.radians(c.level_bank_max_deg))


def _window(record: FlightRecord, c: SegmentConfig, run: tuple[int, int], lo_limit: int, hi_limit: int,
            level: np.ndarray) -> tuple[int, int, str]:
    """Widen an active run to level flight plus the margin; '' or the reason it is cut."""
    t = record.t
    n = len(record)
    a, b = run
    while a > 0 and not level[a - 1]:
        a -= 1
    while b < n and not level[b]:
        b += 1
    cut = ""
    if a == 0 or t[a] - t[0] < c.min_margin_s:
        cut = "turn cut by the start of the log (less than %.1f s of level flight before it)" % c.min_margin_s
    elif b >= n or t[-1] - t[b - 1] < c.min_margin_s:
        cut = "turn cut by the end of the log (less than %.1f s of level flight after it)" % c.min_margin_s
    i0 = int(np.searchsorted(t, t[a] - c.margin_s, side="left"))
    i1 = int(np.searchsorted(t, t[min(b, n - 1)] + c.margin_s, side="right"))
    return max(i0, lo_limit, 0), min(i1, hi_limit, n), cut


def _verdict(rec: FlightRecord, c: SegmentConfig, dpsi_deg: float, target_deg: float, tol_deg: float,
             direction: str) -> str:
    """'' when the stretch is a coordinated turn of the requested size, else why not."""
    speed = rec.ground_speed
    bank_deg = np.degrees(rec.phi)
    mean_v = float(np.mean(speed))
    peak_bank = float(np.max(np.abs(bank_deg)))
    if peak_bank > c.bank_max_deg or float(np.max(np.abs(np.degrees(rec.theta)))) > c.pitch_max_deg:
        return (f"roll or loop: |bank| reached {peak_bank:.0f} deg, |pitch| "
                f"{float(np.max(np.abs(np.degrees(rec.theta)))):.0f} deg (limits {c.bank_max_deg:g}, "
                f"{c.pitch_max_deg:g} deg)")
    if mean_v < c.hover_speed_max_mps:
        return (f"flat pirouette at hover speed: ground speed {mean_v:.1f} m/s < {c.hover_speed_max_mps:g} m/s, "
                f"heading change {dpsi_deg:.0f} deg with peak bank {peak_bank:.1f} deg")
    if mean_v < c.forward_speed_min_mps:
        return f"not forward flight: mean ground speed {mean_v:.1f} m/s < {c.forward_speed_min_mps:g} m/s"
    moving = speed > c.hover_speed_max_mps
    track = np.unwrap(np.arctan2(rec.ve, rec.vn))
    err = np.degrees(np.abs(np.angle(np.exp(1j * (track - rec.psi)))))
    if np.any(moving) and float(np.max(err[moving])) > c.track_error_max_deg:
        return (f"not forward flight: ground track differs from heading by {float(np.max(err[moving])):.0f} deg "
                f"(> {c.track_error_max_deg:g} deg)")
    rate = heading_rate(rec, c.smooth_window_s)
    k = int(np.argmax(np.abs(rate)))
    coord_bank = math.degrees(math.atan(abs(speed[k] * rate[k]) / G_MPS2))
    if peak_bank < c.coordination_min_fraction * coord_bank:
        return (f"not coordinated (yaw without bank): peak bank {peak_bank:.1f} deg, a coordinated turn at this "
                f"heading rate needs ~{coord_bank:.1f} deg")
    sign = 1.0 if dpsi_deg >= 0 else -1.0
    signed_bank = sign * _moving_average(bank_deg, rec.t, c.smooth_window_s)
    if float(np.max(signed_bank)) < c.bank_turn_min_deg:
        return f"bank opposite to the heading change (peak bank toward the turn {float(np.max(signed_bank)):.1f} deg)"
    prominence = max(c.peak_prominence_min_deg, c.peak_prominence_fraction * float(np.max(signed_bank)))
    npk = count_peaks(signed_bank, prominence)
    if npk != 1:
        return f"{npk} bank peaks (prominence >= {prominence:.1f} deg): not a single coordinated turn"
    if direction != "any" and (("right" if dpsi_deg > 0 else "left") != direction):
        return f"wrong direction: a {'right' if dpsi_deg > 0 else 'left'} turn, {direction} requested"
    if abs(abs(dpsi_deg) - abs(target_deg)) > tol_deg:
        return f"heading change {dpsi_deg:+.1f} deg outside {abs(target_deg):g} +- {tol_deg:g} deg"
    return ""


def to_demonstration(rec: FlightRecord, dpsi_deg: float) -> Demonstration:
    """A trajectory from a record window: t from 0, v = ground speed, phi_dot = Euler roll rate."""
    t0 = float(rec.t[0])
    meta = {"source": rec.source, "format": rec.format, "t_start_log_s": t0, "t_end_log_s": float(rec.t[-1]),
            "heading_change_deg": dpsi_deg, "direction": "right" if dpsi_deg > 0 else "left",
            "mirrored": False, "kind": "flight"}
    return Trajectory(rec.t - t0, rec.x, rec.y, rec.z, rec.psi, rec.phi, euler_roll_rate(rec), rec.ground_speed,
                      meta=meta)


def extract_turns(record: FlightRecord, heading_change_deg: float = 90.0, tolerance_deg: float = 15.0,
                  config: SegmentConfig = SegmentConfig(), direction: str = "any") -> ExtractionReport:
    """Find every yawing or banking stretch and keep the coordinated turns of the requested size.

    Parameters
    ----------
    record : FlightRecord
    heading_change_deg : float
        Requested heading change [deg]; its magnitude is matched (sign ignored
        unless ``direction`` says otherwise).
    tolerance_deg : float
        Accepted |measured - requested| heading change [deg].
    config : SegmentConfig
    direction : {"any", "right", "left"}
        Turns in the other direction are rejected ("wrong direction").

    Returns
    -------
    ExtractionReport
        ``candidates`` in log order; each kept one carries a demonstration.

    Notes
    -----
    Rejections, in the order they are tested: cut by the start/end of the log;
    roll or loop (|bank| > ``bank_max_deg`` or |pitch| > ``pitch_max_deg``);
    flat pirouette at hover speed; not forward flight (slow, or ground track
    away from heading); not coordinated (bank far below ``atan(v psi_dot/g)``);
    bank opposite to the heading change; several bank peaks; wrong direction;
    heading change outside the tolerance.
    """
    if direction not in ("any", "right", "left"):
        raise ValueError(f"direction must be 'any', 'right' or 'left', got {direction!r}")
    if not (math.isfinite(tolerance_deg) and tolerance_deg >= 0):
        raise ValueError(f"tolerance_deg must be a finite number >= 0, got {tolerance_deg!r}")
    segments = tuple(segment(record, config))
    runs = _active_runs(record, config)
    level = _level(record, config)
    candidates = []
    for k, run in enumerate(runs):
        # margins stop halfway to the neighbouring stretches
        lo = 0 if k == 0 else (runs[k - 1][1] + run[0]) // 2
        hi = len(record) if k == len(runs) - 1 else (run[1] + runs[k + 1][0]) // 2
        i0, i1, cut = _window(record, config, run, lo, hi, level)
        rec = record.slice(i0, i1)
        dpsi = math.degrees(rec.psi[-1] - rec.psi[0])
        reason = cut or _verdict(rec, config, dpsi, heading_change_deg, tolerance_deg, direction)
        demo = None if reason else to_demonstration(rec, dpsi)
        if not reason:
            reason = f"coordinated {'right' if dpsi > 0 else 'left'} turn of {dpsi:+.1f} deg"
            if dpsi < 0:
                reason += " (left: mirror with Trajectory.mirrored() to pool with right turns)"
        candidates.append(TurnCandidate(dpsi, float(np.degrees(np.max(np.abs(rec.phi)))),
                                        float(np.mean(rec.ground_speed)), float(rec.t[0]), float(rec.t[-1]),
                                        demo is not None, reason, demo))
    return ExtractionReport(record.source, heading_change_deg, tolerance_deg, direction, config, segments,
                            tuple(candidates))


def record_from_trajectory(traj: Trajectory, *, source: str = "synthetic", fmt: str = "trajectory") -> FlightRecord:
    """A level-flight :class:`FlightRecord` of a trajectory (theta = 0, coordinated, no sideslip).

    Body rates follow from the Euler rates with theta = 0: ``p = phi_dot``,
    ``q = psi_dot sin(phi)``, ``r = psi_dot cos(phi)``.
    """
    psi_dot = np.gradient(traj.psi, traj.t)
    vd = np.gradient(traj.z, traj.t)
    return FlightRecord(t=traj.t - traj.t[0], x=traj.x, y=traj.y, z=traj.z, vn=traj.v * np.cos(traj.psi),
                        ve=traj.v * np.sin(traj.psi), vd=vd, phi=traj.phi, theta=np.zeros_like(traj.t),
                        psi=traj.psi, p=traj.phi_dot, q=psi_dot * np.sin(traj.phi), r=psi_dot * np.cos(traj.phi),
                        source=source, format=fmt)


__all__ = ["Demonstration", "ExtractionReport", "LABELS", "Segment", "SegmentConfig", "TurnCandidate",
           "count_peaks", "euler_roll_rate", "extract_turns", "heading_rate", "label_samples",
           "record_from_trajectory", "segment", "to_demonstration"]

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

from planner.kinematics import euler_roll_rate as _euler_roll_rate
from planner.types import G_MPS2, Trajectory

from .logs.common import wrap_pi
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
    """Thresholds of the kinematic states, of candidate turns and of turn acceptance.

    A candidate turn is bounded by the bank itself (real flying has 0.1-0.4 s
    of level flight between manoeuvres, so no stretch of level flight is
    required): it starts where the smoothed bank leaves a band of
    ``bank_band_deg`` around the trim bank and ends where it comes back into
    the band or changes sign; it is a candidate once it reaches
    ``bank_enter_deg`` (hysteresis). Aerobatic stretches (|bank| >
    ``bank_max_deg`` or |pitch| > ``pitch_max_deg``) are candidates of their
    own, so the turns next to them survive.

    Attributes
    ----------
    hover_speed_max_mps : ground speed below which the aircraft hovers or is on the ground.
    forward_speed_min_mps : a turn flown slower than this is not a forward-flight turn.
    turn_rate_min_deg_s : smoothed |heading rate| above which the aircraft is turning
        (a yawing stretch without bank is a candidate of its own, rejected with its reason).
    bank_turn_min_deg : |bank| above which a forward-flying aircraft is turning (labels).
    level_bank_max_deg : |bank| below which (and heading rate below
        ``turn_rate_min_deg_s``) flight counts as wings-level; a kept turn's
        window extends to wings-level flight, but never past the neighbouring
        candidates.
    climb_rate_min_mps : |vertical speed| above which the aircraft climbs/descends.
    near_ground_height_m : height above the lowest point of the log below which
        a slow aircraft is taking off or landing (used only when the log spans
        more than 3 times this height, i.e. it contains a climb from the ground).
    smooth_window_s : moving-average window of the labels and of the yaw detector [s].
    min_segment_s : segments shorter than this are absorbed into their neighbour.
    bank_band_deg : half-width of the band around the trim bank that bounds a turn [deg].
    bank_enter_deg : |bank - trim| a bank excursion must reach to be a candidate [deg].
    bank_smooth_window_s : moving-average window of bank and heading rate for the
        turn boundaries, the coordination check and the peak count [s]; short,
        because manoeuvres follow each other within fractions of a second.
    trim_bank_deg : bank of straight flight [deg]; None = the median bank of the
        log's straight forward flight (0 when it has less than 1 s of it).
    min_candidate_s : bank excursions and yawing stretches shorter than this are
        noise, not candidates (aerobatic ones are always candidates).
    yaw_candidate_min_deg : a yawing stretch without bank is a candidate only when
        its heading changes by at least this [deg] (heading noise on the ground is not).
    margin_s : straight flight kept before and after a turn [s], at most half
        way to the neighbouring candidates.
    bank_max_deg : |bank| beyond this is a roll, knife-edge or inverted flight.
    pitch_max_deg : |pitch| beyond this is a loop.
    aerobatic_merge_s : aerobatic stretches closer than this are one candidate [s].
    track_error_max_deg : ground track vs heading difference beyond this is not forward flight.
    peak_prominence_min_deg, peak_prominence_fraction : a bank peak inside the turn
        counts when its prominence is at least ``max(min_deg, fraction * main peak)``.
    peak_saddle_fraction : ... and, for a peak other than the main one, when the bank
        between it and the main peak falls to at most this fraction of the main peak
        (the pilot nearly rolled out between two turns). A dip that holds more bank
        is the bank eased inside one turn (see :func:`count_peaks`).
    coordination_ratio_min, coordination_ratio_max : accepted range of the
        coordination ratio, measured bank over the coordinated-turn bank
        ``atan(v psi_dot / g)`` (both averaged over the samples banked at least
        half the peak; v is airspeed where the log has it, else ground speed).
        Below: slipping (yaw without bank); above: knife-edge or skidding.
    climb_angle_max_deg : |flight-path angle| (mean over the turn) beyond which a
        climbing or descending turn is rejected [deg]. The planner's turn is
        level; ``tan(phi) = v psi_dot / g`` holds in a steady climbing turn
        too, with v the horizontal speed, up to a factor 1/cos(gamma) (13 % at 30 deg).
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
    bank_band_deg: float = 3.0
    bank_enter_deg: float = 6.0
    bank_smooth_window_s: float = 0.2
    trim_bank_deg: float | None = None
    min_candidate_s: float = 1.0
    yaw_candidate_min_deg: float = 15.0
    margin_s: float = 3.0
    bank_max_deg: float = 75.0
    pitch_max_deg: float = 60.0
    aerobatic_merge_s: float = 1.0
    track_error_max_deg: float = 30.0
    peak_prominence_min_deg: float = 3.0
    peak_prominence_fraction: float = 0.25
    peak_saddle_fraction: float = 0.25
    coordination_ratio_min: float = 0.5
    coordination_ratio_max: float = 2.0
    climb_angle_max_deg: float = 30.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if name == "trim_bank_deg":
                if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value)
                                              and abs(value) < 45):
                    raise ValueError(f"SegmentConfig.trim_bank_deg must be None or a number in (-45, 45), "
                                     f"got {value!r}")
                continue
            require_nonnegative(f"SegmentConfig.{name}", value)
        if self.bank_enter_deg < self.bank_band_deg:
            raise ValueError(f"SegmentConfig.bank_enter_deg ({self.bank_enter_deg:g}) must be >= "
                             f"bank_band_deg ({self.bank_band_deg:g})")
        if self.coordination_ratio_max < self.coordination_ratio_min:
            raise ValueError("SegmentConfig.coordination_ratio_max must be >= coordination_ratio_min")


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
    """One banking, yawing or aerobatic stretch of a log and the verdict on it.

    ``t_start_s``/``t_end_s`` bound the window on the record's time base (the
    demonstration's, for a kept turn); ``heading_change_deg`` is measured over
    it. ``flight_path_angle_deg`` (climb positive) and ``coordination_ratio``
    (measured bank / ``atan(v psi_dot / g)``; 1 is coordinated, NaN where it
    was not reached) are taken over the turn itself. ``category`` is a short
    key of the verdict (``"kept"``, ``"aerobatic"``, ...; see :data:`CATEGORIES`).
    """

    heading_change_deg: float
    peak_bank_deg: float
    mean_speed_mps: float
    t_start_s: float
    t_end_s: float
    kept: bool
    reason: str
    demonstration: Demonstration | None = None
    flight_path_angle_deg: float = math.nan
    coordination_ratio: float = math.nan
    category: str = ""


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
    trim_bank_deg: float = math.nan  # the bank of straight flight the turns were bounded around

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
CATEGORIES = {
    "kept": "coordinated turn of the requested size",
    "ground_or_hover": "on the ground or hovering",
    "slow": "slower than forward flight",
    "cut_by_log": "cut by the start or end of the log",
    "aerobatic": "roll, loop, knife-edge or inverted flight",
    "sideways": "ground track away from the heading",
    "bank_opposite": "bank opposite to the heading change",
    "not_coordinated": "bank and turn rate do not fit a coordinated turn",
    "climb": "climbing or descending beyond the limit",
    "multi_peak": "several bank peaks",
    "wrong_direction": "turn in the other direction",
    "heading_change": "heading change outside the tolerance",
    "postprocess": "discarded by post-processing (section 3.3)",
}
"""Verdict categories of a candidate (``TurnCandidate.category``), with what each means."""


def count_peaks(profile: np.ndarray, min_prominence: float, min_height: float | None = None,
                max_saddle: float | None = None) -> int:
    """Number of maxima of ``profile`` with prominence >= ``min_prominence`` and, when
    ``min_height`` is given, a value above it (plateaus and a maximum at either end count as peaks).

    ``max_saddle``: neighbouring maxima count as one unless the profile between them falls to ``max_saddle``
    or below. For a bank profile: two lobes are two turns only if the bank came (nearly) back to level
    between them; a dip that holds more bank is the pilot easing the bank inside one turn."""
    from scipy.signal import find_peaks  # here: scipy.signal costs ~0.6 s to import, and a flight never calls it

    padded = np.concatenate([[-np.inf], profile, [-np.inf]])
    peaks, _ = find_peaks(padded, prominence=min_prominence, height=min_height)
    if max_saddle is None or peaks.size <= 1:
        return int(peaks.size)
    return 1 + sum(1 for a, b in zip(peaks[:-1], peaks[1:]) if float(np.min(padded[a:b + 1])) <= max_saddle)


@dataclass(frozen=True)
class _Kinematics:
    """Per-sample series of a whole record that the turn detection and the verdicts share."""

    bank_rel: np.ndarray  # (n,) smoothed bank minus trim, wrapped to [-pi, pi) [rad]
    rate: np.ndarray  # (n,) heading rate smoothed over bank_smooth_window_s [rad/s]
    rate_yaw: np.ndarray  # (n,) heading rate smoothed over smooth_window_s [rad/s]
    speed: np.ndarray  # (n,) smoothed speed over the ground, 3-D (a vertical loop segment is not a hover) [m/s]
    coord_speed: np.ndarray  # (n,) airspeed where logged, else ground speed [m/s]
    aerobatic: np.ndarray  # (n,) bool: |bank| > bank_max_deg or |pitch| > pitch_max_deg
    level: np.ndarray  # (n,) bool: wings-level and not yawing
    trim_bank_rad: float


def _kinematics(record: FlightRecord, c: SegmentConfig) -> _Kinematics:
    t = record.t
    speed = _moving_average(np.sqrt(record.vn ** 2 + record.ve ** 2 + record.vd ** 2), t, c.smooth_window_s)
    raw_rate = np.gradient(record.psi, t)
    rate_yaw = _moving_average(raw_rate, t, c.smooth_window_s)
    rate = _moving_average(raw_rate, t, c.bank_smooth_window_s)
    # Smooth the continuous bank: a wrapped one jumps by 2 pi in a roll.
    bank = _moving_average(np.unwrap(record.phi), t, c.bank_smooth_window_s)
    if c.trim_bank_deg is not None:
        trim = math.radians(c.trim_bank_deg)
    else:
        straight = ((speed >= c.forward_speed_min_mps) & (np.abs(rate_yaw) <= math.radians(c.turn_rate_min_deg_s))
                    & (np.abs(wrap_pi(bank)) <= math.radians(c.bank_enter_deg)))
        dt = float(np.median(np.diff(t)))
        trim = float(np.median(wrap_pi(bank[straight]))) if np.count_nonzero(straight) * dt >= 1.0 else 0.0
    coord_speed = record.ground_speed
    if record.airspeed is not None and np.all(np.isfinite(record.airspeed)) and np.any(record.airspeed > 0):
        coord_speed = record.airspeed
    aerobatic = ((np.abs(record.phi) > math.radians(c.bank_max_deg))
                 | (np.abs(record.theta) > math.radians(c.pitch_max_deg)))
    return _Kinematics(bank_rel=wrap_pi(bank - trim), rate=rate, rate_yaw=rate_yaw, speed=speed,
                       coord_speed=coord_speed, aerobatic=aerobatic, level=_level(record, c, rate_yaw),
                       trim_bank_rad=trim)


def _level(record: FlightRecord, c: SegmentConfig, rate_yaw: np.ndarray) -> np.ndarray:
    bank = np.abs(_moving_average(record.phi, record.t, c.smooth_window_s))
    return (np.abs(rate_yaw) <= math.radians(c.turn_rate_min_deg_s)) & (bank <= math.radians(c.level_bank_max_deg))


def _bank_excursions(k: _Kinematics, c: SegmentConfig) -> list[tuple[int, int]]:
    """Half-open runs where the moving aircraft's bank is outside the band, split where it changes sign."""
    moving = k.speed >= c.hover_speed_max_mps
    out = (np.abs(k.bank_rel) > math.radians(c.bank_band_deg)) & moving
    runs = []
    for a, b in _runs(out):
        flips = np.flatnonzero(np.diff(np.sign(k.bank_rel[a:b])) != 0) + a + 1
        edges = [a, *flips.tolist(), b]
        runs.extend(zip(edges[:-1], edges[1:]))
    return runs


def _merge(intervals: list[tuple[int, int]], t: np.ndarray, gap_s: float) -> list[tuple[int, int]]:
    merged: list[list[int]] = []
    for a, b in sorted(intervals):
        if merged and (a <= merged[-1][1] or t[a] - t[merged[-1][1] - 1] < gap_s):
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return [(a, b) for a, b in merged]


def _subtract(run: tuple[int, int], cover: np.ndarray) -> list[tuple[int, int]]:
    a, b = run
    return [(a + i, a + j) for i, j in _runs(~cover[a:b])]


def candidate_cores(record: FlightRecord, config: SegmentConfig = SegmentConfig()
                    ) -> list[tuple[int, int, str]]:
    """The candidate turns of a record, in log order: ``(i_start, i_end, kind)``, half-open.

    ``kind`` is ``"bank"`` (a bank excursion of the moving aircraft, bounded by
    the band around the trim bank), ``"aerobatic"`` (excursions and stretches
    with aerobatic attitude, merged) or ``"yaw"`` (a yawing stretch with no
    bank excursion: flat turns, pirouettes, yawing on the ground).
    """
    _check_record(record)
    return _cores(record, _kinematics(record, config), config)


def _cores(record: FlightRecord, k: _Kinematics, c: SegmentConfig) -> list[tuple[int, int, str]]:
    t = record.t
    enter = math.radians(c.bank_enter_deg)
    moving = k.speed >= c.hover_speed_max_mps
    bank_runs, aero = [], _runs(k.aerobatic & moving)
    for a, b in _bank_excursions(k, c):
        if np.any(k.aerobatic[a:b]):
            aero.append((a, b))
        elif np.max(np.abs(k.bank_rel[a:b])) >= enter and t[b - 1] - t[a] >= c.min_candidate_s:
            bank_runs.append((a, b))
    aero = _merge(aero, t, c.aerobatic_merge_s)
    covered = np.zeros(len(record), dtype=bool)
    for a, b in aero:
        covered[a:b] = True
    # a turn that overlaps a merged aerobatic stretch is part of it
    bank_runs = [(a, b) for a, b in bank_runs if not covered[a:b].any()]
    for a, b in bank_runs:
        covered[a:b] = True
    yaw = []
    for run in _runs(np.abs(k.rate_yaw) > math.radians(c.turn_rate_min_deg_s)):
        for a, b in _subtract(run, covered):
            if t[b - 1] - t[a] < c.min_candidate_s:
                continue
            if abs(math.degrees(record.psi[b - 1] - record.psi[a])) < c.yaw_candidate_min_deg:
                continue
            yaw.append((a, b))
    # Yawing next to an aerobatic stretch is its Euler heading flip (pitch through 90 deg): one candidate.
    aero_yaw = _merge(aero + yaw, t, c.aerobatic_merge_s)
    aero = [ab for ab in aero_yaw if any(a0 < ab[1] and ab[0] < b0 for a0, b0 in aero)]
    yaw = [ab for ab in yaw if not any(a0 < ab[1] and ab[0] < b0 for a0, b0 in aero)]
    cores = [(a, b, "bank") for a, b in bank_runs] + [(a, b, "aerobatic") for a, b in aero] + \
            [(a, b, "yaw") for a, b in yaw]
    return sorted(cores)


def _window(k: _Kinematics, t: np.ndarray, core: tuple[int, int], lo: int, hi: int,
            c: SegmentConfig) -> tuple[int, int]:
    """The core widened to wings-level flight plus the margin, inside ``[lo, hi)`` and inside the
    bank-quiet stretch around it (where the bank stays in the band: a wiggle next to the turn is not
    straight flight, and a polynomial fit over it would see extra peaks)."""
    a, b = core
    band = math.radians(c.bank_band_deg)
    q = a
    while q > lo and abs(k.bank_rel[q - 1]) <= band:
        q -= 1
    lo = q
    q = b
    while q < hi and abs(k.bank_rel[q]) <= band:
        q += 1
    hi = q
    # the banked stretch runs from the first to the last sample that is not wings-level
    while a < b - 1 and k.level[a]:
        a += 1
    while b > a + 1 and k.level[b - 1]:
        b -= 1
    while a > lo and not k.level[a - 1]:
        a -= 1
    while b < hi and not k.level[b]:
        b += 1
    i0 = int(np.searchsorted(t, t[a] - c.margin_s, side="left"))
    i1 = int(np.searchsorted(t, t[min(b, len(t) - 1)] + c.margin_s, side="right"))
    return max(i0, lo), min(i1, hi)


@dataclass(frozen=True)
class _Measures:
    """What the verdict of one candidate rests on (computed over its core)."""

    heading_change_deg: float  # over the window
    peak_bank_deg: float  # max |bank| over the core, from the log (not trim-relative)
    peak_pitch_deg: float
    mean_speed_mps: float  # ground speed
    mean_speed_3d_mps: float  # with the vertical speed: a vertical climb is not a hover
    flight_path_angle_deg: float
    coordination_ratio: float
    track_error_max_deg: float
    turn_sign: float


def _measure(record: FlightRecord, k: _Kinematics, core: tuple[int, int], window: tuple[int, int],
             c: SegmentConfig) -> _Measures:
    a, b = core
    i0, i1 = window
    dpsi = math.degrees(record.psi[i1 - 1] - record.psi[i0])
    speed = record.ground_speed[a:b]
    mean_v = float(np.mean(speed))
    gamma = math.degrees(math.atan2(-float(np.mean(record.vd[a:b])), max(mean_v, 1e-9)))
    moving = speed > c.hover_speed_max_mps
    track = np.arctan2(record.ve[a:b], record.vn[a:b])
    err = np.degrees(np.abs(wrap_pi(track - record.psi[a:b])))
    track_err = float(np.max(err[moving])) if np.any(moving) else 0.0
    sign = 1.0 if dpsi >= 0 else -1.0
    bank = sign * k.bank_rel[a:b]
    held = bank >= 0.5 * float(np.max(bank)) if np.max(bank) > 0 else np.ones(b - a, dtype=bool)
    coord = np.arctan(k.coord_speed[a:b] * sign * k.rate[a:b] / G_MPS2)
    denom = float(np.mean(coord[held]))
    ratio = float(np.mean(bank[held])) / denom if denom > 1e-6 else math.inf
    return _Measures(dpsi, float(np.degrees(np.max(np.abs(record.phi[a:b])))),
                     float(np.degrees(np.max(np.abs(record.theta[a:b])))), mean_v, float(np.mean(k.speed[a:b])),
                     gamma, ratio, track_err, sign)


def _aerobatic_kind(record: FlightRecord, a: int, b: int, c: SegmentConfig) -> str:
    phi = np.abs(np.degrees(record.phi[a:b]))
    if np.max(np.abs(np.degrees(record.theta[a:b]))) > c.pitch_max_deg:
        return "loop"
    if np.ptp(np.degrees(np.unwrap(record.phi[a:b]))) > 200.0:
        return "roll"
    if np.mean(phi > 120.0) > 0.5:
        return "inverted flight"
    return "knife-edge" if np.mean(phi > c.bank_max_deg) > 0.5 else "roll"


def _verdict(record: FlightRecord, k: _Kinematics, core: tuple[int, int], kind: str, m: _Measures,
             c: SegmentConfig, target_deg: float, tol_deg: float, direction: str) -> tuple[str, str]:
    """``("kept", "")`` for a coordinated turn of the requested size, else ``(category, reason)``.

    Ground and hover are tested before attitude, so that a vehicle turned over
    by hand is not called a roll.
    """
    a, b = core
    n = len(record)
    if m.mean_speed_3d_mps < c.hover_speed_max_mps:
        if abs(m.heading_change_deg) >= 30.0 and m.peak_bank_deg < c.bank_enter_deg:
            return "ground_or_hover", (f"flat pirouette at hover speed: speed {m.mean_speed_3d_mps:.1f} m/s < "
                                       f"{c.hover_speed_max_mps:g} m/s, heading change {m.heading_change_deg:.0f} deg "
                                       f"with peak bank {m.peak_bank_deg:.1f} deg")
        return "ground_or_hover", (f"on the ground or hovering: mean speed {m.mean_speed_3d_mps:.1f} m/s < "
                                   f"{c.hover_speed_max_mps:g} m/s (|bank| up to {m.peak_bank_deg:.0f} deg)")
    if a == 0:
        return "cut_by_log", "turn cut by the start of the log (it is under way at the first sample)"
    if b >= n:
        return "cut_by_log", "turn cut by the end of the log (it is under way at the last sample)"
    if m.mean_speed_mps < c.forward_speed_min_mps:
        return "slow", (f"not forward flight: mean ground speed {m.mean_speed_mps:.1f} m/s < "
                        f"{c.forward_speed_min_mps:g} m/s")
    if kind == "aerobatic":
        return "aerobatic", (f"roll or loop ({_aerobatic_kind(record, a, b, c)}): |bank| reached "
                             f"{m.peak_bank_deg:.0f} deg, |pitch| {m.peak_pitch_deg:.0f} deg (limits "
                             f"{c.bank_max_deg:g}, {c.pitch_max_deg:g} deg)")
    if m.track_error_max_deg > c.track_error_max_deg:
        return "sideways", (f"not forward flight: ground track differs from heading by "
                            f"{m.track_error_max_deg:.0f} deg (> {c.track_error_max_deg:g} deg)")
    signed_bank = np.degrees(m.turn_sign * k.bank_rel[a:b])
    if kind == "bank" and float(np.max(signed_bank)) < c.bank_band_deg:
        return "bank_opposite", (f"bank opposite to the heading change ({m.heading_change_deg:+.1f} deg with "
                                 f"bank {float(np.degrees(k.bank_rel[a:b][np.argmax(np.abs(k.bank_rel[a:b]))])):+.1f} "
                                 "deg)")
    r = m.coordination_ratio
    if not c.coordination_ratio_min <= r <= c.coordination_ratio_max:
        accepted = f"accepted {c.coordination_ratio_min:g}-{c.coordination_ratio_max:g}"
        if r < c.coordination_ratio_min:
            return "not_coordinated", (f"not coordinated, slipping (yaw without bank): measured bank is {r:.2f} x "
                                       f"atan(v psi_dot / g) ({accepted})")
        if math.isinf(r):
            return "not_coordinated", ("not coordinated, knife-edge or skidding: banked with no turn rate toward "
                                       "the bank")
        return "not_coordinated", (f"not coordinated, knife-edge or skidding (bank without the turn rate): measured "
                                   f"bank is {r:.2f} x atan(v psi_dot / g) ({accepted})")
    if abs(m.flight_path_angle_deg) > c.climb_angle_max_deg:
        what = "climbing" if m.flight_path_angle_deg > 0 else "descending"
        return "climb", (f"{what} turn: flight-path angle {m.flight_path_angle_deg:+.1f} deg beyond "
                         f"+-{c.climb_angle_max_deg:g} deg")
    main = float(np.max(signed_bank))
    prominence = max(c.peak_prominence_min_deg, c.peak_prominence_fraction * main)
    npk = count_peaks(signed_bank, prominence, max_saddle=c.peak_saddle_fraction * main)
    if npk != 1:
        return "multi_peak", (f"{npk} bank peaks (prominence >= {prominence:.1f} deg, bank between them <= "
                              f"{c.peak_saddle_fraction * main:.1f} deg): not a single coordinated turn")
    side = "right" if m.heading_change_deg > 0 else "left"
    if direction != "any" and side != direction:
        return "wrong_direction", f"wrong direction: a {side} turn, {direction} requested"
    if abs(abs(m.heading_change_deg) - abs(target_deg)) > tol_deg:
        return "heading_change", (f"heading change {m.heading_change_deg:+.1f} deg outside {abs(target_deg):g} "
                                  f"+- {tol_deg:g} deg")
    return "kept", ""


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
    """Find every candidate turn (see :func:`candidate_cores`) and keep the coordinated turns of the requested size.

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
    Rejections, in the order they are tested: on the ground or hovering
    (flat pirouette); cut by the start/end of the log (only a turn under way
    at the first or last sample); slower than forward flight; roll or loop
    (aerobatic attitude); ground track away from the heading; bank opposite to
    the heading change; not coordinated (coordination ratio outside its
    range); climbing or descending beyond the limit; several bank peaks;
    wrong direction; heading change outside the tolerance.
    """
    if direction not in ("any", "right", "left"):
        raise ValueError(f"direction must be 'any', 'right' or 'left', got {direction!r}")
    if not (math.isfinite(tolerance_deg) and tolerance_deg >= 0):
        raise ValueError(f"tolerance_deg must be a finite number >= 0, got {tolerance_deg!r}")
    if not math.isfinite(heading_change_deg):
        raise ValueError(f"heading_change_deg must be a finite number, got {heading_change_deg!r}")
    segments = tuple(segment(record, config))
    k = _kinematics(record, config)
    cores = _cores(record, k, config)
    t = record.t
    candidates = []
    for j, (a, b, kind) in enumerate(cores):
        # windows stop halfway to the neighbouring candidates
        lo = 0 if j == 0 else max(a - (a - cores[j - 1][1]) // 2, cores[j - 1][1])
        hi = len(record) if j == len(cores) - 1 else min(b + (cores[j + 1][0] - b + 1) // 2, cores[j + 1][0])
        lo, hi = min(lo, a), max(hi, b)
        # only a turn gets margins of straight flight; the other kinds are reported as they are
        i0, i1 = _window(k, t, (a, b), lo, hi, config) if kind == "bank" else (a, b)
        m = _measure(record, k, (a, b), (i0, i1), config)
        category, reason = _verdict(record, k, (a, b), kind, m, config, heading_change_deg, tolerance_deg,
                                    direction)
        demo = None
        if category == "kept":
            dpsi = m.heading_change_deg
            demo = to_demonstration(record.slice(i0, i1), dpsi)
            demo.meta["flight_path_angle_deg"] = m.flight_path_angle_deg
            demo.meta["coordination_ratio"] = m.coordination_ratio
            reason = f"coordinated {'right' if dpsi > 0 else 'left'} turn of {dpsi:+.1f} deg"
            if dpsi < 0:
                reason += " (left: mirror with Trajectory.mirrored() to pool with right turns)"
        window_bank = float(np.degrees(np.max(np.abs(record.phi[i0:i1]))))
        candidates.append(TurnCandidate(m.heading_change_deg, max(window_bank, m.peak_bank_deg),
                                        float(np.mean(record.ground_speed[i0:i1])), float(t[i0]), float(t[i1 - 1]),
                                        demo is not None, reason, demo, m.flight_path_angle_deg,
                                        m.coordination_ratio, category))
    return ExtractionReport(record.source, heading_change_deg, tolerance_deg, direction, config, segments,
                            tuple(candidates), math.degrees(k.trim_bank_rad))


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


__all__ = ["CATEGORIES", "Demonstration", "ExtractionReport", "LABELS", "Segment", "SegmentConfig",
           "TurnCandidate", "candidate_cores", "count_peaks", "euler_roll_rate", "extract_turns", "heading_rate",
           "label_samples", "record_from_trajectory", "segment", "to_demonstration"]

"""Value types of the planner: requests, envelope, weights, trajectories, results.

All quantities are SI (m, s, rad) unless a name says otherwise; positions are
NED (x north, y east, z down) and heading ``psi`` is measured from north,
positive clockwise, so a right turn has a positive heading change.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .units import FT_TO_M, G_MPS2, KT_TO_MPS  # noqa: F401  (re-exported)


class EnvelopeError(ValueError):
    """A request or weight outside what the planner accepts; the message names the limit."""


class WeightsError(ValueError):
    """Cost weights the planner cannot use (negative, not finite, both zero)."""


class PlannerConfigError(ValueError):
    """A planner set-up that cannot be built (node count, smoothness term)."""


class PlannerInfeasible(RuntimeError):
    """The NLP solver did not return a feasible optimum. ``status`` is the solver's own word."""

    def __init__(self, message: str, status: str = "", iterations: int = 0):
        super().__init__(message)
        self.status = status
        self.iterations = iterations


@dataclass(frozen=True)
class Weights:
    """Cost weights ``w_t * length + w_s * smoothness``. Only the ratio matters."""

    w_t: float
    w_s: float

    def __post_init__(self) -> None:
        for name in ("w_t", "w_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)) or value < 0:
                raise WeightsError(f"weight {name} must be a finite number >= 0, got {value!r}")
        if self.w_t == 0 and self.w_s == 0:
            raise WeightsError("weights w_t and w_s are both 0: at least one must be positive")

    @property
    def ratio(self) -> float:
        """``w_t / w_s`` (inf when w_s is 0)."""
        return math.inf if self.w_s == 0 else self.w_t / self.w_s

    @property
    def log10_ratio(self) -> float:
        return math.log10(self.ratio) if 0 < self.ratio < math.inf else (math.inf if self.ratio else -math.inf)

    def normalized(self, total: float = 1000.0) -> "Weights":
        """The same ratio with ``w_t + w_s == total`` (the paper's Table 1 uses 1000)."""
        s = self.w_t + self.w_s
        return Weights(self.w_t * total / s, self.w_s * total / s)

    @classmethod
    def from_log10_ratio(cls, log10_ratio: float, total: float = 1000.0) -> "Weights":
        r = 10.0 ** log10_ratio
        return cls(total * r / (1.0 + r), total / (1.0 + r))


@dataclass(frozen=True)
class Envelope:
    """Planning limits of an aircraft (loaded from ``aircraft/<name>.toml`` [envelope])."""

    name: str
    airspeed_min_kt: float
    airspeed_max_kt: float
    bank_max_deg: float
    roll_rate_max_deg_s: float
    roll_accel_max_deg_s2: float
    horizontal_accel_max_mps2: float
    horizontal_jerk_max_mps3: float
    longitudinal_accel_max_mps2: float
    duration_max_s: float

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "name":
                continue
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise EnvelopeError(f"envelope {self.name}: {f.name} must be a positive number, got {v!r}")
        if self.airspeed_min_kt >= self.airspeed_max_kt:
            raise EnvelopeError(
                f"envelope {self.name}: airspeed_min_kt ({self.airspeed_min_kt}) must be below "
                f"airspeed_max_kt ({self.airspeed_max_kt})"
            )
        if self.bank_max_deg >= 89:
            raise EnvelopeError(f"envelope {self.name}: bank_max_deg must be below 89, got {self.bank_max_deg}")

    @property
    def effective_bank_max_rad(self) -> float:
        """Bank limit, tightened by the horizontal (centripetal) acceleration limit ``g tan(phi)``."""
        return min(math.radians(self.bank_max_deg), math.atan(self.horizontal_accel_max_mps2 / G_MPS2))


@dataclass(frozen=True)
class TurnRequest:
    """A coordinated turn to plan.

    ``heading_change_deg`` in (-180, 180], sign = direction (positive = right,
    clockwise seen from above). ``speed_band_kt`` lets the planner change
    airspeed by up to that much during the turn (0 = constant airspeed).
    """

    airspeed_kt: float
    heading_change_deg: float
    altitude_ft: float = 1000.0
    initial_heading_deg: float = 0.0
    speed_band_kt: float = 0.0

    @property
    def airspeed_mps(self) -> float:
        return self.airspeed_kt * KT_TO_MPS

    @property
    def heading_change_rad(self) -> float:
        return math.radians(self.heading_change_deg)

    @property
    def direction(self) -> str:
        return "right" if self.heading_change_deg > 0 else "left"

    def validate(self, envelope: Envelope) -> None:
        """Raise :class:`EnvelopeError` naming the violated limit."""
        for name in ("airspeed_kt", "heading_change_deg", "altitude_ft", "initial_heading_deg", "speed_band_kt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise EnvelopeError(f"{name} must be a finite number, got {v!r}")
        if not envelope.airspeed_min_kt <= self.airspeed_kt <= envelope.airspeed_max_kt:
            raise EnvelopeError(
                f"airspeed {self.airspeed_kt:g} kt is outside the {envelope.name} envelope "
                f"[airspeed_min_kt={envelope.airspeed_min_kt:g}, airspeed_max_kt={envelope.airspeed_max_kt:g}]"
            )
        if self.heading_change_deg == 0:
            raise EnvelopeError("heading change 0 deg: nothing to turn (heading_change_deg must be in (-180, 180], not 0)")
        if not -180 < self.heading_change_deg <= 180:
            raise EnvelopeError(
                f"heading change {self.heading_change_deg:g} deg is out of range: heading_change_deg must be in (-180, 180]"
            )
        if self.speed_band_kt < 0:
            raise EnvelopeError(f"speed_band_kt must be >= 0, got {self.speed_band_kt:g}")
        if self.altitude_ft < 0:
            raise EnvelopeError(f"altitude_ft must be >= 0, got {self.altitude_ft:g}")


_TRAJ_ARRAYS = ("t", "x", "y", "z", "psi", "phi", "phi_dot", "v")


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A turn as sampled arrays (all the same length n).

    t [s]; x, y, z [m] NED; psi heading [rad] (unwrapped); phi bank [rad]
    (positive right wing down); phi_dot roll rate [rad/s]; v horizontal speed [m/s].
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    psi: np.ndarray
    phi: np.ndarray
    phi_dot: np.ndarray
    v: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = None
        for name in _TRAJ_ARRAYS:
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.ndim != 1:
                raise ValueError(f"Trajectory.{name} must be 1-D, got shape {arr.shape}")
            if n is None:
                n = arr.size
            elif arr.size != n:
                raise ValueError(f"Trajectory.{name} has {arr.size} samples, t has {n}")
            object.__setattr__(self, name, arr)
        if n is not None and n < 2:
            raise ValueError("Trajectory needs at least 2 samples")

    # -- metrics -------------------------------------------------------------
    @property
    def upsilon(self) -> float:
        """Definition 3.1: max roll rate minus min roll rate [rad/s]."""
        return float(np.max(self.phi_dot) - np.min(self.phi_dot))

    @property
    def delta_psi(self) -> float:
        """Definition 3.2: final minus initial heading [rad]."""
        return float(self.psi[-1] - self.psi[0])

    @property
    def length(self) -> float:
        """Horizontal path length [m] (trapezoidal integral of v)."""
        return float(np.trapezoid(self.v, self.t))

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def max_bank(self) -> float:
        return float(np.max(np.abs(self.phi)))

    @property
    def max_roll_rate(self) -> float:
        return float(np.max(np.abs(self.phi_dot)))

    def metrics(self) -> dict[str, float]:
        """The headline metrics with units in the keys."""
        return {
            "upsilon_deg_s": math.degrees(self.upsilon),
            "delta_psi_deg": math.degrees(self.delta_psi),
            "duration_s": self.duration,
            "length_m": self.length,
            "max_bank_deg": math.degrees(self.max_bank),
            "max_roll_rate_deg_s": math.degrees(self.max_roll_rate),
        }

    # -- conversions ---------------------------------------------------------
    def mirrored(self) -> "Trajectory":
        """The same turn in the other direction (y, psi, phi, phi_dot negated about the start)."""
        return Trajectory(
            self.t, self.x, 2 * self.y[0] - self.y, self.z, 2 * self.psi[0] - self.psi, -self.phi, -self.phi_dot, self.v,
            dict(self.meta),
        )

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {name: getattr(self, name).tolist() for name in _TRAJ_ARRAYS}
        d["units"] = {"t": "s", "x": "m north", "y": "m east", "z": "m down", "psi": "rad", "phi": "rad",
                      "phi_dot": "rad/s", "v": "m/s"}
        d["metrics"] = self.metrics()
        d["meta"] = jsonable(self.meta)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Trajectory":
        missing = [k for k in _TRAJ_ARRAYS if k not in d]
        if missing:
            raise ValueError(f"trajectory is missing field(s) {', '.join(missing)}")
        meta = d.get("meta", {})
        if not isinstance(meta, dict):
            raise ValueError(f"field meta must be an object, got {type(meta).__name__}")
        return cls(*(np.asarray(d[k], dtype=float) for k in _TRAJ_ARRAYS), meta=dict(meta))

    def resampled(self, n: int) -> "Trajectory":
        """Linear resampling onto ``n`` equally spaced times."""
        t = np.linspace(self.t[0], self.t[-1], n)
        return Trajectory(t, *(np.interp(t, self.t, getattr(self, k)) for k in _TRAJ_ARRAYS[1:]), meta=dict(self.meta))


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy arrays/scalars turned into lists/Python numbers and non-finite floats into
    None / "inf" / "-inf", so that ``json.dumps`` writes standard JSON."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


@dataclass(frozen=True, eq=False)
class PlanResult:
    """Outcome of one successful planner solve (failures raise :class:`PlannerInfeasible`)."""

    success: bool
    trajectory: Trajectory
    cost: float
    iterations: int
    solve_time_s: float
    solver_status: str
    weights: Weights
    request: TurnRequest
    saturation: str | None = None
    """``"roll_rate"`` or ``"duration"`` when the optimum sits on that bound (upsilon then no longer
    responds to the weights), else None. A turn that only touches the bank limit is not saturated:
    its upsilon still grows with ``w_t / w_s`` through a faster roll-in."""

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"success": self.success}
        out.update(self.trajectory.metrics())
        out.update(
            {
                "solve_time_ms": self.solve_time_s * 1e3,
                "iterations": self.iterations,
                "cost": self.cost,
                "solver_status": self.solver_status,
                "saturation": self.saturation,
                "wt": self.weights.w_t,
                "ws": self.weights.w_s,
                "airspeed_kt": self.request.airspeed_kt,
                "heading_change_deg": self.request.heading_change_deg,
            }
        )
        return out

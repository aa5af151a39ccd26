"""Data exchanged between the closed-loop parts (vehicle, sensors, link, estimator, controller).

Frames: positions and velocities NED relative to the run's origin (the
air-start point projected on the ground, x north, y east, z down); body rates
``omega_b`` and specific force ``f_b`` in the body frame (x fwd, y right,
z down); Euler angles phi (bank, right wing down +), theta (pitch, nose up +),
psi (heading from north, clockwise +), all radians. Geodetic lat/lon appear
only in the MAVLink adapter.

The four per-step values (``TruthState``, ``SensorFrame``, ``EstimateState``,
``ActuatorCommand``) are values: nothing modifies one after it is made (make a
new one, e.g. with ``dataclasses.replace``). They are slotted but not frozen
dataclasses because a frozen one costs 3-4x as much to construct, and six are
made every control step (measured: ~4 % of the 50 Hz loop).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from planner.geodesy import GeoOrigin
from planner.types import Trajectory


def as_floats(a: Any) -> list[float]:
    """A vector (numpy array or sequence) as a list of Python floats.

    The per-step code does its scalar arithmetic on Python floats: numpy
    scalars make every product and ``round()`` several times dearer, and
    ``tolist`` is the cheapest way out of numpy. A float64 array (the per-step case) goes straight to
    ``tolist`` (~100 ns instead of ~150 ns through ``asarray``: it is called a dozen times a step).
    """
    try:
        if a.dtype is _F64:
            return a.tolist()
    except AttributeError:  # a list or tuple
        pass
    return np.asarray(a, dtype=float).tolist()


_F64 = np.dtype(np.float64)


#: The one list of turbulence levels (scenarios, the CLI and the vehicle take it from here):
#: level -> (atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps, severity),
#: the reference values of FGWinds.h (MIL-F-8785C figures 7 and 9).
TURBULENCE_LEVELS: dict[str, tuple[float, int]] = {
    "none": (0.0, 0),
    "light": (25.0, 3),
    "moderate": (50.0, 4),
    "severe": (75.0, 6),
}

class ExitStatus(str, enum.Enum):
    """How a closed-loop run ended."""

    COMPLETED = "completed"
    DIVERGED = "diverged"
    ENVELOPE_EXCEEDED = "envelope_exceeded"
    GROUND_CONTACT = "ground_contact"
    ROTOR_RPM = "rotor_rpm_out_of_range"
    LINK_LOST = "link_lost"
    ESTIMATOR_DIVERGED = "estimator_diverged"
    INTERRUPTED = "interrupted"  # Ctrl-C or SIGTERM: the run so far is kept (RunInterrupted)


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped a run; ``flown`` is what was flown so far (a ``FlownRun``) and ``result`` its
    evaluation where one could be made. Anything that does not handle it stops as on Ctrl-C."""

    def __init__(self, flown: object) -> None:
        super().__init__("interrupted")
        self.flown = flown
        self.result: object | None = None


class LinkTimeout(TimeoutError):
    """A MAVLink peer stayed silent longer than the watchdog allows."""


class SimulationDiverged(RuntimeError):
    """The flight model produced NaN or left its sane bounds; ``status`` says which."""

    def __init__(self, message: str, status: ExitStatus = ExitStatus.DIVERGED):
        super().__init__(message)
        self.status = status


@dataclass(slots=True)
class TruthState:
    """The flight model's state at ``t_s`` (what no flight computer sees)."""

    t_s: float
    p_ned_m: np.ndarray  # (3,)
    v_ned_mps: np.ndarray  # (3,)
    euler_rad: np.ndarray  # (3,) phi, theta, psi (psi unwrapped is not guaranteed; wrap to (-pi, pi])
    omega_b_rps: np.ndarray  # (3,) p, q, r
    f_b_mps2: np.ndarray  # (3,) specific force (what an accelerometer measures)
    airspeed_mps: float  # true airspeed
    beta_rad: float  # sideslip
    alt_msl_m: float
    agl_m: float
    lat_deg: float
    lon_deg: float
    rotor_rpm: float


@dataclass(slots=True)
class ActuatorCommand:
    """Pilot-station controls. collective in [0, 1]; the others in [-1, 1] (JSBSim's *-cmd-norm)."""

    collective: float
    lateral: float  # fcs/aileron-cmd-norm (lateral cyclic, + rolls right)
    longitudinal: float  # fcs/elevator-cmd-norm (longitudinal cyclic)
    pedal: float  # fcs/rudder-cmd-norm (+ yaws the nose LEFT on the AH-1S, see DESIGN.md)

    def as_array(self) -> np.ndarray:
        return np.array([self.collective, self.lateral, self.longitudinal, self.pedal])


@dataclass(slots=True)
class SensorFrame:
    """What the flight computer receives at one sensor tick.

    ``gyro_rps``/``accel_mps2`` always present (IMU every tick). The others are
    None when that sensor has no new sample this tick.
    """

    t_s: float
    gyro_rps: np.ndarray  # (3,) body
    accel_mps2: np.ndarray  # (3,) body specific force
    mag_b_gauss: np.ndarray | None = None  # (3,) body-frame magnetic field
    baro_alt_m: float | None = None  # pressure altitude above the origin's MSL reference [m]
    airspeed_mps: float | None = None  # pitot-static indicated airspeed
    gps_p_ned_m: np.ndarray | None = None  # (3,) GPS position (already delayed by its latency)
    gps_v_ned_mps: np.ndarray | None = None  # (3,)


@dataclass(slots=True)
class EstimateState:
    """The estimator's state at ``t_s``."""

    t_s: float
    p_ned_m: np.ndarray
    v_ned_mps: np.ndarray
    euler_rad: np.ndarray  # phi, theta, psi
    omega_b_rps: np.ndarray
    phi_dot_rps: float  # Euler roll rate
    airspeed_mps: float
    ay_mps2: float  # lateral specific force (the "ball"), filtered
    truth: TruthState | None = None  # set only by a truth-feedback estimator (a pilot model flies on it)


@dataclass(slots=True)
class ControlReference:
    """What a controller flew to at one tick (the loop records it; NaN where a controller has no such thing)."""

    tau_s: float  # plan time (t - turn entry)
    plan_phi_rad: float
    plan_psi_rad: float
    ref_n_m: float  # the reference position (drifting with the wind estimate)
    ref_e_m: float
    bank_cmd_rad: float  # NaN before the controller engages


class Vehicle(Protocol):
    """A flight model: air-started at a trim, stepped with commands; positions NED about ``geodetic_origin``."""

    trim_bank_rad: float  # bank of straight trimmed flight (the AH-1S needs ~-1.5 deg)
    trim_ay_mps2: float  # lateral specific force in that trim

    @property
    def geodetic_origin(self) -> GeoOrigin: ...
    def reset(self, airspeed_kt: float, altitude_ft: float, heading_deg: float) -> TruthState: ...
    def step(self, cmd: ActuatorCommand, dt_s: float) -> TruthState: ...
    def trim_command(self) -> ActuatorCommand: ...


class Sensors(Protocol):
    """Samples the truth as the flight computer's sensors would (noise, rates, latency)."""

    def sample(self, truth: TruthState) -> SensorFrame: ...


class SimLinkEnd(Protocol):
    """The simulator's end of the link: sends each tick, waits for the flight computer's answer."""

    stats: Any  # .as_dict() -> counters

    def send_step(self, step_index: int, t_s: float, frame: SensorFrame | None, truth: TruthState | None) -> None: ...
    def wait_actuators(self, step_index: int) -> ActuatorCommand: ...
    def close(self) -> None: ...


class FcLinkEnd(Protocol):
    """The flight computer's end of the link."""

    stats: Any

    def recv_step(self, timeout_s: float | None = None) -> tuple[int, float, SensorFrame | None]: ...
    def send_actuators(self, step_index: int, t_s: float, cmd: ActuatorCommand) -> None: ...
    def close(self) -> None: ...


class Estimator(Protocol):
    def update(self, frame: SensorFrame) -> EstimateState: ...


class Controller(Protocol):
    """Flies a turn from estimates. ``turn_start_s``: when its plan's turn begins (``nan`` without a plan)."""

    turn_start_s: float

    def command(self, est: EstimateState) -> ActuatorCommand: ...
    def reference_at(self, t_s: float, engaged: bool) -> ControlReference:
        """What it flew to at ``t_s``: after :meth:`command` when ``engaged``, else (holding trim) its plan's."""
        ...
    @property
    def finished(self) -> bool:
        """True when it has nothing more to fly (the loop then ends the run early)."""
        ...


class Telemetry(Protocol):
    """A per-step observer of the truth (the ground-station stream, a demonstration log)."""

    def update(self, t_s: float, state: TruthState) -> None: ...
    def close(self) -> None: ...


@dataclass
class RunResult:
    """Everything a closed-loop run produced. Series are dicts of equal-length numpy arrays."""

    status: ExitStatus
    message: str
    plan: Trajectory
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    estimate: dict[str, np.ndarray] = field(default_factory=dict)
    sensors: dict[str, np.ndarray] = field(default_factory=dict)
    reconstructed: Trajectory | None = None  # from the offline smoother
    metrics: dict[str, Any] = field(default_factory=dict)
    link_stats: dict[str, Any] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    seed: int = 0

    @property
    def ok(self) -> bool:
        return self.status == ExitStatus.COMPLETED

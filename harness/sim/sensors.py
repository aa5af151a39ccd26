"""Noisy flight-computer sensors: IMU, GNSS, barometer, magnetometer, pitot.

:class:`SensorModel` turns the flight model's :class:`~harness.sim.types.TruthState`
into the :class:`~harness.sim.types.SensorFrame` a flight computer would receive,
once per control step. The IMU (gyro, accelerometer) is sampled every call
with white noise plus a bias random walk; GNSS, baro, magnetometer and pitot
arrive at their own rates; GNSS is delayed by its latency (truth is buffered,
so the latency is quantised to the IMU step). Every random number is drawn
from the ``numpy.random.Generator`` handed in, in a fixed order, so a seed
reproduces a run exactly.

Frames as in :mod:`harness.sim.types`: NED navigation frame, FRD body frame,
``R_nb`` maps body vectors to NED.

:func:`synthetic_turn_truth` builds a kinematically consistent truth sequence
from a planned coordinated turn, for testing without JSBSim.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aircraft import DEFAULT_AIRCRAFT, ProfileError, profile_table
from planner.kinematics import euler_roll_rate
from planner.types import Trajectory
from planner.units import G_MPS2

from .types import SensorFrame, TruthState

G_NED_MPS2 = np.array([0.0, 0.0, G_MPS2])


SensorConfigError = ProfileError  # the one profile error (a bad [sensors] table or override names file/key)


@dataclass(frozen=True)
class SensorConfig:
    """Sensor noise and rates (defaults in ``aircraft/<name>.toml`` [sensors]).

    ``*_noise_*``/``*_sigma_*`` are 1-sigma of one sample; ``*_walk_*_rts`` are
    random-walk intensities (per root second); ``*_init_*`` the 1-sigma of the
    bias drawn at start. The IMU rate is the control rate (given to
    :class:`SensorModel`), the other sensors have their own ``*_rate_hz``.
    """

    gyro_noise_dps: float
    gyro_bias_walk_dps_rts: float
    gyro_bias_init_dps: float
    accel_noise_mps2: float
    accel_bias_walk_mps2_rts: float
    accel_bias_init_mps2: float
    gps_rate_hz: float
    gps_latency_s: float
    gps_pos_sigma_m: float  # horizontal, per axis
    gps_alt_sigma_m: float  # vertical
    gps_vel_sigma_mps: float  # per axis
    baro_rate_hz: float
    baro_sigma_m: float
    mag_rate_hz: float
    mag_sigma_gauss: float  # per axis
    mag_field_ned_gauss: tuple[float, float, float]  # earth field at the site, NED
    airspeed_rate_hz: float
    airspeed_sigma_mps: float

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "mag_field_ned_gauss":
                ok = (isinstance(v, (tuple, list)) and len(v) == 3
                      and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in v))
                if not ok or math.hypot(*v) == 0:
                    raise SensorConfigError(f"sensors.{f.name} must be 3 finite numbers (not all 0), got {v!r}")
                object.__setattr__(self, f.name, tuple(float(c) for c in v))
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SensorConfigError(f"sensors.{f.name} must be a finite number, got {v!r}")
            if f.name.endswith("_rate_hz") and v <= 0:
                raise SensorConfigError(f"sensors.{f.name} must be > 0, got {v!r}")
            if v < 0:
                raise SensorConfigError(f"sensors.{f.name} must be >= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))

    @property
    def mag_field_ned(self) -> np.ndarray:
        return np.array(self.mag_field_ned_gauss)


_FIELDS = tuple(f.name for f in dataclasses.fields(SensorConfig))


def load_sensor_config(aircraft: str | Path = DEFAULT_AIRCRAFT, overrides: dict | None = None) -> SensorConfig:
    """The [sensors] table of an aircraft profile, with ``overrides`` (e.g. from a scenario) applied.

    Raises :class:`SensorConfigError` naming the file and key for a missing
    table, a missing/unknown key or a bad value, and naming the key for a bad
    override.
    """
    path, table = profile_table(aircraft, "sensors")
    unknown = sorted(set(table) - set(_FIELDS))
    if unknown:
        raise SensorConfigError(f"{path}: unknown key sensors.{unknown[0]} (expected one of {', '.join(_FIELDS)})")
    missing = [k for k in _FIELDS if k not in table]
    if missing:
        raise SensorConfigError(f"{path}: missing key sensors.{missing[0]}")
    values = dict(table)
    for k, v in (overrides or {}).items():
        if k not in _FIELDS:
            raise SensorConfigError(f"sensor override {k!r}: unknown key (expected one of {', '.join(_FIELDS)})")
        values[k] = v
    try:
        return SensorConfig(**values)
    except SensorConfigError as exc:
        where = "sensor overrides" if any(str(exc).startswith(f"sensors.{k} ") for k in (overrides or {})) else str(path)
        raise SensorConfigError(f"{where}: {exc}") from None


# -- rotations ---------------------------------------------------------------

def euler_to_R_nb(euler_rad: np.ndarray) -> np.ndarray:
    """Body-to-NED rotation from (phi, theta, psi), ZYX order."""
    phi, theta, psi = euler_rad
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
        [-st, sf * ct, cf * ct],
    ])


def R_nb_to_euler(R_nb: np.ndarray) -> np.ndarray:
    """(phi, theta, psi) [rad] of a body-to-NED rotation; psi in (-pi, pi]."""
    return np.array([
        math.atan2(R_nb[2, 1], R_nb[2, 2]),
        -math.asin(max(-1.0, min(1.0, R_nb[2, 0]))),
        math.atan2(R_nb[1, 0], R_nb[0, 0]),
    ])


def euler_rates(euler_rad: np.ndarray, omega_b_rps: np.ndarray) -> np.ndarray:
    """Euler angle rates (phi_dot, theta_dot, psi_dot) [rad/s] from body rates. Works on (3,) or (n, 3)."""
    e = np.asarray(euler_rad, dtype=float)
    w = np.asarray(omega_b_rps, dtype=float)
    phi, theta = e[..., 0], e[..., 1]
    p, q, r = w[..., 0], w[..., 1], w[..., 2]
    sf, cf, ct = np.sin(phi), np.cos(phi), np.cos(theta)
    return np.stack([euler_roll_rate(p, q, r, phi, theta), q * cf - r * sf, (q * sf + r * cf) / ct], axis=-1)


# -- the sensor model ----------------------------------------------------------

class _Schedule:
    """Fires on average ``rate_hz`` times per second of ``base_hz`` ticks, the first at tick 0."""

    def __init__(self, rate_hz: float, base_hz: float, key: str):
        if rate_hz > base_hz * (1 + 1e-9):
            raise SensorConfigError(f"sensors.{key} = {rate_hz:g} Hz exceeds the IMU/control rate {base_hz:g} Hz")
        self._ratio = rate_hz / base_hz

    def due(self, tick: int) -> bool:
        return tick == 0 or math.floor(tick * self._ratio + 1e-9) != math.floor((tick - 1) * self._ratio + 1e-9)

    def due_block(self, tick0: int, n: int) -> np.ndarray:
        """``[due(k) for k in range(tick0, tick0 + n)]`` as a bool array (the same float operations, in numpy)."""
        k = np.arange(tick0 - 1, tick0 + n, dtype=np.int64)
        f = np.floor(k * self._ratio + 1e-9)
        out = f[1:] != f[:-1]
        if tick0 == 0:
            out[0] = True
        return out


# HIL_SENSOR's fields_updated (mavlink_adapter's bits, as hil_sensor_fields sets them) of sensors_kernel's flags
_HIL_SENSOR_BITS = tuple(0x3F | (0x1C0 if f & 4 else 0) | (0x200 | 0x800 | 0x1000 if f & 2 else 0)
                         | (0x400 if f & 8 else 0) for f in range(16))
_BLOCK = 512  # ticks of sensor schedule, and standard normals, made at a time
_MAX_DRAWS = 23  # normals one sample can take: IMU 12, GPS 6, baro 1, magnetometer 3, pitot 1


class SensorModel:
    """Noisy sensors sampled once per control step.

    Parameters
    ----------
    config : SensorConfig
    rng : numpy.random.Generator
        The only random source (initial biases are drawn here, at construction).
    imu_rate_hz : float
        Rate of :meth:`sample` calls (the control rate).

    Every sample is made from standard normals taken in a fixed order (IMU bias walks, IMU white noise,
    then GPS position and velocity, baro, magnetometer, pitot when each is due), each scaled by its
    sigma as ``Generator.normal(0, sigma)`` does (``0 + sigma * z``). They are drawn from ``rng``
    :data:`_BLOCK` at a time: ``standard_normal(n)`` gives the same values as ``n`` single draws
    (tested), so the noise is the one the draws one at a time gave, value for value; only ``rng`` is
    left further on at the end. The sensors' schedules are worked out :data:`_BLOCK` ticks at a time.
    The per-sample arithmetic (biases, noise, the magnetometer's rotation) is one call of a compiled kernel
    (:func:`harness.sim.sensors_kernel.sample`: the same operations in the same order, the same bits).
    """

    def __init__(self, config: SensorConfig, rng: np.random.Generator, imu_rate_hz: float):
        if not (math.isfinite(imu_rate_hz) and imu_rate_hz > 0):
            raise SensorConfigError(f"imu_rate_hz must be > 0, got {imu_rate_hz!r}")
        self.config = config
        self.rng = rng
        self.dt_s = 1.0 / imu_rate_hz
        c = config
        self._schedules = (_Schedule(c.gps_rate_hz, imu_rate_hz, "gps_rate_hz"),
                           _Schedule(c.baro_rate_hz, imu_rate_hz, "baro_rate_hz"),
                           _Schedule(c.mag_rate_hz, imu_rate_hz, "mag_rate_hz"),
                           _Schedule(c.airspeed_rate_hz, imu_rate_hz, "airspeed_rate_hz"))
        self._due: list[int] = []  # the sensors due (sensors_kernel flags), from tick _due_t0 on
        self._due_t0 = 0
        from harness.sim import sensors_kernel as k  # numba: imported where a sensor model is made

        self._k, self._kw = k.sample, k.sample_wire
        # the kernel's array: the biases (drawn here, gyro then accelerometer), then the sigmas per sample of:
        # gyro and accel bias walk, gyro and accel white noise, GPS position, altitude, velocity, baro,
        # magnetometer, pitot; then the earth field
        st = self._st = np.empty(k.N_ST)
        st[k.BG:k.BG + 3] = rng.normal(0.0, math.radians(c.gyro_bias_init_dps), 3)
        st[k.BA:k.BA + 3] = rng.normal(0.0, c.accel_bias_init_mps2, 3)
        st[k.S_BG:k.MAG_FIELD] = (math.radians(c.gyro_bias_walk_dps_rts) * math.sqrt(self.dt_s),
                                  c.accel_bias_walk_mps2_rts * math.sqrt(self.dt_s),
                                  math.radians(c.gyro_noise_dps), c.accel_noise_mps2,
                                  c.gps_pos_sigma_m, c.gps_alt_sigma_m, c.gps_vel_sigma_mps, c.baro_sigma_m,
                                  c.mag_sigma_gauss, c.airspeed_sigma_mps)
        st[k.MAG_FIELD:k.MAG_FIELD + 3] = c.mag_field_ned_gauss
        self._z = np.empty(0)  # standard normals drawn and not used yet, from index _zi on
        self._zi = 0
        self._tick = 0
        self._buffer: collections.deque[TruthState] = collections.deque(maxlen=int(math.ceil(c.gps_latency_s / self.dt_s)) + 2)

    def sample(self, truth: TruthState) -> SensorFrame:
        """The frame for this control step (IMU always; other sensors when due)."""
        flags, z, i, p_old, v_old = self._due_now(truth)
        out, self._zi, baro, aspd = self._k(self._st, z, i, flags, truth.omega_b_rps, truth.f_b_mps2, p_old, v_old,
                                            truth.euler_rad, truth.alt_msl_m, truth.airspeed_mps)
        return SensorFrame(truth.t_s, out[0:3], out[3:6], out[12:15] if flags & 4 else None,
                           baro if flags & 2 else None, aspd if flags & 8 else None,
                           out[6:9] if flags & 1 else None, out[9:12] if flags & 1 else None)

    def sample_wire(self, truth: TruthState, rec: np.ndarray, k: int) -> tuple[SensorFrame, int, np.ndarray | None]:
        """:meth:`sample` (the same frame, the same draws), and in the same kernel call what the sim node sends and
        records of it (:func:`harness.sim.sensors_kernel.sample_wire`): row ``k`` of the loop's sensor record
        ``rec`` written, and (frame, HIL_SENSOR's ``fields_updated``, its float fields in wire order) returned
        (the fields None where :func:`harness.sim.mavlink_adapter.hil_sensor_fields` is to make them)."""
        flags, z, i, p_old, v_old = self._due_now(truth)
        out, self._zi, baro, aspd, wire, ok = self._kw(self._st, z, i, flags, truth.omega_b_rps, truth.f_b_mps2, p_old,
                                                       v_old, truth.euler_rad, truth.alt_msl_m, truth.airspeed_mps,
                                                       truth.t_s, rec, k)
        return (SensorFrame(truth.t_s, out[0:3], out[3:6], out[12:15] if flags & 4 else None,
                            baro if flags & 2 else None, aspd if flags & 8 else None,
                            out[6:9] if flags & 1 else None, out[9:12] if flags & 1 else None),
                _HIL_SENSOR_BITS[flags], wire if ok else None)

    def _due_now(self, truth: TruthState) -> tuple[int, np.ndarray, int, np.ndarray, np.ndarray]:
        """This tick's bookkeeping: (the sensors due, the block of normals, its next index, the GPS's delayed
        position and velocity)."""
        tick = self._tick
        self._tick = tick + 1
        self._buffer.append(truth)
        due = self._due
        j = tick - self._due_t0
        if j >= len(due):
            g, b, m, p = (s.due_block(tick, _BLOCK) for s in self._schedules)
            due = self._due = (g * 1 + b * 2 + m * 4 + p * 8).tolist()  # sensors_kernel's GPS, BARO, MAG, PITOT
            self._due_t0, j = tick, 0
        flags = due[j]
        z, i = self._z, self._zi
        if i + _MAX_DRAWS > len(z):
            z = self._z = np.concatenate((z[i:], self.rng.standard_normal(_BLOCK)))
            i = 0
        p_old = v_old = truth.p_ned_m  # not read unless GPS is due
        if flags & 1:
            old = self._delayed(truth.t_s - self.config.gps_latency_s)
            if old is None:  # no fix until the receiver has had its latency's worth of data
                flags -= 1
            else:
                p_old, v_old = old.p_ned_m, old.v_ned_mps
        return flags, z, i, p_old, v_old

    @property
    def gyro_bias_rps(self) -> np.ndarray:
        """The gyro bias now [rad/s, body] (initial draw plus its random walk)."""
        return self._st[0:3].copy()

    @property
    def accel_bias_mps2(self) -> np.ndarray:
        """The accelerometer bias now [m/s^2, body]."""
        return self._st[3:6].copy()

    def _delayed(self, t_s: float) -> TruthState | None:
        """Newest buffered truth at or before ``t_s``."""
        for old in reversed(self._buffer):
            if old.t_s <= t_s + 1e-9:
                return old
        return None


# -- synthetic truth (tests, and runs without JSBSim) ------------------------------

def synthetic_turn_truth(plan: Trajectory, dt_s: float, *, straight_before_s: float = 5.0,
                         straight_after_s: float = 5.0, theta_rad: float = math.radians(2.0),
                         ground_msl_m: float = 0.0) -> list[TruthState]:
    """Truth states of a level coordinated turn following ``plan``, with straight flight around it.

    Roll rate is interpolated linearly between plan nodes (the planner's roll
    acceleration is piecewise constant) and integrated exactly to bank;
    heading follows ``psi_dot = g tan(phi) / v``; speed, pitch and altitude are
    constant; there is no wind and no sideslip. Body rates and specific force
    are computed from these, so the sequence is kinematically consistent:
    ``f_b = R_bn (a_ned - g_ned)``. Height is the plan's ``-z``, above ground
    at ``ground_msl_m``.
    """
    t_plan = plan.t - plan.t[0]
    n = int(round((straight_before_s + t_plan[-1] + straight_after_s) / dt_s)) + 1
    t = np.arange(n) * dt_s
    tau = t - straight_before_s
    inside = (tau >= 0) & (tau <= t_plan[-1])
    phi_dot = np.where(inside, np.interp(tau, t_plan, plan.phi_dot), 0.0)
    phi = plan.phi[0] + np.concatenate([[0.0], np.cumsum(0.5 * (phi_dot[1:] + phi_dot[:-1]) * dt_s)])
    v = np.interp(tau, t_plan, plan.v)
    psi_dot = G_MPS2 * np.tan(phi) / v
    psi = plan.psi[0] + np.concatenate([[0.0], np.cumsum(0.5 * (psi_dot[1:] + psi_dot[:-1]) * dt_s)])
    vn, ve = v * np.cos(psi), v * np.sin(psi)
    k0 = int(np.argmax(tau >= 0))  # the sample where the plan starts: it passes through the plan's first node
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vn[1:] + vn[:-1]) * dt_s)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (ve[1:] + ve[:-1]) * dt_s)])
    x += plan.x[0] - x[k0]
    y += plan.y[0] - y[k0]
    a_ned = np.stack([-v * psi_dot * np.sin(psi), v * psi_dot * np.cos(psi), np.zeros(n)], axis=1)
    alt_msl_m = ground_msl_m - float(plan.z[0])
    st, ct = math.sin(theta_rad), math.cos(theta_rad)
    out = []
    for k in range(n):
        euler = np.array([phi[k], theta_rad, math.atan2(math.sin(psi[k]), math.cos(psi[k]))])
        sf, cf = math.sin(phi[k]), math.cos(phi[k])
        omega = np.array([phi_dot[k] - psi_dot[k] * st, psi_dot[k] * sf * ct, psi_dot[k] * cf * ct])
        R_nb = euler_to_R_nb(euler)
        out.append(TruthState(
            t_s=float(t[k]), p_ned_m=np.array([x[k], y[k], plan.z[0]]),
            v_ned_mps=np.array([vn[k], ve[k], 0.0]), euler_rad=euler, omega_b_rps=omega,
            f_b_mps2=R_nb.T @ (a_ned[k] - G_NED_MPS2), airspeed_mps=float(v[k]), beta_rad=0.0,
            alt_msl_m=alt_msl_m, agl_m=-float(plan.z[0]), lat_deg=0.0, lon_deg=0.0, rotor_rpm=323.0,
        ))
    return out


def trajectory_from_truth(truth: list[TruthState]) -> Trajectory:
    """The flown trajectory as a planner :class:`Trajectory` (phi_dot = Euler roll rate, v = horizontal speed)."""
    t = np.array([s.t_s for s in truth])
    p = np.array([s.p_ned_m for s in truth])
    v = np.array([s.v_ned_mps for s in truth])
    e = np.array([s.euler_rad for s in truth])
    w = np.array([s.omega_b_rps for s in truth])
    return Trajectory(t, p[:, 0], p[:, 1], p[:, 2], np.unwrap(e[:, 2]), e[:, 0], euler_rates(e, w)[:, 0],
                      np.hypot(v[:, 0], v[:, 1]), meta={"source": "truth"})

"""State estimation from noisy sensors: an online INS/GNSS filter and an offline smoother.

Online (:class:`OnlineEstimator`, what the controller sees) is a loosely
coupled, error-state ("multiplicative") Kalman filter: the nominal state
(position, velocity, attitude ``R_nb``) is propagated at the IMU rate by strap-
down integration of gyro and accelerometer, and a 16-state *error* vector

    dp (3), dv (3), dtheta (3, NED small-angle attitude error),
    gyro bias (3), accel bias (3), baro bias (1)

is carried by ``filterpy.kalman.KalmanFilter``. After each measurement update
the error is injected into the nominal state and reset to 0. Why this and not
filterpy's EKF or UKF on the full state: the error dynamics are linear in the
error, so the plain ``KalmanFilter`` with a per-step ``F`` *is* the EKF, with no
Jacobian callbacks and no quaternion-in-the-state normalisation problems, and a
UKF would need 33 sigma points per step (far over the ~0.3 ms per 50 Hz step
budget). The covariance is propagated every IMU step (16x16, cheap); the
measurements of one tick (GNSS position/velocity, baro, 3-axis magnetometer)
are stacked into one update.

Bank comes from the gyro, not the accelerometer (in a coordinated turn the
accelerometer reads about ``(0, 0, -g / cos phi)``). It is held to truth by the
INS mechanisation ``v_dot = R_nb f_b + g``: a tilt error rotates gravity into
the horizontal and makes the velocity drift, which the GNSS velocity sees; the
filter's ``dv/dtheta = -[R_nb f_b]x`` coupling turns that into a tilt and gyro
bias correction. This is the "compare ``f_b`` with ``R_bn (a_ned - g_ned)``"
idea done with the covariance. GNSS latency is handled by comparing each fix
with the nominal state buffered at the fix's time of validity.

Offline (:func:`reconstruct`) re-runs the filter twice over the logged frames
(the second pass starts from the biases the first pass ended with), then
smooths roll, heading and each position axis with small linear Kalman filters
and filterpy's RTS smoother. Roll rate is the one the tuner takes ``upsilon``
(max minus min) of, so its smoother is tuned for low noise.
"""

from __future__ import annotations

import collections
import math

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from planner.types import G_MPS2, Trajectory

from .sensors import G_NED_MPS2, SensorConfig, R_nb_to_euler, euler_rates, euler_to_R_nb
from .types import EstimateState, ExitStatus, SensorFrame, SimulationDiverged

# Error-state layout (named, never positional in the code below).
DP, DV, DTH, BG, BA, BB = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15), 15
N_ERR = 16
_I3 = np.eye(3)


class EstimatorDiverged(SimulationDiverged):
    """The estimator's covariance or innovations blew up, or it was fed non-finite data.

    Subclasses :class:`SimulationDiverged` with ``status = ExitStatus.ESTIMATOR_DIVERGED``.
    """

    def __init__(self, message: str):
        super().__init__(message, ExitStatus.ESTIMATOR_DIVERGED)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _expm_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` [rad] (Rodrigues)."""
    x, y, z = w.tolist()
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return np.array([
        [1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z],
        [a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z],
        [-a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)],
    ])


class OnlineEstimator:
    """Causal INS/GNSS/baro/magnetometer error-state Kalman filter.

    Parameters
    ----------
    config : SensorConfig
        Noise levels and GNSS latency (the filter's measurement and process
        noise come from it, as a real filter's would from the sensor data sheets).
    dt_s : float
        IMU/control step [s]; :meth:`update` must be called once per step.
    fusion_rate_hz : float
        Rate of covariance prediction + measurement update when no GNSS fix
        arrives (every fix triggers one); baro and magnetometer samples in
        between are averaged.
    gate_nis : float
        Gate on a measurement group's normalised innovation squared: rejected
        above ``gate_nis * m / 3 + 10`` for an m-dimensional group.
    max_rejections : int
        Consecutive rejected updates of one sensor that count as divergence.
    """

    # Covariance sanity bounds (1-sigma) beyond which the filter is declared diverged.
    _SIGMA_MAX = {"position": (DP, 1000.0), "velocity": (DV, 50.0), "attitude": (DTH, math.radians(30.0))}

    def __init__(self, config: SensorConfig, dt_s: float, *, fusion_rate_hz: float = 10.0, gate_nis: float = 60.0,
                 max_rejections: int = 25,
                 initial_gyro_bias_rps: np.ndarray | None = None, initial_accel_bias_mps2: np.ndarray | None = None):
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        c = self.config = config
        self.dt_s = dt_s
        self.gate_nis = gate_nis
        self.max_rejections = max_rejections
        self._lag_steps = int(math.floor(c.gps_latency_s / dt_s + 1e-9))
        self._hist: collections.deque[np.ndarray] = collections.deque(maxlen=self._lag_steps + 1)
        self._mag_n = config.mag_field_ned
        self._mag_hdg = math.atan2(self._mag_n[1], self._mag_n[0])
        # Nominal state.
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.R_nb = np.eye(3)
        self.bg = np.zeros(3) if initial_gyro_bias_rps is None else np.array(initial_gyro_bias_rps, float)
        self.ba = np.zeros(3) if initial_accel_bias_mps2 is None else np.array(initial_accel_bias_mps2, float)
        self.bb = 0.0
        self.baro_ref_m: float | None = None
        self._started = False
        self._heading_aligned = False
        self._gps_aligned = False
        self._prev_gyro = np.zeros(3)
        self._prev_accel = np.zeros(3)
        self._airspeed = math.nan
        self._ay = 0.0
        self._rejections = {"gps": 0, "baro": 0, "mag": 0}
        self._t = 0.0
        # Error-state filter.
        kf = self.kf = KalmanFilter(dim_x=N_ERR, dim_z=1)
        P = np.zeros(N_ERR)
        P[DP] = 100.0**2
        P[DV] = 10.0**2
        P[DTH] = [math.radians(3.0) ** 2, math.radians(3.0) ** 2, math.pi**2]
        P[BG] = (math.radians(c.gyro_bias_init_dps) if initial_gyro_bias_rps is None else math.radians(0.02)) ** 2 + 1e-12
        P[BA] = (c.accel_bias_init_mps2 if initial_accel_bias_mps2 is None else 0.005) ** 2 + 1e-12
        P[BB] = max(c.gps_alt_sigma_m, 1.0) ** 2
        kf.P = np.diag(P)
        q = np.zeros(N_ERR)
        # Small floors keep the filter from becoming over-confident on a model
        # that is, for JSBSim, only approximately the truth (vibration, lever arm).
        q[DV] = (max(c.accel_noise_mps2, 0.01) * dt_s) ** 2
        q[DTH] = (math.radians(max(c.gyro_noise_dps, 0.01)) * dt_s) ** 2
        q[BG] = (math.radians(max(c.gyro_bias_walk_dps_rts, 1e-4))) ** 2 * dt_s
        q[BA] = max(c.accel_bias_walk_mps2_rts, 1e-4) ** 2 * dt_s
        q[BB] = 0.01**2 * dt_s
        self._Q = np.diag(q)
        self._A = np.zeros((N_ERR, N_ERR))  # continuous-time error dynamics
        self._A[DP, DV] = _I3
        self._R_gps = np.diag([c.gps_pos_sigma_m**2] * 2 + [c.gps_alt_sigma_m**2] + [c.gps_vel_sigma_mps**2] * 3)
        self._r_baro = max(c.baro_sigma_m, 0.05) ** 2
        self._r_mag = max(c.mag_sigma_gauss, 1e-4) ** 2
        self.last_nis: dict[str, float] = {}
        self._H_gps = np.zeros((6, N_ERR))
        self._H_gps[0:3, DP] = _I3
        self._H_gps[3:6, DV] = _I3
        self._H_baro = np.zeros((1, N_ERR))
        self._H_baro[0, DP.start + 2] = -1.0
        self._H_baro[0, BB] = 1.0
        self._mag_skew = _skew(self._mag_n)
        self._fn_sum = np.zeros(3)
        self._R_sum = np.zeros((3, 3))
        self._n_pred = 0
        self._n_inject = 0
        self._fusion_steps = max(1, int(round(1.0 / (fusion_rate_hz * dt_s))))
        self._steps_since_fusion = 0
        self._mag_sum = np.zeros(3)
        self._mag_n_samples = 0
        self._baro_sum = 0.0
        self._baro_n_samples = 0

    # -- public --------------------------------------------------------------
    def update(self, frame: SensorFrame) -> EstimateState:
        """Propagate with this frame's IMU sample, fuse whatever aiding it carries, return the estimate."""
        self._t = frame.t_s
        self._check_finite(frame)
        if not self._started:
            self._initialise(frame)
        else:
            self._propagate(frame)
        self._hist.append(np.concatenate([self.p, self.v]))
        self._collect(frame)
        self._steps_since_fusion += 1
        if frame.gps_p_ned_m is not None or self._steps_since_fusion >= self._fusion_steps:
            self._fuse(frame)
        return self._estimate(frame)

    @property
    def sigmas(self) -> dict[str, np.ndarray]:
        """1-sigma of the error state, by block (m, m/s, rad, rad/s, m/s^2, m)."""
        s = np.sqrt(np.diag(self.kf.P))
        return {"p_ned_m": s[DP], "v_ned_mps": s[DV], "attitude_rad": s[DTH], "gyro_bias_rps": s[BG],
                "accel_bias_mps2": s[BA], "baro_bias_m": s[BB:BB + 1]}

    # -- internals -------------------------------------------------------------
    def _check_finite(self, frame: SensorFrame) -> None:
        total = math.fsum(frame.gyro_rps.tolist()) + math.fsum(frame.accel_mps2.tolist())
        for name in ("mag_b_gauss", "baro_alt_m", "airspeed_mps", "gps_p_ned_m", "gps_v_ned_mps"):
            val = getattr(frame, name)
            if val is not None:
                total += float(np.sum(val))
        if math.isfinite(total):
            return
        for name in ("gyro_rps", "accel_mps2", "mag_b_gauss", "baro_alt_m", "airspeed_mps", "gps_p_ned_m", "gps_v_ned_mps"):
            val = getattr(frame, name)
            if val is not None and not np.all(np.isfinite(val)):
                raise EstimatorDiverged(f"estimator: non-finite sensor input {name}={val!r} at t={frame.t_s:.3f} s")
        raise EstimatorDiverged(f"estimator: sensor input overflows at t={frame.t_s:.3f} s")

    def _initialise(self, frame: SensorFrame) -> None:
        """Level-flight alignment: tilt from the accelerometer, heading from the magnetometer."""
        f = frame.accel_mps2 - self.ba
        phi = math.atan2(-f[1], -f[2])
        theta = math.atan2(f[0], math.hypot(f[1], f[2]))
        self.R_nb = euler_to_R_nb(np.array([phi, theta, 0.0]))
        if frame.mag_b_gauss is not None:
            self._align_heading(frame.mag_b_gauss)
        self._prev_gyro = frame.gyro_rps.copy()
        self._prev_accel = frame.accel_mps2.copy()
        psi = R_nb_to_euler(self.R_nb)[2]
        if frame.airspeed_mps is not None:
            self.v = frame.airspeed_mps * np.array([math.cos(psi), math.sin(psi), 0.0])
        self._started = True

    def _align_heading(self, mag_b: np.ndarray) -> None:
        phi, theta, _ = R_nb_to_euler(self.R_nb)
        m_h = euler_to_R_nb(np.array([phi, theta, 0.0])) @ mag_b
        psi = self._mag_hdg - math.atan2(m_h[1], m_h[0])
        self.R_nb = euler_to_R_nb(np.array([phi, theta, psi]))
        self.kf.P[DTH, DTH] = np.diag([math.radians(3.0) ** 2] * 2 + [math.radians(5.0) ** 2])
        self._heading_aligned = True

    def _propagate(self, frame: SensorFrame) -> None:
        """Strapdown step (trapezoidal IMU samples) and accumulation of the error transition matrix."""
        dt = self.dt_s
        w = 0.5 * (self._prev_gyro + frame.gyro_rps) - self.bg
        f = 0.5 * (self._prev_accel + frame.accel_mps2) - self.ba
        self._prev_gyro = frame.gyro_rps
        self._prev_accel = frame.accel_mps2
        wx, wy, wz = w.tolist()
        fx, fy, fz = f.tolist()
        h = 0.5 * dt
        # f seen in the mid-interval body frame: R(t + dt/2) f ~ R (f + dt/2 w x f)
        f_mid = np.array([fx + h * (wy * fz - wz * fy), fy + h * (wz * fx - wx * fz), fz + h * (wx * fy - wy * fx)])
        R = self.R_nb
        f_n = R @ f_mid
        a = f_n + G_NED_MPS2
        self.p = self.p + (self.v + h * a) * dt
        self.v = self.v + a * dt
        self.R_nb = R @ _expm_so3(w * dt)
        # The error dynamics vary slowly: keep their mean over the fusion interval.
        self._fn_sum += f_n
        self._R_sum += R
        self._n_pred += 1

    def _collect(self, frame: SensorFrame) -> None:
        """Accumulate magnetometer and baro innovations between fusion ticks (averaged at fusion)."""
        if frame.mag_b_gauss is not None:
            if not self._heading_aligned:
                self._align_heading(frame.mag_b_gauss)
            else:  # nav-frame innovation R_nb m_b - m_n = [m_n]x dtheta
                self._mag_sum += self.R_nb @ frame.mag_b_gauss - self._mag_n
                self._mag_n_samples += 1
        if frame.baro_alt_m is not None and self._gps_aligned:
            if self.baro_ref_m is None:
                self.baro_ref_m = frame.baro_alt_m + self.p[2]
            else:
                self._baro_sum += frame.baro_alt_m - self.baro_ref_m - (-self.p[2] + self.bb)
                self._baro_n_samples += 1

    def _fuse(self, frame: SensorFrame) -> None:
        """Covariance prediction over the steps since the last fusion, then one stacked measurement update."""
        kf = self.kf
        if self._n_pred:
            n = self._n_pred
            T = n * self.dt_s
            A = self._A
            R_mean = self._R_sum / n
            A[DV, DTH] = -_skew(self._fn_sum / n)
            A[DV, BA] = -R_mean
            A[DTH, BG] = -R_mean
            AT = A * T
            F = np.eye(N_ERR) + AT + 0.5 * (AT @ AT)  # expm(A T) to second order (T ~ 0.1 s)
            kf.predict(F=F, Q=self._Q * n)
            self._fn_sum = np.zeros(3)
            self._R_sum = np.zeros((3, 3))
            self._n_pred = 0
        self._steps_since_fusion = 0
        zs, Hs, Rs = [], [], []
        P = kf.P
        if self._mag_n_samples:
            H = np.zeros((3, N_ERR))
            H[:, DTH] = self._mag_skew
            n = self._mag_n_samples
            self._gate("mag", self._mag_sum / n, H, np.eye(3) * (self._r_mag / n), P, zs, Hs, Rs)
            self._mag_sum = np.zeros(3)
            self._mag_n_samples = 0
        if self._baro_n_samples:
            n = self._baro_n_samples
            self._gate("baro", np.array([self._baro_sum / n]), self._H_baro, np.array([[self._r_baro / n]]), P, zs, Hs, Rs)
            self._baro_sum = 0.0
            self._baro_n_samples = 0
        if frame.gps_p_ned_m is not None and frame.gps_v_ned_mps is not None:
            if not self._gps_aligned:
                self._align_gps(frame)
            else:
                y = np.concatenate([frame.gps_p_ned_m, frame.gps_v_ned_mps]) - self._hist[0]
                self._gate("gps", y, self._H_gps, self._R_gps, P, zs, Hs, Rs)
        if zs:
            m = sum(len(z) for z in zs)
            R = np.zeros((m, m))
            i = 0
            for r in Rs:
                R[i:i + len(r), i:i + len(r)] = r
                i += len(r)
            kf.x = np.zeros((N_ERR, 1))
            kf.update(np.concatenate(zs).reshape(-1, 1), R=R, H=np.vstack(Hs))
            self._inject(kf.x[:, 0])
        self._health()

    def _align_gps(self, frame: SensorFrame) -> None:
        """First fix: set position/velocity directly (the fix is ``gps_latency_s`` old)."""
        P = self.kf.P
        self.p = frame.gps_p_ned_m + frame.gps_v_ned_mps * self.config.gps_latency_s
        self.v = frame.gps_v_ned_mps.copy()
        self._hist.clear()
        self._hist.append(np.concatenate([self.p, self.v]))
        for blk in (DP, DV):
            P[blk, :] = 0.0
            P[:, blk] = 0.0
        P[DP, DP] = np.diag(np.diag(self._R_gps)[:3]) + np.eye(3) * 1.0
        P[DV, DV] = np.diag(np.diag(self._R_gps)[3:]) + np.eye(3) * 0.1
        self._gps_aligned = True

    def _gate(self, name, y, H, R, P, zs, Hs, Rs) -> None:
        """Append a measurement group unless its normalised innovation is implausible."""
        S = H @ P @ H.T + R
        nis = float(y @ np.linalg.solve(S, y))
        self.last_nis[name] = nis
        if not math.isfinite(nis) or nis > self.gate_nis * len(y) / 3.0 + 10.0:
            self._rejections[name] += 1
            if self._rejections[name] >= self.max_rejections:
                raise EstimatorDiverged(
                    f"estimator: {self._rejections[name]} consecutive {name} updates rejected "
                    f"(normalised innovation {nis:.3g}) at t={self._t:.3f} s"
                )
            return
        self._rejections[name] = 0
        zs.append(y)
        Hs.append(H)
        Rs.append(R)

    def _inject(self, dx: np.ndarray) -> None:
        dp, dv = dx[DP], dx[DV]
        self.p = self.p + dp
        self.v = self.v + dv
        for h in self._hist:  # keep the delayed-fix reference consistent with the corrected state
            h[0:3] += dp
            h[3:6] += dv
        self.R_nb = _expm_so3(dx[DTH]) @ self.R_nb
        self._n_inject += 1
        if self._n_inject % 50 == 0:  # re-orthonormalise against round-off now and then
            u, _, vt = np.linalg.svd(self.R_nb)
            self.R_nb = u @ vt
        self.bg = self.bg + dx[BG]
        self.ba = self.ba + dx[BA]
        self.bb += dx[BB]
        self.kf.x = np.zeros((N_ERR, 1))

    def _health(self) -> None:
        P = self.kf.P
        d = np.diag(P)
        if not math.isfinite(float(P.sum())) or float(d.min()) < 0:
            raise EstimatorDiverged(f"estimator: covariance is not finite/positive at t={self._t:.3f} s")
        for name, (sl, limit) in self._SIGMA_MAX.items():
            if self._gps_aligned or name == "attitude":
                s = math.sqrt(float(np.max(d[sl])))
                if s > limit:
                    raise EstimatorDiverged(f"estimator: {name} 1-sigma {s:.3g} exceeds {limit:.3g} at t={self._t:.3f} s")
        if not (np.all(np.isfinite(self.p)) and np.all(np.isfinite(self.v)) and np.all(np.isfinite(self.R_nb))):
            raise EstimatorDiverged(f"estimator: non-finite state at t={self._t:.3f} s")

    def _estimate(self, frame: SensorFrame) -> EstimateState:
        euler = R_nb_to_euler(self.R_nb)
        omega = frame.gyro_rps - self.bg
        phi, theta = euler[0], euler[1]
        phi_dot = omega[0] + (omega[1] * math.sin(phi) + omega[2] * math.cos(phi)) * math.tan(theta)
        if frame.airspeed_mps is not None:
            if math.isnan(self._airspeed):
                self._airspeed = frame.airspeed_mps
            else:  # ~0.5 s time constant at the pitot rate
                self._airspeed += (frame.airspeed_mps - self._airspeed) * min(1.0, 1.0 / (0.5 * self.config.airspeed_rate_hz))
        ay = frame.accel_mps2[1] - self.ba[1]
        self._ay += (ay - self._ay) * min(1.0, self.dt_s / 0.1)  # ~0.1 s time constant
        return EstimateState(t_s=frame.t_s, p_ned_m=self.p.copy(), v_ned_mps=self.v.copy(), euler_rad=euler,
                             omega_b_rps=omega, phi_dot_rps=float(phi_dot),
                             airspeed_mps=float(self._airspeed) if not math.isnan(self._airspeed) else float(np.hypot(*self.v[:2])),
                             ay_mps2=float(self._ay))


# -- offline reconstruction ------------------------------------------------------

def _rts_channel(n: int, dt_s: float, jerk_sigma: float, meas: list[list[tuple[int, float, float]]]) -> np.ndarray:
    """RTS-smoothed (value, rate, acceleration) of one channel, shape (n, 3).

    Model: piecewise-constant white jerk, ``jerk_sigma`` = 1-sigma of the
    change of acceleration per step. ``meas[k]`` lists (state index, value,
    variance) measured at step k.
    """
    kf = KalmanFilter(dim_x=3, dim_z=1)
    kf.F = np.array([[1.0, dt_s, 0.5 * dt_s * dt_s], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]])
    kf.Q = Q_discrete_white_noise(dim=3, dt=dt_s, var=jerk_sigma**2)
    first = {i: v for m in meas[:50] for i, v, _ in reversed(m)}
    kf.x = np.array([[first.get(0, 0.0)], [first.get(1, 0.0)], [first.get(2, 0.0)]])
    kf.P = np.diag([1e4, 1e2, 1e2])
    Xs = np.zeros((n, 3, 1))
    Ps = np.zeros((n, 3, 3))
    rows = np.eye(3)
    for k in range(n):
        if k:
            kf.predict()
        if meas[k]:
            idx = [i for i, _, _ in meas[k]]
            kf.update(np.array([[v] for _, v, _ in meas[k]]), R=np.diag([r for _, _, r in meas[k]]), H=rows[idx])
        Xs[k] = kf.x
        Ps[k] = kf.P
    xs, _, _, _ = kf.rts_smoother(Xs, Ps)
    return xs[:, :, 0]


def reconstruct(frames: list[SensorFrame], config: SensorConfig, dt_s: float | None = None, *,
                roll_jerk_dps3: float = 0.5, heading_jerk_dps3: float = 1.0, position_jerk_mps3: float = 0.5) -> Trajectory:
    """The flown trajectory reconstructed from logged sensor frames (what a flight test would have).

    Two causal passes of :class:`OnlineEstimator` (the second starts from the
    biases the first ended with), then RTS smoothing of roll (estimated bank +
    gyro Euler roll rate), heading (estimated heading + gyro Euler yaw rate)
    and each NED position axis (GNSS position and velocity at their time of
    validity, INS acceleration, baro for height).

    Parameters
    ----------
    frames : list of SensorFrame
        One per control step, equally spaced.
    config : SensorConfig
        The noise the frames were made with (the smoother's measurement noise).
    dt_s : float, optional
        Step; default from the frame times.
    roll_jerk_dps3, heading_jerk_dps3, position_jerk_mps3 : float
        Smoother process noise: 1-sigma change of roll/yaw acceleration
        [deg/s^2] and of linear acceleration [m/s^2] per step. Smaller is smoother.

    Returns
    -------
    planner.Trajectory
        t [s], x, y, z [m NED], psi [rad, unwrapped], phi [rad], phi_dot
        [rad/s, Euler roll rate], v [m/s, horizontal speed].
    """
    n = len(frames)
    if n < 10:
        raise ValueError(f"reconstruct: need at least 10 frames, got {n}")
    t = np.array([f.t_s for f in frames])
    if dt_s is None:
        dt_s = float(np.median(np.diff(t)))
    first = OnlineEstimator(config, dt_s)
    for f in frames:
        first.update(f)
    est = OnlineEstimator(config, dt_s, initial_gyro_bias_rps=first.bg, initial_accel_bias_mps2=first.ba)
    euler = np.zeros((n, 3))
    omega = np.zeros((n, 3))
    a_ned = np.zeros((n, 3))
    baro_bias = np.zeros(n)
    for k, f in enumerate(frames):
        e = est.update(f)
        euler[k] = e.euler_rad
        omega[k] = e.omega_b_rps
        a_ned[k] = est.R_nb @ (f.accel_mps2 - est.ba) + G_NED_MPS2
        baro_bias[k] = est.bb
    rates = euler_rates(euler, omega)
    psi_est = np.unwrap(euler[:, 2])
    r_gyro = math.radians(max(config.gyro_noise_dps, 0.01)) ** 2
    r_att = math.radians(0.5) ** 2  # the causal attitude is used only as a slow reference
    roll = _rts_channel(n, dt_s, math.radians(roll_jerk_dps3),
                        [[(0, euler[k, 0], r_att), (1, rates[k, 0], r_gyro)] for k in range(n)])
    head = _rts_channel(n, dt_s, math.radians(heading_jerk_dps3),
                        [[(0, psi_est[k], r_att), (1, rates[k, 2], r_gyro)] for k in range(n)])
    lag = est._lag_steps
    r_acc = max(config.accel_noise_mps2, 0.01) ** 2 + (G_MPS2 * math.radians(0.1)) ** 2
    pos_var = [config.gps_pos_sigma_m**2, config.gps_pos_sigma_m**2, config.gps_alt_sigma_m**2]
    r_vel = max(config.gps_vel_sigma_mps, 0.01) ** 2
    axes = []
    for ax in range(3):
        meas: list[list[tuple[int, float, float]]] = [[(2, a_ned[k, ax], r_acc)] for k in range(n)]
        for k, f in enumerate(frames):
            if f.gps_p_ned_m is not None and f.gps_v_ned_mps is not None and k - lag >= 0:
                meas[k - lag] += [(0, f.gps_p_ned_m[ax], max(pos_var[ax], 0.01)), (1, f.gps_v_ned_mps[ax], r_vel)]
            if ax == 2 and f.baro_alt_m is not None and est.baro_ref_m is not None:
                meas[k].append((0, -(f.baro_alt_m - est.baro_ref_m - baro_bias[k]), max(config.baro_sigma_m, 0.05) ** 2))
        axes.append(_rts_channel(n, dt_s, position_jerk_mps3, meas))
    return Trajectory(t, axes[0][:, 0], axes[1][:, 0], axes[2][:, 0], head[:, 0], roll[:, 0], roll[:, 1],
                      np.hypot(axes[0][:, 1], axes[1][:, 1]),
                      meta={"source": "rts_smoother", "roll_jerk_dps3": roll_jerk_dps3,
                            "heading_jerk_dps3": heading_jerk_dps3, "position_jerk_mps3": position_jerk_mps3})

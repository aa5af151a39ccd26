"""State estimation from noisy sensors: an online INS/GNSS filter and an offline smoother.

Online (:class:`OnlineEstimator`, what the controller sees) is a loosely
coupled, error-state ("multiplicative") Kalman filter: the nominal state
(position, velocity, attitude ``R_nb``) is propagated at the IMU rate by strap-
down integration of gyro and accelerometer, and a 16-state *error* vector

    dp (3), dv (3), dtheta (3, NED small-angle attitude error),
    gyro bias (3), accel bias (3), baro bias (1)

is carried by a Kalman filter whose equations are ``filterpy.kalman.KalmanFilter``'s
(``use_filterpy=True`` runs filterpy's own object; by default the same
equations run on fixed-size numpy, see :meth:`OnlineEstimator._kf_update`).
After each measurement update the error is injected into the nominal state and
reset to 0. Why this and not
filterpy's EKF or UKF on the full state: the error dynamics are linear in the
error, so the plain ``KalmanFilter`` with a per-step ``F`` *is* the EKF, with no
Jacobian callbacks and no quaternion-in-the-state normalisation problems, and a
UKF would need 33 sigma points per step (far over the loop's budget).

Cost (the loop runs this at 50 Hz and wants >= 50x real time): each frame goes through one compiled
kernel (:mod:`.estimator_kernels`, numba): the strapdown, the aiding sums and, on fusion ticks (10 Hz, or a
GNSS fix), the covariance prediction with the transition matrix built from the error dynamics averaged over
the interval, the measurements of one tick (GNSS position/velocity, baro and 3-axis magnetometer averaged since
the last tick) gated with one block-diagonal solve and fused with one stacked update, the injection and the
health checks; the estimate comes from the same call. The equations and their order are
:class:`_ReferenceEstimator`'s (Python floats and numpy, and with ``use_filterpy=True`` filterpy's own
``KalmanFilter``): the same bits (tested). ~9-10 us per 50 Hz step in CPU time here against ~23 us for the
Python filter (``benchmarks/estimator_ab.py``); an offline pass is one kernel call over all frames.

Bank comes from the gyro, not the accelerometer (in a coordinated turn the
accelerometer reads about ``(0, 0, -g / cos phi)``). It is held to truth by the
INS mechanisation ``v_dot = R_nb f_b + g``: a tilt error rotates gravity into
the horizontal and makes the velocity drift, which the GNSS velocity sees; the
filter's ``dv/dtheta = -[R_nb f_b]x`` coupling turns that into a tilt and gyro
bias correction. GNSS latency is handled by comparing each fix with the
nominal state buffered at the fix's time of validity.

Offline (:func:`reconstruct`) runs the filter causally over the logged frames
(by default twice, the second pass starting from the biases the first ended
with), then smooths roll, heading and each position axis with 3-state
(value, rate, acceleration) linear Kalman filters and an RTS smoother, all five
channels batched in numpy (:func:`smooth_channels`). Roll rate is the one the
tuner takes ``upsilon`` (max minus min) of.

Size (~1000 lines): the Python filter (:class:`_ReferenceEstimator`, the reference and the specification
of the kernel) and :class:`OnlineEstimator`, which keeps its state in the kernel's arrays and does in Python
what happens once a run (the first frame's alignment, by the reference's code) or rarely (the heading
alignment, the SVD re-orthonormalisation, the error messages). The offline smoother is :mod:`.smoother`.
"""

from __future__ import annotations

import collections
import inspect
import math
import os

import numpy as np
from scipy.linalg import lapack

from planner.kinematics import euler_roll_rate
from planner.units import G_MPS2

from .sensors import SensorConfig, R_nb_to_euler, euler_to_R_nb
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


def _expm_so3_list(x: float, y: float, z: float) -> list[float]:
    """Rotation matrix (row-major, 9 floats) of the rotation vector (x, y, z) [rad] (Rodrigues)."""
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return [1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z,
            a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z,
            -a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)]


def _spd_solve(S: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``S^-1 b`` for a symmetric positive definite S (one LAPACK call; numpy's general solve if not SPD)."""
    _, x, info = lapack.dposv(S, b)
    return x if info == 0 else np.linalg.solve(S, b)


def _spd_inv(S: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive definite matrix (filterpy's ``kf.inv`` hook), ~3x cheaper than numpy's."""
    eye = _EYES.get(len(S))
    if eye is None:
        eye = _EYES[len(S)] = np.eye(len(S))  # dposv copies its right-hand side (overwrite_b=0): safe to share
    return _spd_solve(S, eye)


_EYES: dict[int, np.ndarray] = {}


def _mul33(a: list[float], b: list[float]) -> list[float]:
    """Product of two row-major 3x3 matrices given as 9-float lists."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return [a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8]


class _ErrorFilter:
    """What the filter keeps between steps, under the names filterpy's ``KalmanFilter`` gives them: the error
    state ``x`` (16, 1), its covariance ``P`` (16, 16) and the last innovation covariance ``S``.

    Why not filterpy's object itself: importing ``filterpy.kalman`` imports all of filterpy and with it
    ``scipy.stats``, ``scipy.signal`` and ``scipy.ndimage`` (0.75 s of CPU in a fresh process, measured), for a
    class of which the filter uses two methods. Today a run imports most of that scipy anyway (through
    ``tuning.extract``), so this saves a run's process ~5 ms; it keeps the filter off that import chain.
    """

    def __init__(self, dim_x: int) -> None:
        self.x = np.zeros((dim_x, 1))
        self.P = np.eye(dim_x)
        self.S = np.zeros((0, 0))


class _ReferenceEstimator:
    """The filter on Python floats and numpy (what :class:`OnlineEstimator` compiles): what
    ``OnlineEstimator(..., use_filterpy=True)`` builds, with filterpy's own ``KalmanFilter`` for the predict and
    update steps (``use_filterpy=False`` here: the same equations on fixed-size numpy). The reference for tests.

    Causal INS/GNSS/baro/magnetometer error-state Kalman filter.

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
    initial_gyro_bias_rps, initial_accel_bias_mps2 : array (3,), optional
        Known biases [rad/s, m/s^2] (body); their initial uncertainty is then small.
    use_filterpy : bool
        Run the predict and update steps with ``filterpy.kalman.KalmanFilter`` itself (imported then) instead
        of the same equations on fixed-size numpy; the two give the same estimates bit for bit (tested). The
        reference, for tests.
    """

    # Covariance sanity bounds (1-sigma) beyond which the filter is declared diverged.
    _SIGMA_MAX = {"position": (DP, 1000.0), "velocity": (DV, 50.0), "attitude": (DTH, math.radians(30.0))}

    def __init__(self, config: SensorConfig, dt_s: float, *, fusion_rate_hz: float = 10.0, gate_nis: float = 60.0,
                 max_rejections: int = 25,
                 initial_gyro_bias_rps: np.ndarray | None = None, initial_accel_bias_mps2: np.ndarray | None = None,
                 use_filterpy: bool = False):
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        c = self.config = config
        self.dt_s = dt_s
        self._setup = (fusion_rate_hz, gate_nis, max_rejections, initial_gyro_bias_rps is None,
                       initial_accel_bias_mps2 is None)
        self._n_frames = 0
        self.gate_nis = gate_nis
        self.max_rejections = max_rejections
        self._lag_steps = int(math.floor(c.gps_latency_s / dt_s + 1e-9))
        # Nominal p, v (NED) at each of the last lag+1 steps, as mutable [pn, pe, pd, vn, ve, vd] lists.
        self._hist: collections.deque[list[float]] = collections.deque(maxlen=self._lag_steps + 1)
        self._mag_n = config.mag_field_ned
        self._mag_nl = self._mag_n.tolist()
        self._mag_hdg = math.atan2(self._mag_n[1], self._mag_n[0])
        # Nominal state, kept as Python floats (3-vectors are cheaper that way than as numpy arrays).
        self._p = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._R = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]  # R_nb, row-major
        self._bg = [0.0] * 3 if initial_gyro_bias_rps is None else [float(x) for x in initial_gyro_bias_rps]
        self._ba = [0.0] * 3 if initial_accel_bias_mps2 is None else [float(x) for x in initial_accel_bias_mps2]
        self.bb = 0.0
        self.baro_ref_m: float | None = None
        self._started = False
        self._heading_aligned = False
        self._gps_aligned = False
        self._prev_gyro = [0.0] * 3
        self._prev_accel = [0.0] * 3
        self._airspeed = math.nan
        self._airspeed_gain = min(1.0, 1.0 / (0.5 * c.airspeed_rate_hz))  # ~0.5 s time constant at the pitot rate
        self._ay = 0.0
        self._ay_gain = min(1.0, dt_s / 0.1)  # ~0.1 s time constant
        self._rejections = {"gps": 0, "baro": 0, "mag": 0}
        self._t = 0.0
        # Error-state filter.
        self.use_filterpy = use_filterpy
        if use_filterpy:
            from filterpy.kalman import KalmanFilter

            kf = self.kf = KalmanFilter(dim_x=N_ERR, dim_z=1)
            kf.inv = _spd_inv  # filterpy's documented hook; S is symmetric positive definite
        else:
            kf = self.kf = _ErrorFilter(N_ERR)
        self._I = np.eye(N_ERR)
        P = np.zeros(N_ERR)
        P[DP] = 100.0**2
        P[DV] = 10.0**2
        P[DTH] = [math.radians(3.0) ** 2, math.radians(3.0) ** 2, math.pi**2]
        P[BG] = (math.radians(c.gyro_bias_init_dps) if initial_gyro_bias_rps is None else math.radians(0.02)) ** 2 + 1e-12
        P[BA] = (c.accel_bias_init_mps2 if initial_accel_bias_mps2 is None else 0.005) ** 2 + 1e-12
        P[BB] = max(c.gps_alt_sigma_m, 1.0) ** 2
        kf.P = np.diag(P)
        self._x0 = np.zeros((N_ERR, 1))  # the error state is zero between updates (reset on injection)
        kf.x = self._x0
        q = np.zeros(N_ERR)
        # Small floors keep the filter from becoming over-confident on a model
        # that is, for JSBSim, only approximately the truth (vibration, lever arm).
        q[DV] = (max(c.accel_noise_mps2, 0.01) * dt_s) ** 2
        q[DTH] = (math.radians(max(c.gyro_noise_dps, 0.01)) * dt_s) ** 2
        q[BG] = (math.radians(max(c.gyro_bias_walk_dps_rts, 1e-4))) ** 2 * dt_s
        q[BA] = max(c.accel_bias_walk_mps2_rts, 1e-4) ** 2 * dt_s
        q[BB] = 0.01**2 * dt_s
        self._Q = np.diag(q)
        self._Qn: dict[int, np.ndarray] = {}  # Q accumulated over n steps, by n
        self._F = np.eye(N_ERR)  # error transition over one fusion interval (blocks rewritten each time)
        flat = np.arange(N_ERR * N_ERR).reshape(N_ERR, N_ERR)
        self._F_idx = np.concatenate([np.diag(flat[DP, DV])] + [flat[r, c].ravel() for r, c in (
            (DV, DTH), (DV, BA), (DTH, BG), (DP, DTH), (DP, BA), (DV, BG))])
        self._r_gps = [c.gps_pos_sigma_m**2] * 2 + [c.gps_alt_sigma_m**2] + [c.gps_vel_sigma_mps**2] * 3
        self._r_baro = max(c.baro_sigma_m, 0.05) ** 2
        self._r_mag = max(c.mag_sigma_gauss, 1e-4) ** 2
        self.last_nis: dict[str, float] = {}
        H_mag = np.zeros((3, N_ERR))
        H_mag[:, DTH] = _skew(self._mag_n)  # nav-frame innovation R_nb m_b - m_n = [m_n]x dtheta
        H_baro = np.zeros((1, N_ERR))
        H_baro[0, DP.start + 2] = -1.0
        H_baro[0, BB] = 1.0
        H_gps = np.zeros((6, N_ERR))
        H_gps[0:3, DP] = _I3
        H_gps[3:6, DV] = _I3
        self._H = {"mag": H_mag, "baro": H_baro, "gps": H_gps}
        self._stack: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray, list[tuple[str, slice]]]] = {}
        self._R_cache: dict[tuple[float, ...], np.ndarray] = {}
        self._fn_sum = [0.0] * 3
        self._R_sum = [0.0] * 9
        self._n_pred = 0
        self._n_inject = 0
        self._fusion_steps = max(1, int(round(1.0 / (fusion_rate_hz * dt_s))))
        self._steps_since_fusion = 0
        self._mag_sum = [0.0] * 3
        self._mag_n_samples = 0
        self._baro_sum = 0.0
        self._baro_n_samples = 0

    # -- public --------------------------------------------------------------
    def update(self, frame: SensorFrame) -> EstimateState:
        """Propagate with this frame's IMU sample, fuse whatever aiding it carries, return the estimate."""
        gyro = frame.gyro_rps.tolist()
        accel = frame.accel_mps2.tolist()
        self._advance(frame, gyro, accel)
        return self._estimate(frame, gyro, accel)

    def _advance(self, frame: SensorFrame, gyro: list[float], accel: list[float]) -> None:
        """Everything :meth:`update` does but building the estimate (what an offline pass needs).

        The per-step parts (input check, strapdown, aiding sums) are written out here rather than called: three
        calls and their argument lists per step were ~6 % of the filter's time (measured); the arithmetic is
        theirs, in their order (the estimates are the same bits, tested against the earlier code's recording).
        """
        self._t = frame.t_s
        mag, gps_p, baro = frame.mag_b_gauss, frame.gps_p_ned_m, frame.baro_alt_m
        # One sum of scalars: any NaN/inf (or overflow) makes it non-finite.
        total = gyro[0] + gyro[1] + gyro[2] + accel[0] + accel[1] + accel[2]
        for val in (mag, gps_p, frame.gps_v_ned_mps):
            if val is not None:
                total += val[0] + val[1] + val[2]
        for val in (baro, frame.airspeed_mps):
            if val is not None:
                total += val
        if not math.isfinite(total):
            self._raise_non_finite(frame)
        if not self._started:
            self._initialise(frame, gyro, accel)
        else:
            # Strapdown step (trapezoidal IMU samples) and accumulation of the error dynamics' means.
            dt = self.dt_s
            h = 0.5 * dt
            pg, pa, bg, ba = self._prev_gyro, self._prev_accel, self._bg, self._ba
            wx = 0.5 * (pg[0] + gyro[0]) - bg[0]
            wy = 0.5 * (pg[1] + gyro[1]) - bg[1]
            wz = 0.5 * (pg[2] + gyro[2]) - bg[2]
            fx = 0.5 * (pa[0] + accel[0]) - ba[0]
            fy = 0.5 * (pa[1] + accel[1]) - ba[1]
            fz = 0.5 * (pa[2] + accel[2]) - ba[2]
            self._prev_gyro = gyro
            self._prev_accel = accel
            # f seen in the mid-interval body frame: R(t + dt/2) f ~ R (f + dt/2 w x f)
            mx, my, mz = fx + h * (wy * fz - wz * fy), fy + h * (wz * fx - wx * fz), fz + h * (wx * fy - wy * fx)
            r0, r1, r2, r3, r4, r5, r6, r7, r8 = self._R
            fn0 = r0 * mx + r1 * my + r2 * mz
            fn1 = r3 * mx + r4 * my + r5 * mz
            fn2 = r6 * mx + r7 * my + r8 * mz
            a2 = fn2 + G_MPS2
            p, v = self._p, self._v
            self._p = [p[0] + (v[0] + h * fn0) * dt, p[1] + (v[1] + h * fn1) * dt, p[2] + (v[2] + h * a2) * dt]
            self._v = [v[0] + fn0 * dt, v[1] + fn1 * dt, v[2] + a2 * dt]
            # R <- R expm([w dt]x): :func:`_expm_so3_list` and :func:`_mul33`, written out
            x, y, z = wx * dt, wy * dt, wz * dt
            th2 = x * x + y * y + z * z
            if th2 < 1e-16:
                a, b = 1.0, 0.5
            else:
                th = math.sqrt(th2)
                a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
            e0, e1, e2 = 1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z
            e3, e4, e5 = a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z
            e6, e7, e8 = -a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)
            self._R = [r0 * e0 + r1 * e3 + r2 * e6, r0 * e1 + r1 * e4 + r2 * e7, r0 * e2 + r1 * e5 + r2 * e8,
                       r3 * e0 + r4 * e3 + r5 * e6, r3 * e1 + r4 * e4 + r5 * e7, r3 * e2 + r4 * e5 + r5 * e8,
                       r6 * e0 + r7 * e3 + r8 * e6, r6 * e1 + r7 * e4 + r8 * e7, r6 * e2 + r7 * e5 + r8 * e8]
            # The error dynamics vary slowly: keep their mean over the fusion interval.
            s = self._fn_sum
            s[0] += fn0
            s[1] += fn1
            s[2] += fn2
            rs = self._R_sum
            self._R_sum = [rs[0] + r0, rs[1] + r1, rs[2] + r2, rs[3] + r3, rs[4] + r4, rs[5] + r5, rs[6] + r6,
                           rs[7] + r7, rs[8] + r8]
            self._n_pred += 1
        self._hist.append(self._p + self._v)
        # Magnetometer and baro innovations between fusion ticks (averaged at fusion).
        if mag is not None:
            if not self._heading_aligned:
                self._align_heading(mag)
            else:  # nav-frame innovation R_nb m_b - m_n = [m_n]x dtheta
                bx, by, bz = mag.tolist()
                R, mn, s = self._R, self._mag_nl, self._mag_sum
                s[0] += R[0] * bx + R[1] * by + R[2] * bz - mn[0]
                s[1] += R[3] * bx + R[4] * by + R[5] * bz - mn[1]
                s[2] += R[6] * bx + R[7] * by + R[8] * bz - mn[2]
                self._mag_n_samples += 1
        if baro is not None and self._gps_aligned:
            if self.baro_ref_m is None:
                self.baro_ref_m = baro + self._p[2]
            else:
                self._baro_sum += baro - self.baro_ref_m - (-self._p[2] + self.bb)
                self._baro_n_samples += 1
        self._steps_since_fusion += 1
        if gps_p is not None or self._steps_since_fusion >= self._fusion_steps:
            self._fuse(frame)
        self._n_frames += 1  # counted once the frame is fully processed (a raise leaves the count short)

    def is_fresh_pass_over(self, n_frames: int, config: SensorConfig, dt_s: float) -> bool:
        """True if this filter was built as ``OnlineEstimator(config, dt_s)`` (every other argument at its
        default, ``config`` the same object) and has processed exactly ``n_frames`` frames, no more.

        Its state is then bit for bit the state a new filter reaches over the same frames: what the offline
        reconstruction's first pass would compute (:func:`harness.sim.smoother.reconstruct`, ``online=``).
        """
        return (self._setup == _DEFAULT_SETUP and self.config is config and self.dt_s == dt_s
                and self._n_frames == n_frames)

    @property
    def p(self) -> np.ndarray:
        """Nominal position [m, NED]."""
        return np.array(self._p)

    @property
    def v(self) -> np.ndarray:
        """Nominal velocity [m/s, NED]."""
        return np.array(self._v)

    @property
    def R_nb(self) -> np.ndarray:
        """Nominal attitude, body (FRD) to NED, (3, 3)."""
        return np.array(self._R).reshape(3, 3)

    @property
    def bg(self) -> np.ndarray:
        """Gyro bias estimate [rad/s, body]."""
        return np.array(self._bg)

    @property
    def ba(self) -> np.ndarray:
        """Accelerometer bias estimate [m/s^2, body]."""
        return np.array(self._ba)

    @property
    def sigmas(self) -> dict[str, np.ndarray]:
        """1-sigma of the error state, by block (m, m/s, rad, rad/s, m/s^2, m)."""
        s = np.sqrt(np.diag(self.kf.P))
        return {"p_ned_m": s[DP], "v_ned_mps": s[DV], "attitude_rad": s[DTH], "gyro_bias_rps": s[BG],
                "accel_bias_mps2": s[BA], "baro_bias_m": s[BB:BB + 1]}

    # -- internals -------------------------------------------------------------
    def _raise_non_finite(self, frame: SensorFrame) -> None:
        """Name the input that made :meth:`_advance`'s sum of the inputs non-finite, and raise."""
        for name in ("gyro_rps", "accel_mps2", "mag_b_gauss", "baro_alt_m", "airspeed_mps", "gps_p_ned_m", "gps_v_ned_mps"):
            val = getattr(frame, name)
            if val is not None and not np.all(np.isfinite(val)):
                raise EstimatorDiverged(f"estimator: non-finite sensor input {name}={val!r} at t={frame.t_s:.3f} s")
        raise EstimatorDiverged(f"estimator: sensor input overflows at t={frame.t_s:.3f} s")

    def _initialise(self, frame: SensorFrame, gyro: list[float], accel: list[float]) -> None:
        """Level-flight alignment: tilt from the accelerometer, heading from the magnetometer."""
        f = [accel[i] - self._ba[i] for i in range(3)]
        phi = math.atan2(-f[1], -f[2])
        theta = math.atan2(f[0], math.hypot(f[1], f[2]))
        self._R = euler_to_R_nb(np.array([phi, theta, 0.0])).ravel().tolist()
        if frame.mag_b_gauss is not None:
            self._align_heading(frame.mag_b_gauss)
        self._prev_gyro = gyro
        self._prev_accel = accel
        psi = math.atan2(self._R[3], self._R[0])
        if frame.airspeed_mps is not None:
            self._v = [frame.airspeed_mps * math.cos(psi), frame.airspeed_mps * math.sin(psi), 0.0]
        self._started = True

    def _align_heading(self, mag_b: np.ndarray) -> None:
        phi, theta, _ = R_nb_to_euler(self.R_nb)
        m_h = euler_to_R_nb(np.array([phi, theta, 0.0])) @ mag_b
        psi = self._mag_hdg - math.atan2(m_h[1], m_h[0])
        self._R = euler_to_R_nb(np.array([phi, theta, psi])).ravel().tolist()
        self.kf.P[DTH, DTH] = np.diag([math.radians(3.0) ** 2] * 2 + [math.radians(5.0) ** 2])
        self._heading_aligned = True

    def _predict(self) -> None:
        """Covariance prediction over the steps since the last fusion, with the mean error dynamics.

        ``F = expm(A T)`` to second order (T ~ 0.1 s), written out by blocks:
        A has dp/dv = I, dv/dtheta = -[f_n]x, dv/dba = -R, dtheta/dbg = -R, so
        A^2 has dp/dtheta = -[f_n]x, dp/dba = -R and dv/dbg = [f_n]x R.
        """
        n = self._n_pred
        T = n * self.dt_s
        h = 0.5 * T * T
        inv_n = 1.0 / n
        s0, s1, s2, s3, s4, s5, s6, s7, s8 = self._R_sum
        r0, r1, r2, r3, r4, r5 = s0 * inv_n, s1 * inv_n, s2 * inv_n, s3 * inv_n, s4 * inv_n, s5 * inv_n  # mean R_nb
        r6, r7, r8 = s6 * inv_n, s7 * inv_n, s8 * inv_n
        f0, f1, f2 = self._fn_sum
        fx, fy, fz = f0 * inv_n, f1 * inv_n, f2 * inv_n  # mean f_n; [f_n]x = [[0, -fz, fy], [fz, 0, -fx], [-fy, fx, 0]]
        nfx, nfy, nfz = -fx, -fy, -fz
        mT, mh = -T, -h
        zT, zh = mT * 0.0, mh * 0.0  # the zeros of -T [f_n]x and -h [f_n]x (-0.0, as the products give them)
        TR = [mT * r0, mT * r1, mT * r2, mT * r3, mT * r4, mT * r5, mT * r6, mT * r7, mT * r8]
        # One scatter into the preallocated F, blocks in the order of self._F_idx: I T, -T [f_n]x, -T R (twice),
        # -h [f_n]x, -h R, h [f_n]x R (one list, written out: ~2x cheaper than building it from comprehensions).
        self._F.flat[self._F_idx] = [
            T, T, T,
            zT, mT * nfz, mT * fy, mT * fz, zT, mT * nfx, mT * nfy, mT * fx, zT,
            *TR, *TR,
            zh, mh * nfz, mh * fy, mh * fz, zh, mh * nfx, mh * nfy, mh * fx, zh,
            mh * r0, mh * r1, mh * r2, mh * r3, mh * r4, mh * r5, mh * r6, mh * r7, mh * r8,
            h * (nfz * r3 + fy * r6), h * (nfz * r4 + fy * r7), h * (nfz * r5 + fy * r8),
            h * (fz * r0 - fx * r6), h * (fz * r1 - fx * r7), h * (fz * r2 - fx * r8),
            h * (nfy * r0 + fx * r3), h * (nfy * r1 + fx * r4), h * (nfy * r2 + fx * r5)]
        F = self._F
        Q = self._Qn.get(n)
        if Q is None:
            Q = self._Qn[n] = self._Q * n
        self._kf_predict(F, Q)
        self._fn_sum = [0.0] * 3
        self._R_sum = [0.0] * 9
        self._n_pred = 0

    def _fuse(self, frame: SensorFrame) -> None:
        """Covariance prediction over the steps since the last fusion, then one stacked measurement update."""
        if self._n_pred:
            self._predict()
        self._steps_since_fusion = 0
        names: list[str] = []
        ys: list[float] = []
        rs: list[float] = []
        if self._mag_n_samples:
            n = self._mag_n_samples
            names.append("mag")
            ys += [x / n for x in self._mag_sum]
            rs += [self._r_mag / n] * 3
            self._mag_sum = [0.0] * 3
            self._mag_n_samples = 0
        if self._baro_n_samples:
            n = self._baro_n_samples
            names.append("baro")
            ys.append(self._baro_sum / n)
            rs.append(self._r_baro / n)
            self._baro_sum = 0.0
            self._baro_n_samples = 0
        if frame.gps_p_ned_m is not None and frame.gps_v_ned_mps is not None:
            if not self._gps_aligned:
                self._align_gps(frame)
            else:
                names.append("gps")
                ref = self._hist[0]
                ys += [a - b for a, b in zip(frame.gps_p_ned_m.tolist() + frame.gps_v_ned_mps.tolist(), ref)]
                rs += self._r_gps
        if names:
            self._update(names, ys, rs)
        self._health()

    def _stacked(self, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, list[tuple[str, slice]]]:
        """Stacked H, a block-diagonal mask and the rows of each group, for a combination of groups (cached)."""
        got = self._stack.get(names)
        if got is None:
            H = np.vstack([self._H[g] for g in names])
            mask = np.zeros((len(H), len(H)))
            rows, i = [], 0
            for g in names:
                m = len(self._H[g])
                mask[i:i + m, i:i + m] = 1.0
                rows.append((g, slice(i, i + m)))
                i += m
            got = self._stack[names] = (H, mask, rows)
        return got

    def _update(self, names: list[str], ys: list[float], rs: list[float]) -> None:
        """One stacked update; groups whose normalised innovation is implausible are dropped and it is redone.

        The gate uses filterpy's own innovation covariance ``kf.S`` (the prior's
        ``H P H^T + R``): each group's NIS is ``y_g S_gg^-1 y_g``, all groups in
        one block-diagonal solve. Rejections are rare, so updating first and
        redoing the update without the rejected groups costs less than
        computing ``S`` twice on every tick.
        """
        kf = self.kf
        P0 = kf.P  # filterpy assigns a new P on update, so this stays the prior
        H, mask, rows = self._stacked(tuple(names))
        key = tuple(rs)  # a handful of combinations recur (which sensors, how many samples averaged)
        R = self._R_cache.get(key)
        if R is None:
            R = self._R_cache[key] = np.diag(rs)
        z = np.array(ys).reshape(-1, 1)
        self._kf_update(z, R, H)
        yw = (z[:, 0] * _spd_solve(kf.S * mask, z[:, 0])).tolist()
        accepted = []
        for g, sl in rows:
            nis = math.fsum(yw[sl])
            self.last_nis[g] = nis
            m = sl.stop - sl.start
            if not math.isfinite(nis) or nis > self.gate_nis * m / 3.0 + 10.0:
                self._rejections[g] += 1
                if self._rejections[g] >= self.max_rejections:
                    raise EstimatorDiverged(
                        f"estimator: {self._rejections[g]} consecutive {g} updates rejected "
                        f"(normalised innovation {nis:.3g}) at t={self._t:.3f} s"
                    )
            else:
                self._rejections[g] = 0
                accepted.append(g)
        if len(accepted) < len(names):
            kf.P = P0
            kf.x = self._x0
            if not accepted:
                return
            idx = np.concatenate([np.arange(len(ys))[sl] for g, sl in rows if g in accepted])
            self._kf_update(z[idx], R[np.ix_(idx, idx)], H[idx])
        self._inject(kf.x[:, 0].tolist())

    # filterpy's KalmanFilter defines the filter (``use_filterpy=True`` runs it); these two are its predict and
    # update equations, in its order, on the same numpy calls, without its per-call bookkeeping (prior and
    # posterior copies, ``deepcopy(z)``, argument checks): 12 % of the whole filter step's CPU time (measured),
    # bit for bit the same P, S and x (tested against filterpy on recorded frames).

    def _kf_predict(self, F: np.ndarray, Q: np.ndarray) -> None:
        """``KalmanFilter.predict(F=F, Q=Q)`` of the zero error state (alpha = 1: filterpy's ``1.0 *`` is exact)."""
        kf = self.kf
        kf.x = self._x0
        if self.use_filterpy:
            kf.predict(F=F, Q=Q)
            return
        kf.P = np.dot(np.dot(F, kf.P), F.T) + Q  # x stays 0: F @ 0, and every later step starts from _x0

    def _kf_update(self, z: np.ndarray, R: np.ndarray, H: np.ndarray) -> None:
        """``KalmanFilter.update(z, R=R, H=H)`` from the zero error state (y = z - H 0 is z, bit for bit)."""
        kf = self.kf
        kf.x = self._x0
        if self.use_filterpy:
            kf.update(z, R=R, H=H)
            return
        dot = np.dot
        P = kf.P
        PHT = dot(P, H.T)
        S = kf.S = dot(H, PHT) + R
        K = dot(PHT, _spd_inv(S))
        kf.x = self._x0 + dot(K, z)
        I_KH = self._I - dot(K, H)
        kf.P = dot(dot(I_KH, P), I_KH.T) + dot(dot(K, R), K.T)

    def _align_gps(self, frame: SensorFrame) -> None:
        """First fix: set position/velocity directly (the fix is ``gps_latency_s`` old)."""
        P = self.kf.P
        lat = self.config.gps_latency_s
        self._p = (frame.gps_p_ned_m + frame.gps_v_ned_mps * lat).tolist()
        self._v = frame.gps_v_ned_mps.tolist()
        self._hist.clear()
        self._hist.append(self._p + self._v)
        for blk in (DP, DV):
            P[blk, :] = 0.0
            P[:, blk] = 0.0
        P[DP, DP] = np.diag(self._r_gps[:3]) + np.eye(3) * 1.0
        P[DV, DV] = np.diag(self._r_gps[3:]) + np.eye(3) * 0.1
        self._gps_aligned = True

    def _inject(self, dx: list[float]) -> None:
        d0, d1, d2, d3, d4, d5 = dx[0:6]
        p, v = self._p, self._v
        self._p = [p[0] + d0, p[1] + d1, p[2] + d2]
        self._v = [v[0] + d3, v[1] + d4, v[2] + d5]
        for h in self._hist:  # keep the delayed-fix reference consistent with the corrected state
            h[0] += d0
            h[1] += d1
            h[2] += d2
            h[3] += d3
            h[4] += d4
            h[5] += d5
        self._R = _mul33(_expm_so3_list(dx[6], dx[7], dx[8]), self._R)
        self._n_inject += 1
        if self._n_inject % 50 == 0:  # re-orthonormalise against round-off now and then
            u, _, vt = np.linalg.svd(self.R_nb)
            self._R = (u @ vt).ravel().tolist()
        self._bg = [a + b for a, b in zip(self._bg, dx[9:12])]
        self._ba = [a + b for a, b in zip(self._ba, dx[12:15])]
        self.bb += dx[15]
        self.kf.x = self._x0

    def _health(self) -> None:
        P = self.kf.P
        if not math.isfinite(float(P.sum())):
            raise EstimatorDiverged(f"estimator: covariance is not finite/positive at t={self._t:.3f} s")
        d = P.diagonal().tolist()
        if min(d) < 0:
            raise EstimatorDiverged(f"estimator: covariance is not finite/positive at t={self._t:.3f} s")
        for name, (sl, limit) in self._SIGMA_MAX.items():
            if self._gps_aligned or name == "attitude":
                s = math.sqrt(max(d[sl]))
                if s > limit:
                    raise EstimatorDiverged(f"estimator: {name} 1-sigma {s:.3g} exceeds {limit:.3g} at t={self._t:.3f} s")
        if not math.isfinite(math.fsum(self._p) + math.fsum(self._v) + math.fsum(self._R)):
            raise EstimatorDiverged(f"estimator: non-finite state at t={self._t:.3f} s")

    def _estimate(self, frame: SensorFrame, gyro: list[float], accel: list[float]) -> EstimateState:
        R = self._R
        phi = math.atan2(R[7], R[8])
        theta = -math.asin(max(-1.0, min(1.0, R[6])))
        psi = math.atan2(R[3], R[0])
        bg = self._bg
        p, q, r = gyro[0] - bg[0], gyro[1] - bg[1], gyro[2] - bg[2]
        phi_dot = euler_roll_rate(p, q, r, phi, theta)
        if frame.airspeed_mps is not None:
            if math.isnan(self._airspeed):
                self._airspeed = frame.airspeed_mps
            else:
                self._airspeed += (frame.airspeed_mps - self._airspeed) * self._airspeed_gain
        self._ay += (accel[1] - self._ba[1] - self._ay) * self._ay_gain
        aspd = self._airspeed if not math.isnan(self._airspeed) else math.hypot(self._v[0], self._v[1])
        a = np.array(self._p + self._v + [phi, theta, psi, p, q, r])  # one array, four (3,) views (~1 us per array)
        return EstimateState(t_s=frame.t_s, p_ned_m=a[0:3], v_ned_mps=a[3:6], euler_rad=a[6:9], omega_b_rps=a[9:12],
                             phi_dot_rps=phi_dot, airspeed_mps=float(aspd), ay_mps2=self._ay)


_DEFAULT_SETUP = tuple(inspect.signature(_ReferenceEstimator).parameters[k].default
                       for k in ("fusion_rate_hz", "gate_nis", "max_rejections")) + (True, True)


# -- offline reconstruction ------------------------------------------------------


_Z3 = np.zeros(3)
_BLOCK_NAMES = ("mag", "baro", "gps")
_EK = None  # harness.sim.estimator_kernels, once imported (numba: where a flight or its evaluation is set up)
_CHILD_ENV = "HELITURN_KERNEL_COMPILE_CHILD"


def _kernels():
    """:mod:`.estimator_kernels`, imported on first use; on a machine where numba's disk cache does not hold the
    kernels yet, a child process compiles them first (~70 s of CPU and ~600 MB of LLVM memory that would
    otherwise stay in this process: a pool parent's workers fork with it, above the executor's recycling
    limit), and this process loads what it cached."""
    global _EK
    if _EK is None:
        from . import estimator_kernels as ek
        from . import smoother_kernels as sk

        if not os.environ.get(_CHILD_ENV):
            try:
                cached = all(os.path.exists(k._cache._cache_file._index_path)
                             for k in (ek.update, ek.run_pass, sk.forward, sk.backward))
            except AttributeError:  # another numba's internals: compile here
                cached = True
            if not cached:
                import subprocess
                import sys

                subprocess.run([sys.executable, "-c", "from harness.sim.estimator import warm_up_kernels as w; w()"],
                               env={**os.environ, _CHILD_ENV: "1"}, capture_output=True, check=False)
        _EK = ek
    return _EK


class _KernelErrorState:
    """``OnlineEstimator.kf``: the error filter's ``P`` (the kernel's own array), last ``S`` and ``x`` (always 0
    between steps), under filterpy's names."""

    def __init__(self, est: "OnlineEstimator") -> None:
        self._est = est

    @property
    def P(self) -> np.ndarray:
        return self._est._P

    @property
    def S(self) -> np.ndarray:
        m = int(self._est._is[14])
        return self._est._S[:m, :m].copy()

    @property
    def x(self) -> np.ndarray:
        return np.zeros((N_ERR, 1))


class OnlineEstimator:
    """Causal INS/GNSS/baro/magnetometer error-state Kalman filter: the equations of :class:`_ReferenceEstimator`
    (its docstring has the parameters), each frame through one compiled kernel (:mod:`.estimator_kernels`).

    ``use_filterpy=True`` builds the reference instead (Python floats and filterpy's own ``KalmanFilter``): the two
    give the same estimates, covariance and NIS, bit for bit (tested). The first frame goes through the reference's
    Python code (alignment; once a run), whose state the kernel's arrays then take over.
    """

    _SIGMA_MAX = _ReferenceEstimator._SIGMA_MAX

    def __new__(cls, *args, use_filterpy: bool = False, **kwargs):
        if use_filterpy:
            return _ReferenceEstimator(*args, use_filterpy=True, **kwargs)
        return super().__new__(cls)

    def __init__(self, config: SensorConfig, dt_s: float, *, fusion_rate_hz: float = 10.0, gate_nis: float = 60.0,
                 max_rejections: int = 25,
                 initial_gyro_bias_rps: np.ndarray | None = None, initial_accel_bias_mps2: np.ndarray | None = None,
                 use_filterpy: bool = False):
        ek = _kernels()
        ref = _ReferenceEstimator(config, dt_s, fusion_rate_hz=fusion_rate_hz, gate_nis=gate_nis,
                                  max_rejections=max_rejections, initial_gyro_bias_rps=initial_gyro_bias_rps,
                                  initial_accel_bias_mps2=initial_accel_bias_mps2)
        self._ref: _ReferenceEstimator | None = ref  # runs the first frame, then hands its state over
        self.config, self.dt_s, self._setup = config, dt_s, ref._setup
        self.gate_nis, self.max_rejections, self._lag_steps = gate_nis, max_rejections, ref._lag_steps
        self.use_filterpy = False
        self._mag_hdg = ref._mag_hdg
        # the kernel's arrays (estimator_kernels.step): float state + constants + 1-sigma limits, int state + F's
        # block indices, (P, F, S), (Q, I, H of all groups)
        fs = self._fs = np.zeros(ek.NF + ek.NC + 3)
        self._is = np.zeros(ek.NI + 57, dtype=np.int64)
        self._is[ek.NI:] = ref._F_idx
        cs = fs[ek.NF:ek.NF + ek.NC]
        cs[ek.C_DT], cs[ek.C_AGAIN], cs[ek.C_YGAIN] = dt_s, ref._airspeed_gain, ref._ay_gain
        cs[ek.C_GATE], cs[ek.C_MAXREJ], cs[ek.C_FSTEPS] = gate_nis, max_rejections, ref._fusion_steps
        cs[ek.C_RBARO], cs[ek.C_RMAG], cs[ek.C_LAT] = ref._r_baro, ref._r_mag, config.gps_latency_s
        cs[ek.C_RGPS:ek.C_RGPS + 6] = ref._r_gps
        cs[ek.C_MAGN:ek.C_MAGN + 3] = ref._mag_nl
        fs[ek.NF + ek.NC:] = [lim for _, lim in self._SIGMA_MAX.values()]
        self._M = np.zeros((3, N_ERR, N_ERR))
        self._P, self._S = self._M[0], self._M[2]
        self._M[1] = ref._F
        self._K = np.zeros((3, N_ERR, N_ERR))
        self._K[0], self._K[1] = ref._Q, ref._I
        self._K[2, :10] = np.vstack([ref._H[g] for g in _BLOCK_NAMES])
        self._hist = np.zeros((ref._lag_steps + 1, 6))
        self._state = (fs, self._is, self._M, self._K, self._hist)
        self._load(ref)
        self.kf = _KernelErrorState(self)

    # -- state hand-over from the Python filter (after the first frame) ---------------------------------------------
    def _load(self, ref: _ReferenceEstimator) -> None:
        ek, fs, is_ = _EK, self._fs, self._is
        fs[ek.P_:ek.P_ + 3], fs[ek.V_:ek.V_ + 3], fs[ek.R_:ek.R_ + 9] = ref._p, ref._v, ref._R
        fs[ek.BG_:ek.BG_ + 3], fs[ek.BA_:ek.BA_ + 3], fs[ek.BB_] = ref._bg, ref._ba, ref.bb
        fs[ek.PG_:ek.PG_ + 3], fs[ek.PA_:ek.PA_ + 3] = ref._prev_gyro, ref._prev_accel
        fs[ek.FN_:ek.FN_ + 3], fs[ek.RS_:ek.RS_ + 9], fs[ek.MS_:ek.MS_ + 3] = ref._fn_sum, ref._R_sum, ref._mag_sum
        fs[ek.BS_], fs[ek.ASPD_], fs[ek.AY_], fs[ek.T_] = ref._baro_sum, ref._airspeed, ref._ay, ref._t
        fs[ek.BREF_] = math.nan if ref.baro_ref_m is None else ref.baro_ref_m
        for i, g in enumerate(_BLOCK_NAMES):
            fs[ek.NIS_ + i] = ref.last_nis.get(g, math.nan)
            is_[ek.REJ + i] = ref._rejections[g]
        is_[ek.STARTED], is_[ek.HDG_AL], is_[ek.GPS_AL] = ref._started, ref._heading_aligned, ref._gps_aligned
        is_[ek.NPRED], is_[ek.NINJ], is_[ek.SSF] = ref._n_pred, ref._n_inject, ref._steps_since_fusion
        is_[ek.MAGN], is_[ek.BARON], is_[ek.NFRAMES] = ref._mag_n_samples, ref._baro_n_samples, ref._n_frames
        self._hist[:] = 0.0
        for i, row in enumerate(ref._hist):
            self._hist[i] = row
        is_[ek.HCNT], is_[ek.HHEAD] = len(ref._hist), len(ref._hist) % len(self._hist)
        self._P[:] = ref.kf.P
        S = ref.kf.S
        self._S[:len(S), :len(S)] = S
        is_[ek.MS] = len(S)

    # -- public --------------------------------------------------------------
    def update(self, frame: SensorFrame) -> EstimateState:
        """Propagate with this frame's IMU sample, fuse whatever aiding it carries, return the estimate."""
        if self._ref is not None:
            ref, self._ref = self._ref, None
            try:
                return ref.update(frame)
            finally:
                self._load(ref)
        a = self.update_array(frame)
        speed = a[13]
        if speed != speed:  # no airspeed sample yet
            speed = math.hypot(a[3], a[4])
        return EstimateState(t_s=frame.t_s, p_ned_m=a[0:3], v_ned_mps=a[3:6], euler_rad=a[6:9], omega_b_rps=a[9:12],
                             phi_dot_rps=float(a[12]), airspeed_mps=float(speed), ay_mps2=float(a[14]))

    def update_array(self, frame: SensorFrame) -> np.ndarray:
        """:meth:`update` after the first frame (``_ref`` is None), without the :class:`EstimateState`: the kernel's
        array (p, v, euler, omega, phi_dot, filtered airspeed (NaN before the first sample), ay), which the flight
        computer's one-path tick hands to the controller's kernel (:meth:`TurnController.command_array`)."""
        mag, baro, aspd, gp, gv = (frame.mag_b_gauss, frame.baro_alt_m, frame.airspeed_mps, frame.gps_p_ned_m,
                                   frame.gps_v_ned_mps)
        has = 0
        if mag is None:
            mag = _Z3
        else:
            has = 1
        if baro is None:
            baro = 0.0
        else:
            has |= 2
        if aspd is None:
            aspd = 0.0
        else:
            has |= 4
        if gp is None:
            gp = _Z3
        else:
            has |= 8
        if gv is None:
            gv = _Z3
        else:
            has |= 16
        args = (*self._state, frame.t_s, frame.gyro_rps, frame.accel_mps2, mag, baro, aspd, gp, gv, has)
        code, a = _EK.update(*args, 0)
        while code:  # rare: an alignment or re-orthonormalisation in Python, or an error
            code, a = _EK.update(*args, self._handle(code, frame, mag))
        return a

    def _run_pass(self, packed: tuple) -> np.ndarray:
        """``packed`` (:func:`_pack` of some frames) through the filter, in one kernel call (a few more where
        Python aligns or re-orthonormalises); returns, per frame, R_nb (9, row-major), gyro bias (3), accel bias
        (3) and baro bias after it, shape (n, 16)."""
        frames = packed[-1]
        n = len(frames)
        rec = np.empty((n, 16))
        k = 0
        if self._ref is not None and n:
            ref, self._ref = self._ref, None
            f = frames[0]
            try:
                ref._advance(f, f.gyro_rps.tolist(), f.accel_mps2.tolist())
            finally:
                self._load(ref)
            rec[0] = ref._R + ref._bg + ref._ba + [ref.bb]
            k = 1
        args = (*self._state, *packed[:-1])
        phase = 0
        while k < n:
            code, k = _EK.run_pass(*args, k, phase, rec)
            if code:
                phase = self._handle(code, frames[k], frames[k].mag_b_gauss)
        return rec

    def _handle(self, code: int, frame: SensorFrame, mag: np.ndarray) -> int:
        """What the kernel stopped for: align the heading or re-orthonormalise (returns the phase to resume at),
        or raise the error."""
        ek, fs, is_ = _EK, self._fs, self._is
        if code == ek.ALIGN_HEADING:
            R = fs[ek.R_:ek.R_ + 9].reshape(3, 3)
            phi, theta, _ = R_nb_to_euler(R)
            m_h = euler_to_R_nb(np.array([phi, theta, 0.0])) @ mag
            psi = self._mag_hdg - math.atan2(m_h[1], m_h[0])
            fs[ek.R_:ek.R_ + 9] = euler_to_R_nb(np.array([phi, theta, psi])).ravel()
            self._P[DTH, DTH] = np.diag([math.radians(3.0) ** 2] * 2 + [math.radians(5.0) ** 2])
            is_[ek.HDG_AL] = 1
            return 1
        if code == ek.REORTHO:
            u, _, vt = np.linalg.svd(fs[ek.R_:ek.R_ + 9].reshape(3, 3))
            fs[ek.R_:ek.R_ + 9] = (u @ vt).ravel()
            return 2
        t = fs[ek.T_]
        if code == ek.NON_FINITE:
            _ReferenceEstimator._raise_non_finite(self, frame)
        if code == ek.REJECTED:
            g = _BLOCK_NAMES[is_[ek.ERRI]]
            raise EstimatorDiverged(f"estimator: {is_[ek.REJ + is_[ek.ERRI]]} consecutive {g} updates rejected "
                                    f"(normalised innovation {fs[ek.ERR_]:.3g}) at t={t:.3f} s")
        if code == ek.COV_BAD:
            raise EstimatorDiverged(f"estimator: covariance is not finite/positive at t={t:.3f} s")
        if code == ek.SIGMA:
            name, (_, limit) = list(self._SIGMA_MAX.items())[is_[ek.ERRI]]
            raise EstimatorDiverged(f"estimator: {name} 1-sigma {fs[ek.ERR_]:.3g} exceeds {limit:.3g} at t={t:.3f} s")
        if code == ek.STATE_BAD:
            raise EstimatorDiverged(f"estimator: non-finite state at t={t:.3f} s")
        raise AssertionError(f"estimator kernel: unknown code {code}")

    def is_fresh_pass_over(self, n_frames: int, config: SensorConfig, dt_s: float) -> bool:
        """As :meth:`_ReferenceEstimator.is_fresh_pass_over`."""
        return (self._setup == _DEFAULT_SETUP and self.config is config and self.dt_s == dt_s
                and self._n_frames == n_frames)

    @property
    def _n_frames(self) -> int:
        return self._ref._n_frames if self._ref is not None else int(self._is[_EK.NFRAMES])

    def _vec(self, start: int, n: int) -> np.ndarray:
        return self._fs[start:start + n].copy()

    @property
    def p(self) -> np.ndarray:
        """Nominal position [m, NED]."""
        return self._ref.p if self._ref is not None else self._vec(_EK.P_, 3)

    @property
    def v(self) -> np.ndarray:
        """Nominal velocity [m/s, NED]."""
        return self._ref.v if self._ref is not None else self._vec(_EK.V_, 3)

    @property
    def R_nb(self) -> np.ndarray:
        """Nominal attitude, body (FRD) to NED, (3, 3)."""
        return self._ref.R_nb if self._ref is not None else self._vec(_EK.R_, 9).reshape(3, 3)

    @property
    def bg(self) -> np.ndarray:
        """Gyro bias estimate [rad/s, body]."""
        return self._ref.bg if self._ref is not None else self._vec(_EK.BG_, 3)

    @property
    def ba(self) -> np.ndarray:
        """Accelerometer bias estimate [m/s^2, body]."""
        return self._ref.ba if self._ref is not None else self._vec(_EK.BA_, 3)

    @property
    def bb(self) -> float:
        """Baro bias estimate [m]."""
        return self._ref.bb if self._ref is not None else float(self._fs[_EK.BB_])

    @property
    def baro_ref_m(self) -> float | None:
        """The baro reading's reference (taken at the first baro sample after the first fix), or None."""
        if self._ref is not None:
            return self._ref.baro_ref_m
        v = float(self._fs[_EK.BREF_])
        return None if math.isnan(v) else v

    @property
    def last_nis(self) -> dict[str, float]:
        """The last normalised innovation squared of each measurement group."""
        if self._ref is not None:
            return dict(self._ref.last_nis)
        nis = self._fs[_EK.NIS_:_EK.NIS_ + 3].tolist()
        return {g: v for g, v in zip(_BLOCK_NAMES, nis) if not math.isnan(v)}

    @property
    def _rejections(self) -> dict[str, int]:
        if self._ref is not None:
            return dict(self._ref._rejections)
        return dict(zip(_BLOCK_NAMES, self._is[_EK.REJ:_EK.REJ + 3].tolist()))

    @property
    def sigmas(self) -> dict[str, np.ndarray]:
        """1-sigma of the error state, by block (m, m/s, rad, rad/s, m/s^2, m)."""
        return _ReferenceEstimator.sigmas.fget(self)


def _pack(frames: list[SensorFrame]) -> tuple:
    """Frames as the arrays :func:`.estimator_kernels.run_pass` takes (absent readings as zeros, flagged in
    ``has``), and the frames."""
    n = len(frames)
    t = np.array([f.t_s for f in frames], dtype=float)
    gyro = np.array([f.gyro_rps for f in frames], dtype=float).reshape(n, 3)
    accel = np.array([f.accel_mps2 for f in frames], dtype=float).reshape(n, 3)
    mag = np.array([_Z3 if f.mag_b_gauss is None else f.mag_b_gauss for f in frames], dtype=float).reshape(n, 3)
    baro = np.array([0.0 if f.baro_alt_m is None else f.baro_alt_m for f in frames], dtype=float)
    aspd = np.array([0.0 if f.airspeed_mps is None else f.airspeed_mps for f in frames], dtype=float)
    gp = np.array([_Z3 if f.gps_p_ned_m is None else f.gps_p_ned_m for f in frames], dtype=float).reshape(n, 3)
    gv = np.array([_Z3 if f.gps_v_ned_mps is None else f.gps_v_ned_mps for f in frames], dtype=float).reshape(n, 3)
    has = np.array([(f.mag_b_gauss is not None) | (f.baro_alt_m is not None) << 1 | (f.airspeed_mps is not None) << 2
                    | (f.gps_p_ned_m is not None) << 3 | (f.gps_v_ned_mps is not None) << 4 for f in frames],
                   dtype=np.int64)
    return t, gyro, accel, mag, baro, aspd, gp, gv, has, frames


def warm_up_kernels() -> None:
    """Load the compiled filter and smoother kernels in this process, by running them on a few synthetic frames:
    what a pool worker's warm-up calls, so that its first run costs what every later one does (~0.5 s to import
    numba and load the cached machine code, ~120 MB of memory, measured). The first time on a machine a child
    process compiles them (:func:`_kernels`; ~70 s of CPU)."""
    from .sensors import load_sensor_config
    from .smoother import reconstruct

    cfg = load_sensor_config()
    dt = 0.02
    frames = [SensorFrame(k * dt, np.zeros(3), np.array([0.0, 0.0, -G_MPS2]),
                          cfg.mag_field_ned.copy() if k % 2 == 0 else None, 0.0 if k % 5 == 0 else None,
                          30.0 if k % 5 == 0 else None, np.array([30.0 * k * dt, 0.0, 0.0]) if k % 10 == 5 else None,
                          np.array([30.0, 0.0, 0.0]) if k % 10 == 5 else None) for k in range(40)]
    est = OnlineEstimator(cfg, dt)
    for f in frames:
        est.update(f)
    reconstruct(frames, cfg, dt, roll_jerk_dps3=None, online=est)

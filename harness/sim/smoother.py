"""Offline reconstruction of a flown trajectory: the online filter run over the logged frames, then RTS smoothing.

(Moved from ``harness/estimator.py``; the method is described in that module's
docstring, "Offline".) filterpy stays imported by :mod:`harness.sim.estimator`
alone; the smoother's process noise is :func:`white_jerk_q` (equal to filterpy's
``Q_discrete_white_noise(dim=3)``, tested).
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from planner.types import Trajectory
from planner.units import G_MPS2

from .estimator import OnlineEstimator, _pack
from .sensors import G_NED_MPS2, SensorConfig, euler_rates
from .types import SensorFrame


def white_jerk_q(dt_s: float, var: float) -> np.ndarray:
    """Process noise (3, 3) of a (value, rate, acceleration) state driven by white jerk of variance ``var``,
    in the discrete white-noise form: ``Gamma Gamma^T var`` with ``Gamma = (dt^2/2, dt, 1)``."""
    d2 = dt_s**2
    return np.array([[dt_s**4 / 4, dt_s**3 / 2, d2 / 2], [dt_s**3 / 2, d2, dt_s], [d2 / 2, dt_s, 1.0]]) * var


def smooth_channels(dt_s: float, jerk_sigma: np.ndarray, z: np.ndarray, r: np.ndarray, *,
                    loglik_from: int | None = None, loglik_channels: Sequence[int] | None = None,
                    rts_channels: Sequence[int] | Callable[[np.ndarray | None], Sequence[int]] | None = None
                    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """RTS-smoothed (value, rate, acceleration) of ``c`` independent channels, shape (n, c, 3).

    Model per channel: piecewise-constant white jerk (:func:`white_jerk_q`, filterpy's
    ``Q_discrete_white_noise(dim=3, var=jerk_sigma**2)``), ``jerk_sigma`` = 1-sigma
    change of acceleration per step. Measurements are direct readings of state
    components: ``z[k, j, i]`` of component i of channel j at step k, variance
    ``r[k, j, i]`` (``inf`` = not measured).

    How (filterpy's ``KalmanFilter`` + ``rts_smoother`` per channel cost ~0.1 s
    per channel per 35 s run in Python calls): the covariances do not depend on
    the data, so they are computed once per distinct (``jerk_sigma``, ``r``) pair
    (the reconstruction's north and east channels share theirs), with the update
    in information form ``P+ = (P^-1 + W)^-1`` (W = diag(1/r), 0 where unmeasured;
    equal to the stacked update with a diagonal R); the state recursion is
    ``x_k = Pf_k (Pp_k^-1 F x_{k-1} + Wz_k)`` forward and RTS backward. Both run as
    compiled kernels over the whole arrays (:mod:`.smoother_kernels`: two calls a
    run, the per-step numpy calls of the earlier batched version cost ~37 ms a
    37 s run at 50 Hz). The smoothed covariances are not computed (nothing reads
    them). Against the plain products (``F P F^T + Q``, ``x + K y``) the sums are
    associated differently: the results agree to ~1e-13 relative (tested against
    filterpy's filter and smoother). Each channel is computed alone: its numbers
    do not depend on the other channels of the call.

    Parameters
    ----------
    dt_s : float
        Step [s].
    jerk_sigma : array (c,)
    z, r : arrays (n, c, 3)
    loglik_from : int, optional
        Also return each channel's log-likelihood of its innovations from this
        step on, shape (c,): ``-1/2 sum (log det S + y' S^-1 y)`` with
        ``S = H Pp H' + R``, by Woodbury and the determinant lemma from the
        information form (no per-step loop).
    loglik_channels : sequence of int, optional
        Only these channels' log-likelihoods (the others are NaN); default all.
    rts_channels : sequence of int, or a function of the log-likelihoods (c,) (None without
        ``loglik_from``) that returns one, optional
        Smooth only these channels backward (the others cost their forward filter
        only) and return them alone, shape (n, len(rts_channels), 3), in that order; default all.
        A channel's numbers are the all-channel call's, bit for bit (tested).
    """
    from . import smoother_kernels as sk  # numba: imported where a run is evaluated, not at CLI start-up

    n, c, _ = z.shape
    F = np.array([[1.0, dt_s, 0.5 * dt_s * dt_s], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]])
    seen = np.isfinite(r)
    w = np.where(seen, 1.0 / np.where(seen, r, 1.0), 0.0)  # information of each reading
    Wz = w * np.where(seen, z, 0.0)
    # one covariance recursion per distinct (jerk, r) channel: cov[j] is channel j's
    first_of: dict[tuple[float, bytes], int] = {}
    cov = np.array([first_of.setdefault((float(jerk_sigma[j]), r[:, j].tobytes()), len(first_of)) for j in range(c)])
    uniq = np.array([next(j for j in range(c) if cov[j] == u) for u in range(len(first_of))])
    Q = np.stack([white_jerk_q(dt_s, float(jerk_sigma[j]) ** 2) for j in uniq])
    x = np.zeros((c, 3))
    for j in range(c):  # start at the first reading of each component
        for i in range(3):
            k = np.flatnonzero(seen[:, j, i])
            if k.size:
                x[j, i] = z[k[0], j, i]
    ll_chan = np.zeros(c, dtype=bool)
    if loglik_from is not None:
        ll_chan[np.arange(c) if loglik_channels is None else np.asarray(loglik_channels, dtype=int)] = True
    Pf, Ppi, xf, ll = sk.forward(F, Q, w, Wz, np.diag([1e4, 1e2, 1e2]), x, cov, uniq,
                                 -1 if loglik_from is None else int(loglik_from), ll_chan,
                                 np.ascontiguousarray(z, dtype=float), seen, np.ascontiguousarray(r, dtype=float))
    if loglik_from is None:
        ll = None
    out = rts_channels(ll) if callable(rts_channels) else rts_channels
    oc = np.arange(c) if out is None else np.asarray(out, dtype=np.int64)
    xs = sk.backward(F, Pf, Ppi, xf, cov, oc)
    return xs if ll is None else (xs, ll)


ROLL_JERK_GRID_DPS3 = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
"""Candidates for the roll smoother's process noise when it is chosen from the data (``roll_jerk_dps3=None``)."""


def reconstruct(frames: list[SensorFrame], config: SensorConfig, dt_s: float | None = None, *,
                roll_jerk_dps3: float | None = None, heading_jerk_dps3: float = 1.0, position_jerk_mps3: float = 0.5,
                passes: int = 2, online: OnlineEstimator | None = None) -> Trajectory:
    """The flown trajectory reconstructed from logged sensor frames (what a flight test would have).

    ``passes`` causal passes of :class:`OnlineEstimator` (each after the first
    starts from the biases the previous one ended with), then RTS smoothing of
    roll (estimated bank + gyro Euler roll rate), heading (estimated heading +
    gyro Euler yaw rate) and each NED position axis (GNSS position and velocity
    at their time of validity, INS acceleration, baro for height).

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
        ``roll_jerk_dps3=None`` (default) picks it from :data:`ROLL_JERK_GRID_DPS3`
        by maximum likelihood of the roll channel's innovations after the first
        2 s (all candidates in the same batched smoother run). On JSBSim runs
        calm air chose 2, twice the sensor noise 4, light turbulence 16. No
        fixed value serves all three: 0.5 (the old default) under-reads
        ``upsilon`` by 9% in light turbulence, 8 over-reads calm turns by ~2%.
    passes : int
        Causal filter passes (1 or more). Each pass costs ~5-10 ms CPU per 37 s
        at 50 Hz; with one, the bank of the first half of the run is worse
        (0.15-0.3 deg RMS instead of 0.05-0.2: the biases become observable
        only in the turn).
    online : OnlineEstimator, optional
        The filter the flight computer flew on, if it ran over exactly these
        ``frames`` as the first pass would
        (:meth:`OnlineEstimator.is_fresh_pass_over`): its end state *is* the
        first pass, so that pass is not run again (same result, bit for bit).
        Ignored otherwise, and when ``passes`` is 1.

    Returns
    -------
    planner.Trajectory
        t [s], x, y, z [m NED], psi [rad, unwrapped], phi [rad], phi_dot
        [rad/s, Euler roll rate], v [m/s, horizontal speed]; ``meta`` records
        the process noise used (and ``roll_jerk_loglik``, by candidate, when chosen).
    """
    n = len(frames)
    if n < 10:
        raise ValueError(f"reconstruct: need at least 10 frames, got {n}")
    if passes < 1:
        raise ValueError(f"reconstruct: passes must be >= 1, got {passes}")
    t = np.array([f.t_s for f in frames])
    if dt_s is None:
        dt_s = float(np.median(np.diff(t)))
    bg = ba = None
    pre_passes = passes - 1
    if pre_passes and online is not None and online.is_fresh_pass_over(n, config, dt_s):
        bg, ba = online.bg, online.ba
        pre_passes -= 1
    packed = _pack(frames)  # the frames as arrays, for the compiled passes (one kernel call each)
    for _ in range(pre_passes):
        first = OnlineEstimator(config, dt_s, initial_gyro_bias_rps=bg, initial_accel_bias_mps2=ba)
        first._run_pass(packed)
        bg, ba = first.bg, first.ba
    est = OnlineEstimator(config, dt_s, initial_gyro_bias_rps=bg, initial_accel_bias_mps2=ba)
    h = est._run_pass(packed)  # per step: R_nb (9, row-major), gyro bias (3), accel bias (3), baro bias
    R_nb = h[:, 0:9].reshape(n, 3, 3)
    euler = np.stack([np.arctan2(R_nb[:, 2, 1], R_nb[:, 2, 2]), -np.arcsin(np.clip(R_nb[:, 2, 0], -1.0, 1.0)),
                      np.arctan2(R_nb[:, 1, 0], R_nb[:, 0, 0])], axis=1)
    omega = packed[1] - h[:, 9:12]
    baro_bias = h[:, 15]
    accel = packed[2]
    a_ned = np.einsum("kij,kj->ki", R_nb, accel - h[:, 12:15]) + G_NED_MPS2
    rates = euler_rates(euler, omega)
    roll_grid = ROLL_JERK_GRID_DPS3 if roll_jerk_dps3 is None else (roll_jerk_dps3,)
    nr = len(roll_grid)
    HEAD, PN = nr, nr + 1  # channels: roll candidates, heading, position north, east, down
    z = np.zeros((n, nr + 4, 3))
    r = np.full((n, nr + 4, 3), np.inf)
    r_gyro = math.radians(max(config.gyro_noise_dps, 0.01)) ** 2
    r_att = math.radians(0.5) ** 2  # the causal attitude is used only as a slow reference
    z[:, :nr, 0], z[:, :nr, 1] = euler[:, 0:1], rates[:, 0:1]
    r[:, :nr, 0], r[:, :nr, 1] = r_att, r_gyro
    z[:, HEAD, 0], z[:, HEAD, 1], r[:, HEAD, 0], r[:, HEAD, 1] = np.unwrap(euler[:, 2]), rates[:, 2], r_att, r_gyro
    z[:, PN:, 2] = a_ned
    r[:, PN:, 2] = max(config.accel_noise_mps2, 0.01) ** 2 + (G_MPS2 * math.radians(0.1)) ** 2
    lag = est._lag_steps
    pos_var = np.maximum([config.gps_pos_sigma_m**2, config.gps_pos_sigma_m**2, config.gps_alt_sigma_m**2], 0.01)
    r_vel = max(config.gps_vel_sigma_mps, 0.01) ** 2
    has = packed[8]  # which readings each frame has (bits: mag 1, baro 2, airspeed 4, GNSS position 8, velocity 16)
    gk = np.flatnonzero((has & 24) == 24)
    gk = gk[gk >= lag]
    if gk.size:  # each fix at its time of validity
        z[gk - lag, PN:, 0] = packed[6][gk]
        r[gk - lag, PN:, 0] = pos_var
        z[gk - lag, PN:, 1] = packed[7][gk]
        r[gk - lag, PN:, 1] = r_vel
    bk = np.flatnonzero(has & 2)
    if est.baro_ref_m is not None and bk.size:  # baro height: fused with a GNSS height of the same step (information sum)
        r_baro = max(config.baro_sigma_m, 0.05) ** 2
        D = PN + 2
        zb = -(packed[4][bk] - est.baro_ref_m - baro_bias[bk])
        r0, z0 = r[bk, D, 0], z[bk, D, 0]
        alone = np.isinf(r0)
        r0 = np.where(alone, 1.0, r0)
        rr = 1.0 / (1.0 / r0 + 1.0 / r_baro)
        z[bk, D, 0] = np.where(alone, zb, rr * (z0 / r0 + zb / r_baro))
        r[bk, D, 0] = np.where(alone, r_baro, rr)
    jerk = np.array([math.radians(j) for j in roll_grid] + [math.radians(heading_jerk_dps3)] + [position_jerk_mps3] * 3)
    meta = {"source": "rts_smoother", "heading_jerk_dps3": heading_jerk_dps3, "position_jerk_mps3": position_jerk_mps3,
            "passes": passes}
    def smoothed(ll: np.ndarray | None) -> list[int]:  # the best roll candidate, heading, position
        return [0 if ll is None else int(np.argmax(ll[:nr])), HEAD, PN, PN + 1, PN + 2]

    if nr > 1:
        xs, ll = smooth_channels(dt_s, jerk, z, r, loglik_from=min(int(round(2.0 / dt_s)), n // 2),
                                 loglik_channels=range(nr), rts_channels=smoothed)
        best = smoothed(ll)[0]
        meta["roll_jerk_loglik"] = {g: float(v) for g, v in zip(roll_grid, ll[:nr])}
    else:
        xs, best = smooth_channels(dt_s, jerk, z, r, rts_channels=smoothed), 0
    meta["roll_jerk_dps3"] = roll_grid[best]
    roll, head, pn, pe, pd = (xs[:, i] for i in range(5))
    return Trajectory(t, pn[:, 0], pe[:, 0], pd[:, 0], head[:, 0], roll[:, 0], roll[:, 1], np.hypot(pn[:, 1], pe[:, 1]),
                      meta=meta)

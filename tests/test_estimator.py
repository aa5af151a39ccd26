"""Online INS/GNSS filter and offline RTS reconstruction: a synthetic coordinated turn (known truth), the
batched smoother against filterpy's own KalmanFilter + rts_smoother, and (slow) one JSBSim closed-loop run."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from harness.sim.estimator import EstimatorDiverged, OnlineEstimator, warm_up_kernels
from harness.sim.smoother import ROLL_JERK_GRID_DPS3, reconstruct, smooth_channels
from harness.sim.sensors import SensorModel, load_sensor_config, synthetic_turn_truth, trajectory_from_truth
from harness.sim.types import ExitStatus, SimulationDiverged
from planner import TurnPlanner, TurnRequest, Weights, load_envelope

DT = 0.02
SETTLE = 100  # first 2 s excluded from RMS: alignment transient


def _rms_deg(a):
    return math.degrees(float(np.sqrt(np.mean(np.asarray(a)[SETTLE:] ** 2))))


@pytest.fixture(scope="module")
def run():
    plan = TurnPlanner(load_envelope("ah1s"), 100).plan(TurnRequest(airspeed_kt=70, heading_change_deg=90),
                                                       Weights(970, 30)).trajectory
    truth = synthetic_turn_truth(plan, DT)
    config = load_sensor_config()
    model = SensorModel(config, np.random.default_rng(20240611), 1 / DT)
    frames = [model.sample(s) for s in truth]
    warm_up_kernels()  # what a pool worker's warm-up does: the compiled kernels loaded (or compiled) before timing
    est = OnlineEstimator(config, DT)
    t0 = time.process_time()
    estimates = [est.update(f) for f in frames]
    us_per_step = (time.process_time() - t0) / len(frames) * 1e6
    t0 = time.process_time()
    rec = reconstruct(frames, config)
    rec_s = time.process_time() - t0
    return {"truth": truth, "flown": trajectory_from_truth(truth), "config": config, "frames": frames,
            "est": estimates, "filter": est, "us_per_step": us_per_step, "rec": rec, "rec_s": rec_s}


def test_online_accuracy(run):
    e = np.array([x.euler_rad for x in run["est"]])
    et = np.array([x.euler_rad for x in run["truth"]])
    flown = run["flown"]
    phi_dot = np.array([x.phi_dot_rps for x in run["est"]])
    assert _rms_deg(phi_dot - flown.phi_dot) <= 0.3
    assert _rms_deg(e[:, 0] - et[:, 0]) <= 0.3
    assert _rms_deg(e[:, 1] - et[:, 1]) <= 0.3
    assert _rms_deg(np.angle(np.exp(1j * (e[:, 2] - et[:, 2])))) <= 0.6
    p = np.array([x.p_ned_m for x in run["est"]]) - np.array([x.p_ned_m for x in run["truth"]])
    v = np.array([x.v_ned_mps for x in run["est"]]) - np.array([x.v_ned_mps for x in run["truth"]])
    assert np.sqrt(np.mean(p[SETTLE:] ** 2)) < 1.0
    assert np.sqrt(np.mean(v[SETTLE:] ** 2)) < 0.1
    airspeed = np.array([x.airspeed_mps for x in run["est"]])
    assert np.sqrt(np.mean((airspeed - flown.v)[SETTLE:] ** 2)) < 0.4
    ay = np.array([x.ay_mps2 for x in run["est"]])
    assert np.max(np.abs(ay[SETTLE:])) < 0.1  # coordinated: the ball stays centred


def test_online_cost_is_within_the_loop_budget(run):
    # budget ~60-80 us per 50 Hz step (50x real time with JSBSim and MAVLink); measured 30-35 us here
    # (55-80 us on a loaded 2-core machine), the previous filter 75-130 us
    assert run["us_per_step"] < 150, f"{run['us_per_step']:.0f} us/step"


def test_reconstruction_cost(run):
    # ~1600 frames; measured 0.2-0.3 s (two filter passes + 10 smoothed channels), previously 0.8-1.3 s
    assert run["rec_s"] < 0.8, f"reconstruct took {run['rec_s']:.2f} s"


def test_same_frames_give_identical_estimates(run):
    est = OnlineEstimator(run["config"], DT)
    again = [est.update(f) for f in run["frames"][:400]]
    assert all(np.array_equal(a.euler_rad, b.euler_rad) and np.array_equal(a.p_ned_m, b.p_ned_m)
               for a, b in zip(again, run["est"][:400]))


def test_reconstruction_is_smooth_and_recovers_upsilon(run):
    rec = run["rec"]
    flown = run["flown"]
    online_phi_dot = np.array([x.phi_dot_rps for x in run["est"]])
    offline_rms = _rms_deg(rec.phi_dot - flown.phi_dot)
    assert offline_rms <= 0.1
    assert offline_rms < 0.5 * _rms_deg(online_phi_dot - flown.phi_dot)
    assert _rms_deg(rec.phi - flown.phi) < 0.2
    assert _rms_deg(rec.psi - flown.psi) < 0.5
    for ax in ("x", "y", "z"):
        assert np.sqrt(np.mean((getattr(rec, ax) - getattr(flown, ax))[SETTLE:] ** 2)) < 0.7, ax
    assert rec.upsilon == pytest.approx(flown.upsilon, rel=0.02)
    assert np.allclose(rec.t, flown.t)
    # noise-free synthetic roll: the likelihood picks the smoothest candidates, not the rough end of the grid
    assert rec.meta["roll_jerk_dps3"] in ROLL_JERK_GRID_DPS3[:3]
    assert set(rec.meta["roll_jerk_loglik"]) == set(ROLL_JERK_GRID_DPS3)


def test_fixed_roll_jerk_and_one_pass(run):
    rec = reconstruct(run["frames"], run["config"], roll_jerk_dps3=2.0, passes=1)
    assert rec.meta["roll_jerk_dps3"] == 2.0 and "roll_jerk_loglik" not in rec.meta
    assert _rms_deg(rec.phi_dot - run["flown"].phi_dot) <= 0.15
    with pytest.raises(ValueError, match="reconstruct: passes must be >= 1, got 0"):
        reconstruct(run["frames"], run["config"], passes=0)
    with pytest.raises(ValueError, match="reconstruct: need at least 10 frames, got 5"):
        reconstruct(run["frames"][:5], run["config"])


_TRAJ_KEYS = ("t", "x", "y", "z", "psi", "phi", "phi_dot", "v")


def _same_trajectory(a, b) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in _TRAJ_KEYS) and a.meta == b.meta


def test_online_filter_replaces_the_first_offline_pass_bit_for_bit(run, monkeypatch):
    frames, config, est = run["frames"], run["config"], run["filter"]
    assert est.is_fresh_pass_over(len(frames), config, DT)
    full = reconstruct(frames, config, DT)
    calls = []
    run_pass = OnlineEstimator._run_pass
    monkeypatch.setattr(OnlineEstimator, "_run_pass", lambda self, packed: (calls.append(len(packed[0])),
                                                                            run_pass(self, packed))[1])
    reused = reconstruct(frames, config, DT, online=est)
    assert calls == [len(frames)]  # one causal pass over the frames instead of two
    assert _same_trajectory(full, reused)
    calls.clear()
    three = reconstruct(frames, config, DT, passes=3, online=est)
    assert calls == [len(frames)] * 2
    monkeypatch.undo()
    assert _same_trajectory(three, reconstruct(frames, config, DT, passes=3))


def test_a_filter_that_did_not_run_as_the_first_pass_is_not_taken(run):
    frames, config = run["frames"], run["config"]
    n = len(frames)
    short = OnlineEstimator(config, DT)
    for f in frames[:-1]:
        short.update(f)
    other = OnlineEstimator(config, DT, gate_nis=30.0)
    for f in frames:
        other.update(f)
    assert not short.is_fresh_pass_over(n, config, DT)
    assert not other.is_fresh_pass_over(n, config, DT)
    assert not run["filter"].is_fresh_pass_over(n, dataclasses.replace(config), DT)  # equal, not the same object
    assert not run["filter"].is_fresh_pass_over(n, config, DT * 2)
    biased = OnlineEstimator(config, DT, initial_gyro_bias_rps=np.zeros(3))
    for f in frames:
        biased.update(f)
    assert not biased.is_fresh_pass_over(n, config, DT)
    full = reconstruct(frames, config, DT)
    assert _same_trajectory(full, reconstruct(frames, config, DT, online=other))
    assert _same_trajectory(full, reconstruct(frames, config, DT, online=short))


def test_filter_step_equals_filterpys_own_predict_and_update(run):
    """The fixed-size predict/update against filterpy's KalmanFilter.predict/update on the same recorded frames:
    every estimate, the covariance and the innovation covariance bit for bit."""
    frames, config = run["frames"], run["config"]
    ours, ref = OnlineEstimator(config, DT), OnlineEstimator(config, DT, use_filterpy=True)
    assert isinstance(ref.kf, KalmanFilter) and not isinstance(ours.kf, KalmanFilter)
    for f in frames:
        a, b = ours.update(f), ref.update(f)
        assert (np.array_equal(a.p_ned_m, b.p_ned_m) and np.array_equal(a.v_ned_mps, b.v_ned_mps)
                and np.array_equal(a.euler_rad, b.euler_rad) and np.array_equal(a.omega_b_rps, b.omega_b_rps)
                and a.phi_dot_rps == b.phi_dot_rps), f.t_s
    assert np.array_equal(ours.kf.P, ref.kf.P) and np.array_equal(ours.kf.S, ref.kf.S)
    assert ours.last_nis == ref.last_nis
    assert np.array_equal(ours.bg, ref.bg) and np.array_equal(ours.ba, ref.ba) and ours.bb == ref.bb
    # and the gate's redo path (a rejected group): one bad GNSS fix, same answer both ways
    bad = dataclasses.replace(frames[600], gps_p_ned_m=frames[600].gps_p_ned_m + 500.0) \
        if frames[600].gps_p_ned_m is not None else None
    if bad is None:
        k = next(i for i in range(600, 700) if frames[i].gps_p_ned_m is not None)
        bad = dataclasses.replace(frames[k], gps_p_ned_m=frames[k].gps_p_ned_m + 500.0)
    a, b = ours.update(dataclasses.replace(bad, t_s=frames[-1].t_s + DT)), ref.update(
        dataclasses.replace(bad, t_s=frames[-1].t_s + DT))
    assert ours._rejections["gps"] == ref._rejections["gps"] == 1  # the redo path ran
    assert np.array_equal(a.p_ned_m, b.p_ned_m) and np.array_equal(ours.kf.P, ref.kf.P)


def test_smoother_process_noise_is_filterpys():
    from harness.sim.smoother import white_jerk_q

    for dt, var in ((0.02, 1.0), (0.01, math.radians(4.0) ** 2), (1.0 / 3.0, 0.25), (0.05, 7.3)):
        assert np.array_equal(white_jerk_q(dt, var), Q_discrete_white_noise(dim=3, dt=dt, var=var))


def test_a_run_does_not_import_filterpy():
    """filterpy's package import (all of filterpy, scipy.stats, scipy.ndimage, ...) is start-up time a run does
    not need: only the reference mode (``use_filterpy=True``) imports it."""
    import subprocess
    import sys

    code = ("import sys; from harness.sim.flight import run_flight, warm_up; warm_up(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'filterpy'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout


def test_smoother_kernels_3x3_inverse_is_numpys_to_round_off():
    from harness.sim.smoother_kernels import _inv3

    rng = np.random.default_rng(3)
    a = rng.standard_normal((50, 3, 3))
    for m in a @ a.transpose(0, 2, 1) + 0.1 * np.eye(3):
        out = np.empty((3, 3))
        det = _inv3(m, out)
        ref = np.linalg.inv(m)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        assert det == pytest.approx(np.linalg.det(m), rel=1e-12)


def test_kernels_are_loaded_from_the_disk_cache_in_a_new_process():
    """The compiled filter and smoother are numba's on-disk cache: after a first process (which compiles them if
    no cache is there), a second process's warm-up loads all four entry kernels and compiles none."""
    import subprocess
    import sys

    code = ("from harness.sim.estimator import warm_up_kernels; warm_up_kernels()\n"
            "from harness.sim import estimator_kernels as ek, smoother_kernels as sk\n"
            "ks = (ek.update, ek.run_pass, sk.forward, sk.backward)\n"
            "print(sum(sum(k.stats.cache_misses.values()) for k in ks), sum(sum(k.stats.cache_hits.values()) for k in ks))")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600) for _ in range(2)]
    assert all(o.returncode == 0 for o in runs), [o.stderr for o in runs]
    assert runs[1].stdout.split() == ["0", "4"], runs[1].stdout  # no compile: every kernel from the cache


def _filterpy_reference(dt, jerk, z, r, loglik_from):
    """One channel with filterpy's KalmanFilter, rts_smoother and log_likelihood (the slow, obvious way)."""
    kf = KalmanFilter(dim_x=3, dim_z=1)
    kf.F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    kf.Q = Q_discrete_white_noise(dim=3, dt=dt, var=jerk**2)
    first = [z[np.isfinite(r[:, i]), i] for i in range(3)]
    kf.x = np.array([[f[0] if f.size else 0.0] for f in first])
    kf.P = np.diag([1e4, 1e2, 1e2])
    xs, Ps, ll = [], [], 0.0
    for k in range(len(z)):
        if k:
            kf.predict()
        m = np.flatnonzero(np.isfinite(r[k]))
        if m.size:
            kf.update(z[k, m].reshape(-1, 1), R=np.diag(r[k, m]), H=np.eye(3)[m])
            if k >= loglik_from:  # filterpy's includes the 2 pi term; smooth_channels' leaves it out
                ll += kf.log_likelihood + 0.5 * m.size * math.log(2.0 * math.pi)
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
    return kf.rts_smoother(np.array(xs), np.array(Ps))[0][:, :, 0], ll


def test_batched_smoother_equals_filterpy_rts():
    rng = np.random.default_rng(7)
    n, dt = 300, 0.02
    jerk = np.array([0.05, 0.5, 2.0])
    z = rng.normal(size=(n, 3, 3)) + np.cumsum(rng.normal(size=(n, 3, 1)), axis=0)
    r = np.full((n, 3, 3), np.inf)
    r[:, 0, :2] = [0.1, 0.01]  # every step: value and rate (the roll channel's pattern)
    r[:, 1:, 2] = 0.05  # every step: acceleration; every 5th: value and rate (the position channels')
    r[::5, 1:, 0], r[::5, 1:, 1] = 2.0, 0.02
    r[100:130, 2, :] = np.inf  # a gap with no readings at all
    xs, ll = smooth_channels(dt, jerk, z, r, loglik_from=50)
    for j in range(3):
        ref, ref_ll = _filterpy_reference(dt, jerk[j], z[:, j], r[:, j], 50)
        np.testing.assert_allclose(xs[:, j], ref, rtol=1e-7, atol=1e-7 * np.abs(ref).max())
        assert ll[j] == pytest.approx(ref_ll, rel=1e-9)


@pytest.mark.parametrize("r_accel, jerk", [(0.05, 0.5), (1e-4, 0.5), (1e-8, 5.0)])
def test_smoother_matches_filterpy_closely_also_with_very_informative_readings(r_accel, jerk):
    """The batched smoother against filterpy's filter and RTS smoother to 1e-12, states and log-likelihoods, also
    where the readings are far more informative than the process noise (an information-form prediction was
    tried and lost 1.4e-9 of the log-likelihood there; the log-likelihood's Woodbury form cancels large terms)."""
    rng = np.random.default_rng(3)
    n, dt = 600, 0.01
    jerks = np.array([jerk, 0.1 * jerk])
    z = rng.normal(size=(n, 2, 3)) * 0.01 + np.cumsum(np.cumsum(rng.normal(size=(n, 2, 1)), axis=0), axis=0) * 1e-3
    r = np.full((n, 2, 3), np.inf)
    r[:, :, 2] = r_accel
    r[::10, :, 0], r[::10, :, 1] = 1.0, 0.01
    xs, ll = smooth_channels(dt, jerks, z, r, loglik_from=50)
    for j in range(2):
        ref, ref_ll = _filterpy_reference(dt, jerks[j], z[:, j], r[:, j], 50)
        for i in range(3):
            np.testing.assert_allclose(xs[:, j, i], ref[:, i], rtol=0, atol=1e-12 * np.abs(ref[:, i]).max())
        assert ll[j] == pytest.approx(ref_ll, rel=1e-12)


def test_smoother_shares_equal_channels_and_smooths_only_what_is_asked_bit_for_bit():
    """Channels with the same jerk and readings share one covariance recursion (each still equals the channel
    smoothed alone, to the last bits that numpy's batched products may round differently); ``loglik_channels``
    and ``rts_channels`` leave the others out, and what they return is the full call's, bit for bit."""
    rng = np.random.default_rng(11)
    n, dt = 400, 0.02
    jerk = np.array([0.05, 0.5, 0.5, 0.5, 2.0])
    z = rng.normal(size=(n, 5, 3)) + np.cumsum(rng.normal(size=(n, 5, 1)), axis=0)
    z[:, 2:4] = z[:, 1:2]
    r = np.full((n, 5, 3), np.inf)
    r[:, :, 2] = 0.05
    r[::5, :, 0], r[::5, :, 1] = 2.0, 0.02
    r[200:240, 3, :] = np.inf  # channel 3: jerk as 1 and 2, but other readings (its own recursion)
    xs, ll = smooth_channels(dt, jerk, z, r, loglik_from=50)
    alone = [smooth_channels(dt, jerk[j:j + 1], z[:, j:j + 1], r[:, j:j + 1], loglik_from=50) for j in range(5)]
    for j in range(5):
        np.testing.assert_allclose(xs[:, j], alone[j][0][:, 0], rtol=1e-12, atol=1e-12 * np.abs(xs[:, j]).max())
        assert ll[j] == pytest.approx(alone[j][1][0], rel=1e-12, abs=0)
    assert np.array_equal(xs[:, 1], xs[:, 2]) and not np.array_equal(xs[:, 2], xs[:, 3])  # same z for 1..3
    picked = []

    def pick(lls):
        picked.append(lls.copy())
        return [4, int(np.argmax(lls[:2])), 2]

    some, ll2 = smooth_channels(dt, jerk, z, r, loglik_from=50, loglik_channels=[0, 1], rts_channels=pick)
    assert np.array_equal(ll2[:2], ll[:2]) and np.isnan(ll2[2:]).all() and np.array_equal(picked[0], ll2, equal_nan=True)
    assert np.array_equal(some, xs[:, [4, int(np.argmax(ll[:2])), 2]])
    assert np.array_equal(smooth_channels(dt, jerk, z, r, rts_channels=[3, 0]), xs[:, [3, 0]])
    # one channel alone: numpy's matmul takes another path for a stack of one, equal to the last bits
    np.testing.assert_allclose(smooth_channels(dt, jerk, z, r, rts_channels=[3]), xs[:, [3]], rtol=1e-12, atol=1e-12)


def test_nan_sensor_raises_typed_divergence(run):
    est = OnlineEstimator(run["config"], DT)
    for f in run["frames"][:50]:
        est.update(f)
    bad = dataclasses.replace(run["frames"][50], gyro_rps=np.array([0.0, np.nan, 0.0]))
    with pytest.raises(EstimatorDiverged, match=r"non-finite sensor input gyro_rps.* at t=1\.000 s") as info:
        est.update(bad)
    assert isinstance(info.value, SimulationDiverged)
    assert info.value.status is ExitStatus.ESTIMATOR_DIVERGED


def test_persistent_garbage_gps_raises_after_rejections(run):
    est = OnlineEstimator(run["config"], DT, max_rejections=10)
    frames = run["frames"]
    for f in frames[:200]:
        est.update(f)
    with pytest.raises(EstimatorDiverged, match="10 consecutive gps updates rejected"):
        for f in frames[200:]:
            if f.gps_p_ned_m is not None:
                f = dataclasses.replace(f, gps_p_ned_m=f.gps_p_ned_m + [500.0, 0.0, 0.0])
            est.update(f)


def test_single_gps_outlier_is_rejected_not_fatal(run):
    est = OnlineEstimator(run["config"], DT)
    frames = list(run["frames"][:400])
    k = next(i for i in range(300, 400) if frames[i].gps_p_ned_m is not None)
    frames[k] = dataclasses.replace(frames[k], gps_p_ned_m=frames[k].gps_p_ned_m + [300.0, 0.0, 0.0])
    out = [est.update(f) for f in frames]
    assert np.linalg.norm(out[-1].p_ned_m - run["truth"][399].p_ned_m) < 2.0


@pytest.mark.slow
@pytest.mark.parametrize("turbulence", ["none", "light"])
def test_jsbsim_closed_loop_accuracy(turbulence):
    from harness.sim.evaluation import UPSILON_WINDOW_AFTER_S, UPSILON_WINDOW_BEFORE_S
    from harness.sim.flight import FlightConfig, run_flight

    res = run_flight(FlightConfig(heading_change_deg=90.0, turbulence=turbulence), transport="direct")
    assert res.ok, res.message
    m = res.metrics
    # measured (calm / light): roll 0.17 / 0.17 deg, roll rate 0.10 / 0.10 deg/s, heading 0.38 deg, position 0.7 m
    assert m["est_roll_rate_rms_deg_s"] <= 0.3
    assert m["est_roll_rms_deg"] <= 0.5
    assert m["est_heading_rms_deg"] <= 1.0
    assert m["est_position_rms_m"] <= 1.5
    # measured 0.05 / 0.08 deg/s (the old fixed roll_jerk_dps3=0.5 gave 0.63 deg/s in light turbulence)
    assert m["recon_roll_rate_rms_deg_s"] <= 0.3
    assert m["recon_roll_rms_deg"] <= 0.3
    tr, rec = res.truth, res.reconstructed
    t_start = float(tr["t_s"][0] - tr["tau_s"][0])
    t0, t1 = t_start - UPSILON_WINDOW_BEFORE_S, t_start + res.plan.duration + UPSILON_WINDOW_AFTER_S
    true_ups = np.ptp(tr["phi_dot_deg_s"][(tr["t_s"] >= t0) & (tr["t_s"] <= t1)])
    rec_ups = math.degrees(np.ptp(rec.phi_dot[(rec.t >= t0) & (rec.t <= t1)]))
    # measured within 1% (the old default under-read light turbulence by 9%)
    assert rec_ups == pytest.approx(true_ups, rel=0.02)
    assert rec.meta["roll_jerk_dps3"] >= (8.0 if turbulence == "light" else 1.0)

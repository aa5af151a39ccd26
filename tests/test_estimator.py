"""Online INS/GNSS filter and offline RTS reconstruction on a synthetic coordinated turn (known truth)."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from harness.estimator import EstimatorDiverged, OnlineEstimator, reconstruct
from harness.sensors import SensorModel, load_sensor_config, synthetic_turn_truth, trajectory_from_truth
from harness.types import ExitStatus, SimulationDiverged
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
    est = OnlineEstimator(config, DT)
    t0 = time.process_time()
    estimates = [est.update(f) for f in frames]
    us_per_step = (time.process_time() - t0) / len(frames) * 1e6
    return {"truth": truth, "flown": trajectory_from_truth(truth), "config": config, "frames": frames,
            "est": estimates, "us_per_step": us_per_step}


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
    # budget 300 us per 50 Hz step (50x real time with the rest of the loop); measured ~120 us here
    assert run["us_per_step"] < 300, f"{run['us_per_step']:.0f} us/step"


def test_same_frames_give_identical_estimates(run):
    est = OnlineEstimator(run["config"], DT)
    again = [est.update(f) for f in run["frames"][:400]]
    assert all(np.array_equal(a.euler_rad, b.euler_rad) and np.array_equal(a.p_ned_m, b.p_ned_m)
               for a, b in zip(again, run["est"][:400]))


def test_reconstruction_is_smooth_and_recovers_upsilon(run):
    rec = reconstruct(run["frames"], run["config"])
    flown = run["flown"]
    online_phi_dot = np.array([x.phi_dot_rps for x in run["est"]])
    offline_rms = _rms_deg(rec.phi_dot - flown.phi_dot)
    assert offline_rms <= 0.1
    assert offline_rms < 0.5 * _rms_deg(online_phi_dot - flown.phi_dot)
    assert _rms_deg(rec.phi - flown.phi) < 0.2
    assert _rms_deg(rec.psi - flown.psi) < 0.5
    for ax in ("x", "y", "z"):
        assert np.sqrt(np.mean((getattr(rec, ax) - getattr(flown, ax))[SETTLE:] ** 2)) < 0.7, ax
    assert rec.upsilon == pytest.approx(flown.upsilon, rel=0.03)
    assert np.allclose(rec.t, flown.t)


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

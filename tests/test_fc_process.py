"""The flight-control node in its own process (pipelined lockstep): same run as one process with a
one-step actuator delay, acceptance, and every way the run can end early."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import pytest

import harness.sim.loop as loop
import harness.sim.mavlink_link as ml
from harness.sim.estimator import EstimatorDiverged, OnlineEstimator
from harness.sim.jsbsim_vehicle import JsbsimVehicle
from harness.sim.flight import FlightConfig, run_flight
from harness.sim.types import ExitStatus, SimulationDiverged

from .test_loop import ACCEPT, _check_acceptance

pytestmark = pytest.mark.slow

CFG = FlightConfig(heading_change_deg=90.0, airspeed_kt=70.0, seed=3)


def _wall_clock(k: str) -> bool:
    return k.endswith("_wall_s") or k == "real_time_factor"


@pytest.fixture(scope="module")
def forked():
    return run_flight(dataclasses.replace(CFG, fc_process=True))


def test_fc_process_is_the_one_process_loop_with_a_one_step_actuator_delay(forked, monkeypatch):
    real = ml.make_link_pair

    def delayed(config, **kw):  # every command takes effect exactly one control step later
        one_step = ml.Impairment(latency_ms=1000.0 / config.control_rate_hz)
        return real(dataclasses.replace(config, actuator_impairment=one_step), **kw)

    monkeypatch.setattr(ml, "make_link_pair", delayed)
    inline = run_flight(CFG)
    assert forked.status == inline.status == ExitStatus.COMPLETED
    for part in ("truth", "estimate", "sensors"):
        a, b = getattr(forked, part), getattr(inline, part)
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(a[k], b[k], equal_nan=True), (part, k)
    assert forked.metrics["fc_process"] is True and inline.metrics["fc_process"] is False
    ma = {k: v for k, v in forked.metrics.items() if not _wall_clock(k) and k != "fc_process"}
    mb = {k: v for k, v in inline.metrics.items() if not _wall_clock(k) and k != "fc_process"}
    assert len(ma) > 20 and ma == mb
    # the child's link counters came back: it answered every tick
    n = forked.truth["t_s"].size
    assert forked.link_stats["fc"]["recv_msgs_by_type"]["HIL_SENSOR"] == n
    assert forked.link_stats["fc"]["sent_msgs_by_type"]["HIL_ACTUATOR_CONTROLS"] == n


def test_fc_process_without_polling_flies_the_same_run(forked, monkeypatch):
    import harness.sim.fc_node as fc_node

    monkeypatch.setattr(fc_node.os, "sched_getaffinity", lambda pid: {0})  # one CPU: both ends sleep in select
    assert fc_node.spin_s() == 0.0
    again = run_flight(dataclasses.replace(CFG, fc_process=True))
    for k in forked.truth:  # lockstep: the timing of the two processes does not change the run
        assert np.array_equal(again.truth[k], forked.truth[k], equal_nan=True), k
    assert again.metrics["upsilon_flown_deg_s"] == forked.metrics["upsilon_flown_deg_s"]


@pytest.mark.parametrize("direction", [1, -1])
def test_fc_process_meets_the_acceptance(direction, forked):
    res = forked if direction == 1 else run_flight(dataclasses.replace(CFG, heading_change_deg=-90.0, fc_process=True))
    assert res.status is ExitStatus.COMPLETED, res.message
    _check_acceptance(res.metrics)


@pytest.mark.parametrize("dh, kt", [(45.0, 60.0), (180.0, 90.0)])
def test_fc_process_flies_other_turns_without_retuning(dh, kt):
    res = run_flight(FlightConfig(heading_change_deg=dh, airspeed_kt=kt, seed=5, fc_process=True))
    assert res.status is ExitStatus.COMPLETED, res.message
    m = res.metrics
    assert m["bank_rms_err_deg"] <= ACCEPT["bank_rms"] and m["sideslip_max_deg"] <= ACCEPT["beta_max"], m
    assert abs(m["heading_change_error_deg"]) <= ACCEPT["heading_deg"], m


def test_fc_process_differs_from_zero_delay_loop(forked):
    # the delay is real: the applied command lags the undelayed run's
    inline = run_flight(CFG)
    assert not np.array_equal(forked.truth["lateral"], inline.truth["lateral"])


def test_estimator_divergence_in_the_child_ends_the_run_at_once(monkeypatch):
    real = OnlineEstimator.update_array
    calls = {"n": 0}

    def update_array(self, frame):  # forked with the child: it diverges there, after 300 ticks
        calls["n"] += 1  # (every tick's filter update but the first, which the Python filter runs)
        if calls["n"] > 299:
            raise EstimatorDiverged("test: covariance blew up")
        return real(self, frame)

    monkeypatch.setattr(OnlineEstimator, "update_array", update_array)
    t0 = time.perf_counter()
    res = run_flight(dataclasses.replace(CFG, fc_process=True, watchdog_s=5.0))
    assert res.status is ExitStatus.ESTIMATOR_DIVERGED, res.message
    assert "covariance" in res.message
    assert res.truth["t_s"].size == 300 == res.estimate["t_s"].size
    assert res.metrics["loop_wall_s"] < 4.0  # not the 5 s watchdog
    assert time.perf_counter() - t0 < 20.0


def test_sim_divergence_stops_the_child_and_keeps_its_records(monkeypatch):
    real = JsbsimVehicle.step
    calls = {"n": 0}

    def step(self, cmd, dt_s):
        calls["n"] += 1
        if calls["n"] > 200:
            raise SimulationDiverged("test: JSBSim state is not finite", ExitStatus.DIVERGED)
        return real(self, cmd, dt_s)

    monkeypatch.setattr(JsbsimVehicle, "step", step)
    res = run_flight(dataclasses.replace(CFG, fc_process=True, watchdog_s=5.0))
    assert res.status is ExitStatus.DIVERGED
    assert res.truth["t_s"].size == 201 == res.estimate["t_s"].size  # the child's estimates came back
    assert np.isfinite(res.estimate["phi_deg"]).all()
    assert res.metrics["loop_wall_s"] < 4.0


def test_a_child_that_dies_gives_link_lost_and_the_sim_keeps_its_truth(tmp_path, monkeypatch):
    real = loop.FcNode.step

    def step(self, k, fallback=None):
        if k == 150:
            os._exit(3)  # killed: no records sent back
        return real(self, k, fallback)

    monkeypatch.setattr(loop.FcNode, "step", step)
    tlog = tmp_path / "died.tlog"
    res = run_flight(dataclasses.replace(CFG, fc_process=True, watchdog_s=5.0, tlog_path=str(tlog)))
    assert res.status is ExitStatus.LINK_LOST
    assert res.truth["t_s"].size == 151  # the sim's truth is kept; the FC's columns are NaN
    assert np.isnan(res.estimate["phi_deg"]).all()
    assert res.metrics["loop_wall_s"] < 4.0
    assert tlog.stat().st_size > 0


def test_fc_process_needs_the_mavlink_transport():
    with pytest.raises(ValueError, match="MAVLink"):
        run_flight(dataclasses.replace(CFG, fc_process=True), transport="direct")

"""The closed loop over MAVLink with the Kalman filter in it: acceptance, determinism, tlog, link loss."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from harness.sim.flight import FlightConfig, run_flight
from harness.sim.types import ExitStatus

pytestmark = pytest.mark.slow

ACCEPT = dict(bank_rms=1.0, bank_max=3.0, beta_rms=1.0, beta_max=2.5, alt_ft=10.0, speed_kt=5.0, heading_deg=2.0,
              upsilon_pct=10.0, recon_rate_rms=0.3)


def _check_acceptance(m):
    assert m["bank_rms_err_deg"] <= ACCEPT["bank_rms"], m
    assert m["bank_max_err_deg"] <= ACCEPT["bank_max"], m
    assert m["sideslip_rms_deg"] <= ACCEPT["beta_rms"], m
    assert m["sideslip_max_deg"] <= ACCEPT["beta_max"], m
    assert m["altitude_max_dev_ft"] <= ACCEPT["alt_ft"], m
    assert m["airspeed_max_dev_kt"] <= ACCEPT["speed_kt"], m
    assert abs(m["heading_change_error_deg"]) <= ACCEPT["heading_deg"], m
    assert abs(m["upsilon_flown_vs_planned_pct"]) <= ACCEPT["upsilon_pct"], m
    assert m["recon_roll_rate_rms_deg_s"] <= ACCEPT["recon_rate_rms"], m


@pytest.fixture(scope="module")
def right_turn(tmp_path_factory):
    tlog = tmp_path_factory.mktemp("run") / "run.tlog"
    return run_flight(FlightConfig(heading_change_deg=90.0, airspeed_kt=70.0, seed=3, tlog_path=str(tlog)))


@pytest.mark.parametrize("direction", [1, -1])
def test_acceptance_turn_each_direction(direction, right_turn):
    res = right_turn if direction == 1 else run_flight(FlightConfig(heading_change_deg=-90.0, airspeed_kt=70.0, seed=3))
    assert res.status == ExitStatus.COMPLETED, res.message
    planned_bank = math.degrees(res.plan.max_bank)
    assert 25.0 <= planned_bank <= 30.0
    _check_acceptance(res.metrics)


@pytest.mark.parametrize("dh, kt", [(45.0, 70.0), (180.0, 70.0), (90.0, 60.0), (-90.0, 90.0)])
def test_same_loop_flies_other_turns(dh, kt):
    res = run_flight(FlightConfig(heading_change_deg=dh, airspeed_kt=kt, seed=5))
    assert res.status == ExitStatus.COMPLETED, res.message
    m = res.metrics
    assert m["bank_rms_err_deg"] <= ACCEPT["bank_rms"] and m["sideslip_max_deg"] <= ACCEPT["beta_max"], m
    assert abs(m["heading_change_error_deg"]) <= ACCEPT["heading_deg"], m


def test_same_seed_identical_metrics(right_turn):
    again = run_flight(FlightConfig(heading_change_deg=90.0, airspeed_kt=70.0, seed=3))
    def wall_clock(k: str) -> bool:  # what depends on the machine's speed, not on the run
        return k.endswith("_wall_s") or k == "real_time_factor"

    a = {k: v for k, v in right_turn.metrics.items() if not wall_clock(k)}
    b = {k: v for k, v in again.metrics.items() if not wall_clock(k)}
    assert len(a) > 20
    assert a == b
    other = run_flight(FlightConfig(heading_change_deg=90.0, airspeed_kt=70.0, seed=4))
    assert other.metrics["est_roll_rms_deg"] != a["est_roll_rms_deg"]


def test_tlog_has_hil_messages_at_configured_rates(right_turn):
    from pymavlink import mavutil

    path = right_turn.files["tlog"]
    mlog = mavutil.mavlink_connection(path)
    times: dict[str, list[float]] = {}
    while True:
        msg = mlog.recv_msg()
        if msg is None:
            break
        t = getattr(msg, "time_usec", None)
        if t is not None:
            times.setdefault(msg.get_type(), []).append(t * 1e-6)
    for name, hz in (("HIL_SENSOR", 50.0), ("HIL_ACTUATOR_CONTROLS", 50.0), ("HIL_GPS", 10.0)):
        assert name in times, sorted(times)
        dt = np.median(np.diff(np.unique(times[name])))
        assert dt == pytest.approx(1.0 / hz, rel=0.02), name
    assert "HIL_STATE_QUATERNION" in times


def test_estimator_meets_its_rms(right_turn):
    m = right_turn.metrics
    assert m["est_roll_rms_deg"] <= 0.5
    assert m["est_roll_rate_rms_deg_s"] <= 0.3
    assert m["est_heading_rms_deg"] <= 1.0
    assert m["est_position_rms_m"] <= 3.0
    assert m["recon_roll_rate_rms_deg_s"] <= 0.3


class _SilentAfter:
    """An FC link that stops answering after ``n`` steps (a peer that died)."""

    def __init__(self, inner, n):
        self.inner, self.n, self.k = inner, n, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def send_actuators(self, step_index, t_s, cmd):
        self.k += 1
        if self.k <= self.n:
            self.inner.send_actuators(step_index, t_s, cmd)


def test_silent_peer_ends_run_with_link_lost(tmp_path, monkeypatch):
    import harness.sim.flight as loop
    import harness.sim.mavlink_link as ml

    real = ml.make_link_pair

    def pair(*a, **kw):
        sim, fc = real(*a, **kw)
        return sim, _SilentAfter(fc, 100)

    monkeypatch.setattr(ml, "make_link_pair", pair)
    tlog = tmp_path / "lost.tlog"
    t0 = time.perf_counter()
    res = loop.run_flight(FlightConfig(watchdog_s=0.5, tlog_path=str(tlog)))
    wall = time.perf_counter() - t0
    assert res.status == ExitStatus.LINK_LOST
    assert "HIL_ACTUATOR_CONTROLS" in res.message or "actuator" in res.message.lower()
    assert res.truth["t_s"].size == 100  # the 100 answered steps are kept
    assert wall < 15.0
    # the tlog is on disk and readable up to the loss
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlog))
    n = 0
    while mlog.recv_msg() is not None:
        n += 1
    assert n > 200


def test_wrong_signing_key_is_rejected(tmp_path, monkeypatch):
    import harness.sim.mavlink_link as ml
    from harness.sim.mavlink_link import FcLink, LinkConfig, SimLink

    key = tmp_path / "key.hex"
    key.write_text("11" * 32)

    def pair(config, rng=None, tlog=None, hold_cmd=None):
        fc = FcLink(LinkConfig(**{**config.__dict__, "signing_key": bytes([0x22]) * 32}))
        sim = SimLink(config, fc.address, rng=rng, tlog=tlog, hold_cmd=hold_cmd)
        fc.connect_peer(sim.address)
        return sim, fc

    monkeypatch.setattr(ml, "make_link_pair", pair)
    res = run_flight(FlightConfig(watchdog_s=0.3, signing_key_file=str(key)))
    assert res.status == ExitStatus.LINK_LOST
    assert "signature" in res.message


def test_direct_and_mavlink_transport_agree():
    cfg = FlightConfig(heading_change_deg=45.0, seed=2)
    a = run_flight(cfg, transport="direct").metrics
    b = run_flight(cfg, transport="mavlink").metrics
    # MAVLink carries float32 and integer units: the runs agree closely, not bit for bit
    assert a["bank_rms_err_deg"] == pytest.approx(b["bank_rms_err_deg"], abs=0.05)
    assert a["upsilon_flown_deg_s"] == pytest.approx(b["upsilon_flown_deg_s"], rel=0.02)


@pytest.mark.parametrize("fc_process", [False, True])
def test_the_fc_nodes_one_path_records_what_the_protocol_calls_record(monkeypatch, fc_process):
    # FcNode's one path (the filter's and the controller's kernels, the records written in place) against the
    # protocol's calls (EstimateState, TurnController.command, reference_at, rows from Python), on a lossy,
    # delayed, gusty link: every series, the metrics and the controller's last diagnostics are the same
    from harness.sim import loop

    cfg = FlightConfig(heading_change_deg=-45.0, seed=5, link_loss_pct=5.0, link_latency_ms=15.0, link_jitter_ms=10.0,
                       turbulence="light", wind_kt=10.0, wind_from_deg=300.0, fc_process=fc_process)
    taken = []
    real = loop._one_path
    monkeypatch.setattr(loop, "_one_path", lambda *a: taken.append(real(*a)) or taken[-1])
    one = run_flight(cfg)
    monkeypatch.setattr(loop, "_one_path", lambda *a: False)
    protocol = run_flight(cfg)
    assert taken == [True]
    assert one.status is protocol.status is ExitStatus.COMPLETED
    for name in ("truth", "estimate", "sensors"):
        a, b = getattr(one, name), getattr(protocol, name)
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(a[k], b[k], equal_nan=True), (name, k)
    assert one.metrics.keys() == protocol.metrics.keys()
    for k, v in one.metrics.items():
        if not k.endswith("wall_s") and k != "real_time_factor":
            assert v == protocol.metrics[k] or (v != v and protocol.metrics[k] != protocol.metrics[k]), k

"""Tests of the MAVLink 2 lockstep link (harness.sim.mavlink_link / harness.sim.mavlink_adapter)."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from harness.sim import mavlink_adapter as ad
from harness.sim.gcs import GcsTelemetry
from harness.sim.mavlink_link import FcLink, GeoOrigin, Impairment, LinkConfig, SimLink, load_signing_key, make_link_pair
from harness.sim.tlog import TlogWriter
from harness.sim.types import ActuatorCommand, LinkTimeout, SensorFrame, TruthState

KEY = bytes(range(32))
ORIGIN = GeoOrigin(lat_deg=37.6, lon_deg=-122.4, alt_msl_m=10.0)


def truth_at(t_s: float) -> TruthState:
    return TruthState(
        t_s=t_s, p_ned_m=np.array([36.0 * t_s, 1.5 * t_s, -150.0]), v_ned_mps=np.array([36.0, 1.5, -0.2]),
        euler_rad=np.array([0.45, 0.05, -2.9]), omega_b_rps=np.array([0.01, -0.02, 0.15]),
        f_b_mps2=np.array([0.3, 0.1, -10.9]), airspeed_mps=36.0, beta_rad=0.01, alt_msl_m=160.0, agl_m=150.0,
        lat_deg=37.6, lon_deg=-122.4, rotor_rpm=323.0,
    )


def frame_at(t_s: float, gps: bool = True) -> SensorFrame:
    return SensorFrame(
        t_s=t_s, gyro_rps=np.array([0.011, -0.021, 0.151]), accel_mps2=np.array([0.31, 0.12, -10.93]),
        mag_b_gauss=np.array([0.21, -0.05, 0.43]), baro_alt_m=151.3, airspeed_mps=35.7,
        gps_p_ned_m=np.array([1234.567, -89.012, -149.876]) if gps else None,
        gps_v_ned_mps=np.array([35.93, 1.52, -0.21]) if gps else None,
    )


def cmd_at(k: int) -> ActuatorCommand:
    return ActuatorCommand(collective=0.5 + 1e-3 * k, lateral=-0.1, longitudinal=0.05, pedal=0.01 * (k % 7))


def run_loop(sim: SimLink, fc: FcLink, n: int, gps_every: int = 10, rate_hz: float = 50.0):
    """The closed loop's alternation in one thread; returns what the FC saw and what the sim applied."""
    frames, applied = [], []
    for k in range(n):
        t = k / rate_hz
        sim.send_step(k, t, frame_at(t, gps=k % gps_every == 0), truth_at(t))
        i, t_fc, frame = fc.recv_step()
        assert i == k and t_fc == pytest.approx(t, abs=1e-6)
        frames.append(frame)
        fc.send_actuators(i, t_fc, cmd_at(k))
        applied.append(sim.wait_actuators(k))
    return frames, applied


# ---------------------------------------------------------------- adapter


def test_truth_and_gps_fields_are_the_helpers_written_out():
    """hil_state_quaternion_fields / hil_gps_fields write euler_to_quaternion, _i16 and _u16 out: the same values
    and types as the helpers give, inside and beyond the int16/uint16 ranges (the clamps)."""
    rng = np.random.default_rng(3)
    for scale in (1.0, 30.0, 400.0, 1e5):  # 1e5: speeds and forces far beyond the fields' ranges, both signs
        for _ in range(200):
            a = rng.uniform(-1.0, 1.0, 15) * scale
            tas = float(rng.uniform(-5.0, 2.0) * scale)
            alt = float(rng.uniform(-100.0, 12000.0))
            t = TruthState(0.0, a[0:3], a[3:6], a[6:9], a[9:12], a[12:15], tas, 0.0, alt, 0.0, 0.0, 0.0, 300.0)
            lat, lon, h = ORIGIN.ned_to_geodetic(t.p_ned_m)
            sigma = max(0.0, 1.0 - ad.LAPSE_KPM * alt / ad.T0_K) ** (ad.ISA_EXP - 1.0)
            mg = 1000.0 / ad.G0_MPS2
            want = (5, *ad.euler_to_quaternion(t.euler_rad), *t.omega_b_rps.tolist(), round(lat * 1e7),
                    round(lon * 1e7), round(h * 1000.0), *(ad._i16(x * 100.0) for x in t.v_ned_mps.tolist()),
                    ad._u16(tas * math.sqrt(sigma) * 100.0), ad._u16(tas * 100.0),
                    *(ad._i16(x * mg) for x in t.f_b_mps2.tolist()))
            got = ad.hil_state_quaternion_fields(5, t, ORIGIN)
            assert got == want and [type(x) for x in got] == [type(x) for x in want]
            vn, ve, vd = t.v_ned_mps.tolist()
            want_gps = (5, round(lat * 1e7), round(lon * 1e7), round(h * 1000.0), 100, 100,
                        ad._u16(math.hypot(vn, ve) * 100.0), ad._i16(vn * 100.0), ad._i16(ve * 100.0), ad._i16(vd * 100.0),
                        round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000, 3, 10, 0, 0)
            got_gps = ad.hil_gps_fields(5, t.p_ned_m, t.v_ned_mps, ORIGIN)
            assert got_gps == want_gps and [type(x) for x in got_gps] == [type(x) for x in want_gps]


def test_sensor_frame_round_trip_within_mavlink_resolution():
    sim, fc = make_link_pair(LinkConfig(origin=ORIGIN))
    with sim, fc:
        sent = frame_at(0.0)
        sim.send_step(0, 0.0, sent, truth_at(0.0))
        _, t_s, got = fc.recv_step()
    assert t_s == 0.0
    np.testing.assert_allclose(got.gyro_rps, sent.gyro_rps, rtol=1e-7)  # float32
    np.testing.assert_allclose(got.accel_mps2, sent.accel_mps2, rtol=1e-7)
    np.testing.assert_allclose(got.mag_b_gauss, sent.mag_b_gauss, rtol=1e-7)
    assert got.baro_alt_m == pytest.approx(151.3, abs=1e-4)
    assert got.airspeed_mps == pytest.approx(35.7, abs=1e-5)
    # degE7 is ~1.1 cm north, ~0.9 cm east at 37.6 deg; alt in mm; velocity in cm/s
    assert np.all(np.abs(got.gps_p_ned_m - sent.gps_p_ned_m) <= [0.006, 0.005, 0.0005])
    np.testing.assert_allclose(got.gps_v_ned_mps, sent.gps_v_ned_mps, atol=0.005)


def test_partial_frame_keeps_missing_sensors_none():
    sim, fc = make_link_pair(LinkConfig())
    with sim, fc:
        sent = SensorFrame(t_s=0.02, gyro_rps=np.array([0.1, 0.2, 0.3]), accel_mps2=np.array([0.0, 0.0, -9.8]))
        sim.send_step(1, 0.02, sent, None)
        _, _, got = fc.recv_step()
        assert got.mag_b_gauss is None and got.baro_alt_m is None and got.airspeed_mps is None
        assert got.gps_p_ned_m is None
        fc.send_actuators(1, 0.02, cmd_at(0))
        sim.wait_actuators(1)
        sim.send_step(2, 0.04, None, None)  # tick without a sample
        assert fc.recv_step()[2] is None


def test_truth_and_actuators_round_trip_through_pymavlink(tmp_path):
    path = tmp_path / "rt.tlog"
    with TlogWriter(path) as tlog:
        sim, fc = make_link_pair(LinkConfig(origin=ORIGIN), tlog=tlog)
        with sim, fc:
            run_loop(sim, fc, 3)
    log = mavutil.mavlink_connection(str(path))
    first = {}
    while (m := log.recv_msg()) is not None:
        first.setdefault(m.get_type(), m)
    hsq = first["HIL_STATE_QUATERNION"]
    got = ad.truth_from_state_quaternion(hsq, ORIGIN)
    want = truth_at(0.0)
    assert np.all(np.abs(got["p_ned_m"] - want.p_ned_m) <= [0.006, 0.005, 0.0005])
    np.testing.assert_allclose(got["v_ned_mps"], want.v_ned_mps, atol=0.005)
    np.testing.assert_allclose(got["euler_rad"], want.euler_rad, atol=1e-6)
    np.testing.assert_allclose(got["omega_b_rps"], want.omega_b_rps, rtol=1e-6)
    np.testing.assert_allclose(got["f_b_mps2"], want.f_b_mps2, atol=0.005)  # 1 mG
    act = first["HIL_ACTUATOR_CONTROLS"]
    assert act.time_usec == 0
    assert act.flags & mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    assert act.mode & mavlink2.MAV_MODE_FLAG_HIL_ENABLED
    c = cmd_at(0)
    np.testing.assert_allclose(act.controls[:4], [c.collective, c.lateral, c.longitudinal, c.pedal], rtol=1e-7)
    assert act.controls[4:] == [0.0] * 12


@pytest.mark.parametrize("key", [None, KEY])
def test_fast_codec_is_byte_identical_to_pymavlink(key):
    class Sink:
        def write(self, b):
            self.last = b

    sink = Sink()
    mav = mavlink2.MAVLink(sink, 1, 200)
    codec = ad.FastCodec(1, 200, key, 3, 12345)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.link_id, mav.signing.timestamp = 3, 12345
    fields = ad.hil_sensor_fields(20000, frame_at(0.02))
    mav.send(mav.hil_sensor_encode(*fields))
    assert codec.pack(ad.MSG_ID_HIL_SENSOR, fields) == sink.last
    act = ad.actuator_fields(20000, cmd_at(3))
    mav.send(mav.hil_actuator_controls_encode(act[0], list(act[2:18]), act[18], act[1]))
    pkt = codec.pack(ad.MSG_ID_HIL_ACTUATOR_CONTROLS, act)
    assert pkt == sink.last
    rx = mavlink2.MAVLink(None, 9, 9)
    if key is not None:
        rx.signing.secret_key = key
    msg = rx.parse_char(pkt)
    assert msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == 20000
    assert getattr(msg, "_signed", False) == (key is not None)


def test_fast_codec_decodes_pymavlink_packets_and_rejects_corrupt_ones():
    class Sink:
        def write(self, b):
            self.last = b

    sink = Sink()
    mav = mavlink2.MAVLink(sink, 1, 200)
    fields = ad.hil_sensor_fields(40000, frame_at(0.04))
    mav.send(mav.hil_sensor_encode(*fields))
    codec = ad.FastCodec(9, 9)
    msgid, got = codec.unpack(sink.last)
    assert msgid == ad.MSG_ID_HIL_SENSOR and got[0] == 40000 and got[-2] == fields[-2]
    np.testing.assert_allclose(got[1:7], fields[1:7], rtol=1e-6)
    for i in (10, len(sink.last) - 1):  # a payload byte, a CRC byte
        bad = bytearray(sink.last)
        bad[i] ^= 0x40
        with pytest.raises(ad.CodecError) as exc:
            codec.unpack(bytes(bad))
        assert exc.value.kind == "crc"
    unknown = bytearray(sink.last)
    unknown[7:10] = (0xFF, 0xFF, 0x0F)
    with pytest.raises(ad.CodecError) as exc:
        codec.unpack(bytes(unknown))
    assert exc.value.kind == "unknown"
    with pytest.raises(ad.CodecError) as exc:
        codec.unpack(sink.last[:-3])
    assert exc.value.kind == "malformed"


def test_actuator_payload_is_the_packed_actuator_fields():
    wire = mavlink2.mavlink_map[ad.MSG_ID_HIL_ACTUATOR_CONTROLS].unpacker
    for k in range(20):
        cmd = ActuatorCommand(collective=0.1 * k, lateral=-0.3 + 0.07 * k, longitudinal=np.float64(0.05 * k),
                              pedal=-1.0 if k % 3 else 1)
        assert ad.actuator_payload(20000 * k, cmd) == wire.pack(*ad.actuator_fields(20000 * k, cmd))


def test_fast_open_agrees_with_unpack_and_rejects_what_unpack_rejects():
    """FastCodec.open (the link's per-packet path) gives unpack's fields for a sound signed packet, and None,
    without advancing the stream's signing timestamp, for every packet unpack raises on."""
    tx = ad.FastCodec(1, 200, KEY, 3, 1000)
    wire = mavlink2.mavlink_map[ad.MSG_ID_HIL_SENSOR].unpacker
    extra = bytes((mavlink2.mavlink_map[ad.MSG_ID_HIL_SENSOR].crc_extra,))
    pkts = [tx.pack(ad.MSG_ID_HIL_SENSOR, ad.hil_sensor_fields(20000 * k, frame_at(0.02 * k) if k % 2 else None))
            for k in range(1, 5)]
    rx, ref = ad.FastCodec(1, 1, KEY), ad.FastCodec(1, 1, KEY)
    for pkt in pkts:
        # a flipped bit in the header, payload or CRC, a packet cut or lengthened: bad however signed
        bad_cases = [pkt[:i] + bytes((pkt[i] ^ 0x10,)) + pkt[i + 1:] for i in (0, 1, 2, 4, 5, 10, len(pkt) - 15,
                                                                               len(pkt) - 14)]
        bad_cases += [pkt[:-1], pkt + b"\0"]
        bad_cases += [b[:-6] + hashlib.sha256(KEY + b[:-6]).digest()[:6] for b in bad_cases]  # re-signed: the CRC,
        # magic, length and flag checks alone must reject these; a flipped link id or timestamp, or another key:
        bad_cases += [pkt[:i] + bytes((pkt[i] ^ 0x10,)) + pkt[i + 1:] for i in (len(pkt) - 13, len(pkt) - 8,
                                                                                len(pkt) - 1)]
        bad_cases.append(ad.FastCodec(1, 200, bytes(32), 3, 5000).pack(ad.MSG_ID_HIL_SENSOR, wire.unpack(bytes(65))))
        for lie in (-1, 1):  # a length byte that lies, under a CRC and a signature that fit the bytes as they are
            body = bytes((pkt[1] + lie,)) + pkt[2:-15]
            crc = ad._crc16_more(extra, ad._crc16_more(body, 0xFFFF))
            forged = b"\xfd" + body + crc.to_bytes(2, "little") + pkt[-13:-6]
            bad_cases.append(forged + hashlib.sha256(KEY + forged).digest()[:6])
        for bad in bad_cases:
            if bad[7:10] != pkt[7:10]:
                continue
            assert rx.open(bad, extra, wire) is None
            with pytest.raises(ad.CodecError):
                ad.FastCodec(1, 1, KEY).unpack(bad)
        got = rx.open(pkt, extra, wire)
        assert got == ref.unpack(pkt)[1]
        assert rx.timestamp == ref.timestamp and rx._streams == ref._streams
        assert rx.open(pkt, extra, wire) is None  # replayed
        with pytest.raises(ad.CodecError, match="replayed"):
            ref.unpack(pkt)
    assert ad.FastCodec(1, 1).open(ad.FastCodec(1, 200).pack(ad.MSG_ID_HIL_SENSOR, wire.unpack(bytes(65))), extra,
                                   wire) is None  # an unsigned codec always takes unpack's way
    assert all(rx.open(pkts[0][:n], extra, wire) is None for n in range(25))  # too short for any packet
    act = tx.seal(ad.MSG_ID_HIL_ACTUATOR_CONTROLS, ad.actuator_payload(40000, cmd_at(5)))  # a struct of the
    act_extra = bytes((mavlink2.mavlink_map[ad.MSG_ID_HIL_ACTUATOR_CONTROLS].crc_extra,))  # fields the sim uses
    full = ref.unpack(act)[1]
    assert rx.open(act, act_extra, struct.Struct("<Q8xffff")) == (full[0], *full[2:6])


def test_crc_is_the_same_with_and_without_fastcrc(monkeypatch):
    buf = bytes(range(7, 90))
    want = ad._crc16_more(buf[40:], ad._crc16_more(buf[:40], 0xFFFF))
    assert want == mavlink2.x25crc(buf).crc
    monkeypatch.setattr(ad, "_MCRF4XX", None)  # pymavlink's pure-Python CRC
    assert ad._crc16_more(buf[40:], ad._crc16_more(memoryview(buf)[:40], 0xFFFF)) == want


def test_geo_origin_from_truth_and_inverse():
    tr = dataclasses.replace(truth_at(10.0), lat_deg=37.61, lon_deg=-122.39, alt_msl_m=160.0)
    origin = GeoOrigin.from_truth(tr)
    lat, lon, alt = origin.ned_to_geodetic(tr.p_ned_m)
    assert (lat, lon, alt) == pytest.approx((37.61, -122.39, 160.0), abs=1e-8)
    np.testing.assert_allclose(origin.geodetic_to_ned(lat, lon, alt), tr.p_ned_m, atol=1e-6)
    # 1 deg of latitude is 110.99 km at 37.6 deg (WGS-84 meridian arc)
    assert GeoOrigin(37.6, 0, 0).geodetic_to_ned(38.6, 0.0, 0.0)[0] == pytest.approx(111_000, rel=2e-3)


def test_load_signing_key_hex_raw_and_bad(tmp_path):
    (tmp_path / "k.hex").write_text(KEY.hex() + "\n")
    (tmp_path / "k.bin").write_bytes(KEY)
    (tmp_path / "bad").write_text("abc")
    assert load_signing_key(tmp_path / "k.hex") == KEY
    assert load_signing_key(tmp_path / "k.bin") == KEY
    with pytest.raises(ValueError, match=r"bad: signing key must be 32 raw bytes or 64 hex digits, got 3 bytes"):
        load_signing_key(tmp_path / "bad")
    with pytest.raises(ValueError, match=r"missing: cannot read signing key"):
        load_signing_key(tmp_path / "missing")


# ---------------------------------------------------------------- lockstep, watchdog


def test_lockstep_applies_each_steps_own_answer():
    sim, fc = make_link_pair(LinkConfig())
    with sim, fc:
        _, applied = run_loop(sim, fc, 20)
    assert [a.collective for a in applied] == pytest.approx([cmd_at(k).collective for k in range(20)], abs=1e-7)


def test_lockstep_ordering_is_enforced_and_stale_answers_ignored():
    sim, fc = make_link_pair(LinkConfig(watchdog_s=0.2))
    with sim, fc:
        with pytest.raises(RuntimeError, match=r"wait_actuators\(0\): no tick awaits its answer there \(pending: \[\]\)"):
            sim.wait_actuators(0)
        sim.send_step(0, 0.0, frame_at(0.0), None)
        with pytest.raises(RuntimeError, match=r"send_step\(1\): step\(s\) \[0\] still await their actuators"):
            sim.send_step(1, 0.02, frame_at(0.02), None)
        i, t, _ = fc.recv_step()
        fc.send_actuators(i, t + 0.5, cmd_at(9))  # answers a tick that was never sent
        fc.send_actuators(i, t, cmd_at(1))
        assert sim.wait_actuators(0).collective == pytest.approx(cmd_at(1).collective, abs=1e-7)
        assert sim.stats.late["actuator"] == 1


def test_two_outstanding_ticks_are_answered_in_order():
    # the pipelined loop (FC in its own process) sends tick k before it reads the answer to tick k - 1
    sim, fc = make_link_pair(LinkConfig(watchdog_s=0.2))
    sim.max_outstanding = 2
    with sim, fc:
        sim.send_step(0, 0.0, frame_at(0.0), None)
        sim.send_step(1, 0.02, frame_at(0.02), None)
        with pytest.raises(RuntimeError, match=r"send_step\(2\): step\(s\) \[0, 1\] still await"):
            sim.send_step(2, 0.04, frame_at(0.04), None)
        for _ in range(2):
            i, t, _ = fc.recv_step()
            fc.send_actuators(i, t, cmd_at(i))
        assert sim.wait_actuators(0).collective == pytest.approx(cmd_at(0).collective, abs=1e-7)
        sim.send_step(2, 0.04, frame_at(0.04), None)
        assert sim.wait_actuators(1).collective == pytest.approx(cmd_at(1).collective, abs=1e-7)
        with pytest.raises(LinkTimeout):
            sim.wait_actuators(2)  # tick 2 was never answered


def test_a_readable_abort_fd_ends_the_wait_at_once():
    import socket

    from harness.sim.mavlink_link import PeerStopped

    sim, fc = make_link_pair(LinkConfig(watchdog_s=5.0))
    a, b = socket.socketpair()
    sim.abort_fds = (a,)
    sim.spin_s = 0.001
    with sim, fc, a, b:
        sim.send_step(0, 0.0, frame_at(0.0), None)
        b.send(b"x")  # the other node says it stopped
        t0 = time.monotonic()
        with pytest.raises(PeerStopped, match="peer node stopped"):
            sim.wait_actuators(0)
        assert time.monotonic() - t0 < 1.0


def test_watchdog_raises_link_timeout_when_fc_thread_stops_answering():
    config = LinkConfig(watchdog_s=0.3)
    fc = FcLink(config)
    sim = SimLink(config, fc.address)
    fc.connect_peer(sim.address)

    def fc_node(n_answers: int) -> None:
        for _ in range(n_answers):
            i, t, _ = fc.recv_step()
            fc.send_actuators(i, t, cmd_at(i))

    th = threading.Thread(target=fc_node, args=(5,), daemon=True)
    th.start()
    with sim, fc:
        for k in range(5):
            sim.send_step(k, k * 0.02, frame_at(k * 0.02), None)
            sim.wait_actuators(k)
        th.join(1.0)
        sim.send_step(5, 0.1, frame_at(0.1), None)
        t0 = time.monotonic()
        with pytest.raises(LinkTimeout, match=r"no HIL_ACTUATOR_CONTROLS for step 5 .* within watchdog_s=0.3 s"):
            sim.wait_actuators(5)
        elapsed = time.monotonic() - t0
    assert elapsed >= 0.29  # it waited the watchdog out (how soon after: benchmarks/timing_limits.py)


def test_fc_times_out_when_sim_is_silent():
    sim, fc = make_link_pair(LinkConfig(watchdog_s=0.1))
    with sim, fc:
        with pytest.raises(LinkTimeout, match=r"no HIL_SENSOR tick"):
            fc.recv_step()


# ---------------------------------------------------------------- signing


def test_signed_link_runs_and_signs_every_packet():
    sim, fc = make_link_pair(LinkConfig(signing_key=KEY))
    with sim, fc:
        run_loop(sim, fc, 10)
        assert sim.stats.rejected_bad_signature == sim.stats.rejected_unsigned == 0
        assert fc.stats.recv_msgs_by_type["HIL_SENSOR"] == 10


def test_wrong_key_packets_rejected_counted_then_timeout():
    config = LinkConfig(signing_key=KEY, watchdog_s=0.2)
    fc = FcLink(dataclasses.replace(config, signing_key=bytes(32)))
    sim = SimLink(config, fc.address)
    fc.connect_peer(sim.address)
    with sim, fc:
        sim.send_step(0, 0.0, frame_at(0.0), truth_at(0.0))
        with pytest.raises(LinkTimeout, match=r"bad signature=2"):  # HIL_SENSOR + HIL_GPS (truth is not decoded)
            fc.recv_step()
        assert fc.stats.rejected_bad_signature == 2
        assert "HIL_SENSOR" not in fc.stats.recv_msgs_by_type


def test_unsigned_answers_rejected_when_signing_is_on():
    config = LinkConfig(signing_key=KEY, watchdog_s=0.2)
    fc = FcLink(dataclasses.replace(config, signing_key=None))  # an unkeyed FC still parses signed ticks
    sim = SimLink(config, fc.address)
    fc.connect_peer(sim.address)
    with sim, fc:
        sim.send_step(0, 0.0, frame_at(0.0), None)
        i, t, frame = fc.recv_step()
        assert frame is not None
        fc.send_actuators(i, t, cmd_at(0))
        with pytest.raises(LinkTimeout, match=r"rejected unsigned=1"):
            sim.wait_actuators(0)
        assert sim.stats.rejected_unsigned == 1


def test_replayed_signed_packet_is_rejected():
    tx, rx = ad.FastCodec(1, 1, KEY), ad.FastCodec(2, 1, KEY)
    pkt = tx.pack(ad.MSG_ID_HIL_ACTUATOR_CONTROLS, ad.actuator_fields(0, cmd_at(0)))
    assert rx.unpack(pkt)[0] == ad.MSG_ID_HIL_ACTUATOR_CONTROLS
    with pytest.raises(ad.CodecError, match="replayed signature timestamp"):
        rx.unpack(pkt)


# ---------------------------------------------------------------- impairments


def impaired_run(seed: int, n: int, sensor: Impairment, actuator: Impairment):
    config = LinkConfig(sensor_impairment=sensor, actuator_impairment=actuator)
    sim, fc = make_link_pair(config, rng=np.random.default_rng(seed), hold_cmd=ActuatorCommand(0.0, 0.0, 0.0, 0.0))
    with sim, fc:
        frames, applied = run_loop(sim, fc, n, gps_every=1)
        return [f is None for f in frames], [a.collective for a in applied], sim.stats


def test_impairments_are_deterministic_per_seed():
    imp = Impairment(loss_prob=0.2, latency_ms=30.0, jitter_ms=40.0)
    a = impaired_run(7, 300, imp, imp)
    b = impaired_run(7, 300, imp, imp)
    c = impaired_run(8, 300, imp, imp)
    assert a[0] == b[0] and a[1] == b[1]
    assert a[2].as_dict() == b[2].as_dict()
    assert a[0] != c[0]


def test_loss_rate_is_roughly_achieved():
    lost, applied, stats = impaired_run(1, 2000, Impairment(loss_prob=0.1), Impairment(loss_prob=0.3))
    # binomial(2000, p): 4-sigma bands
    assert 200 - 54 <= sum(lost) <= 200 + 54
    assert 600 - 82 <= stats.dropped_by_impairment["actuator"] <= 600 + 82
    assert stats.dropped_by_impairment["sensor"] == sum(lost)
    held = sum(1 for k in range(1, 2000) if applied[k] == applied[k - 1])
    assert held == stats.dropped_by_impairment["actuator"] - (applied[0] == 0.0)


def test_latency_delays_by_whole_steps():
    # 45 ms at 50 Hz (20 ms steps) -> ceil(2.25) = 3 steps, both directions
    imp = Impairment(latency_ms=45.0)
    config = LinkConfig(sensor_impairment=imp, actuator_impairment=imp)
    hold = ActuatorCommand(0.0, 0.0, 0.0, 0.0)
    sim, fc = make_link_pair(config, rng=np.random.default_rng(0), hold_cmd=hold)
    with sim, fc:
        for k in range(8):
            t = k * 0.02
            frame = dataclasses.replace(frame_at(t), baro_alt_m=float(k))  # tag the sample with its step
            sim.send_step(k, t, frame, None)
            _, t_fc, got = fc.recv_step()
            if k < 3:
                assert got is None
            else:
                assert got.baro_alt_m == k - 3 and got.t_s == pytest.approx(t)
            fc.send_actuators(k, t_fc, cmd_at(k))
            applied = sim.wait_actuators(k)
            assert applied == (hold if k < 3 else sim.hold_cmd)
            if k >= 3:
                assert applied.collective == pytest.approx(cmd_at(k - 3).collective, abs=1e-7)
        assert sim.stats.delayed_by_impairment == {"sensor": 8, "actuator": 8}


def test_impairment_requires_rng_and_validates():
    with pytest.raises(ValueError, match=r"rng .* is required"):
        make_link_pair(LinkConfig(sensor_impairment=Impairment(loss_prob=0.1)))
    with pytest.raises(ValueError, match=r"Impairment.loss_prob: must be in \[0, 1\], got 1.5"):
        Impairment(loss_prob=1.5)


# ---------------------------------------------------------------- tlog


def test_tlog_has_both_directions_at_configured_rates(tmp_path):
    path = tmp_path / "run.tlog"
    n = 100  # 2 s at 50 Hz, GPS at 5 Hz, truth at 25 Hz
    with TlogWriter(path) as tlog:
        sim, fc = make_link_pair(LinkConfig(truth_every_n_steps=2, epoch_unix_s=1.7e9), tlog=tlog)
        with sim, fc:
            run_loop(sim, fc, n, gps_every=10)
    log = mavutil.mavlink_connection(str(path))
    counts: dict[str, int] = {}
    times: dict[str, list[float]] = {}
    while (m := log.recv_msg()) is not None:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        times.setdefault(m.get_type(), []).append(m._timestamp)
    assert counts == {"HIL_SENSOR": 100, "HIL_GPS": 10, "HIL_STATE_QUATERNION": 50, "HIL_ACTUATOR_CONTROLS": 100}
    assert np.diff(times["HIL_SENSOR"]) == pytest.approx(0.02, abs=1e-6)
    assert np.diff(times["HIL_GPS"]) == pytest.approx(0.2, abs=1e-6)
    assert times["HIL_SENSOR"][0] == pytest.approx(1.7e9)


def test_tlog_is_readable_before_close(tmp_path):
    path = tmp_path / "live.tlog"
    tlog = TlogWriter(path, flush_interval_s=0.0)
    sim, fc = make_link_pair(LinkConfig(), tlog=tlog)
    with sim, fc:
        run_loop(sim, fc, 5)
    assert not path.exists()  # renamed into place on close
    log = mavutil.mavlink_connection(str(tlog.tmp_path))  # writer still open: the "run died" case
    assert log.recv_match(type="HIL_ACTUATOR_CONTROLS") is not None
    tlog.close()
    assert path.exists() and not Path(tlog.tmp_path).exists()


# ---------------------------------------------------------------- ground station


def test_gcs_heartbeat_and_stream_reach_a_listener_and_gcs_traffic_is_handled():
    gcs_in = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, dialect="common")
    port = gcs_in.port.getsockname()[1]
    with GcsTelemetry(f"udpout:127.0.0.1:{port}", origin=ORIGIN) as gcs:
        for k in range(60):  # 1.2 s of sim time at 50 Hz
            gcs.update(k * 0.02, truth_at(k * 0.02))
        hb = gcs_in.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0)
        assert hb is not None and hb.type == mavlink2.MAV_TYPE_HELICOPTER
        seen: dict[str, int] = {}
        while (m := gcs_in.recv_match(blocking=True, timeout=0.2)) is not None:
            seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
        assert seen.get("HEARTBEAT", 0) == 1  # second one (t=1 s) ; the first was consumed above
        assert seen["ATTITUDE"] == seen["GLOBAL_POSITION_INT"] == seen["VFR_HUD"] == 12  # 10 Hz over 1.2 s
        # what MAVProxy sends on connect
        gcs_in.mav.command_long_send(1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        gcs_in.mav.param_request_list_send(1, 1)
        gcs_in.mav.request_data_stream_send(1, 1, 0, 4, 1)
        gcs_in.mav.file_transfer_protocol_send(0, 1, 1, [0] * 251)
        gcs_in.write(b"\x01\x02garbage")
        time.sleep(0.05)
        gcs.update(1.3, truth_at(1.3))
        ack = gcs_in.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_UNSUPPORTED
        for name in ("COMMAND_LONG", "PARAM_REQUEST_LIST", "REQUEST_DATA_STREAM", "FILE_TRANSFER_PROTOCOL"):
            assert gcs.stats.recv_msgs_by_type[name] == 1
    gcs_in.close()


def test_gcs_without_listener_does_not_raise():
    with GcsTelemetry("udpout:127.0.0.1:9") as gcs:  # discard port: nobody listens
        for k in range(20):
            gcs.update(k * 0.1, truth_at(k * 0.1))
    with pytest.raises(ValueError, match=r"expected 'udpout:HOST:PORT' or 'udpin:HOST:PORT', got 'tcp:x'"):
        GcsTelemetry("tcp:x")

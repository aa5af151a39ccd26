"""Fault injection against the MAVLink link: hostile senders, garbage, replays and floods (issue 15, class 1).

Every sender here is bounded in count and time and sends only to 127.0.0.0/8
(127.0.0.2 plays the "other process" on the machine).
"""

from __future__ import annotations

import dataclasses
import socket
import threading
import time

import numpy as np
import pytest

from harness.sim import mavlink_adapter as ad
from harness.sim.gcs import MAX_DATAGRAMS_PER_POLL, GcsTelemetry
from harness.sim.mavlink_link import LinkConfig, make_link_pair, new_signing_key
from harness.sim.types import ActuatorCommand, LinkTimeout

from tests.test_mavlink_link import cmd_at, frame_at, run_loop, truth_at

HOSTILE_HOST = "127.0.0.2"
FULL_CYCLIC = ActuatorCommand(collective=0.5, lateral=1.0, longitudinal=-1.0, pedal=0.0)


class Hostile:
    """A background sender from another address: ``make(i)`` gives the i-th datagram and its destination."""

    def __init__(self, make, max_datagrams: int = 20000, max_s: float = 5.0) -> None:
        self.make, self.max_datagrams, self.max_s = make, max_datagrams, max_s
        self.sent = 0
        self._stop = threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOSTILE_HOST, 0))
        self._th = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t_end = time.monotonic() + self.max_s
        while not self._stop.is_set() and self.sent < self.max_datagrams and time.monotonic() < t_end:
            data, dest = self.make(self.sent)
            try:
                self.sock.sendto(data, dest)
            except OSError:  # ICMP port unreachable from a filtered socket
                pass
            self.sent += 1
            if self.sent % 200 == 0:
                time.sleep(0.0005)  # let the loop run on a shared core

    def wait_sent(self, n: int, timeout_s: float = 5.0) -> None:
        """Until ``n`` datagrams are out (the hostile traffic is under way before the link is used)."""
        t_end = time.monotonic() + timeout_s
        while self.sent < n and time.monotonic() < t_end:
            time.sleep(0.001)

    def __enter__(self) -> "Hostile":
        self._th.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._th.join(timeout=10.0)
        self.sock.close()


def as_sent(n: int) -> list[tuple[float, ...]]:
    """The FC's commands for steps 0..n-1 as they arrive (float32 on the wire)."""
    return [tuple(float(np.float32(v)) for v in (c.collective, c.lateral, c.longitudinal, c.pedal))
            for c in map(cmd_at, range(n))]


def as_applied(applied: list[ActuatorCommand]) -> list[tuple[float, ...]]:
    return [(c.collective, c.lateral, c.longitudinal, c.pedal) for c in applied]


def forged_actuators(t_us: int, sysid: int = 99, key: bytes | None = None) -> bytes:
    return ad.FastCodec(sysid, 1, key).pack(ad.MSG_ID_HIL_ACTUATOR_CONTROLS, ad.actuator_fields(t_us, FULL_CYCLIC))


@pytest.mark.parametrize("signed", [False, True])
def test_forged_commands_and_garbage_from_another_address_change_nothing(signed):
    """The attack of the issue: HIL_ACTUATOR_CONTROLS for every tick time, from sysid 99, plus garbage."""
    key = new_signing_key() if signed else None
    sim, fc = make_link_pair(LinkConfig(signing_key=key, watchdog_s=1.0))
    dt_us = 20000

    def make(i: int):
        if i % 3 == 2:
            return b"\x00", fc.address  # a 1-byte datagram to the FC
        return forged_actuators((i // 3) * dt_us), sim.address  # sysid 1 would do no better

    with sim, fc, Hostile(make) as h:
        h.wait_sent(300)  # the hostile traffic starts before the first tick
        _, applied = run_loop(sim, fc, 150)
    assert h.sent >= 300
    assert as_applied(applied) == as_sent(150)
    for st in (sim.stats, fc.stats):
        assert st.datagrams_received == 150 and st.parse_errors == 0


def test_a_flood_from_another_address_drops_no_tick():
    sim, fc = make_link_pair(LinkConfig(watchdog_s=1.0))
    with sim, fc, Hostile(lambda i: (b"\xfd" * 200, (fc.address, sim.address)[i % 2]), max_datagrams=60000) as h:
        h.wait_sent(2000)
        frames, applied = run_loop(sim, fc, 300)
    assert h.sent >= 2000
    assert as_applied(applied) == as_sent(300) and all(f is not None for f in frames)


def test_wrong_system_id_from_the_peer_address_is_dropped_and_counted():
    """Packets that do come from the peer's socket but carry another system id are not taken."""
    sim, fc = make_link_pair(LinkConfig(watchdog_s=0.5))
    with sim, fc:
        forged_tick = ad.FastCodec(99, 200).pack(ad.MSG_ID_HIL_SENSOR, ad.hil_sensor_fields(0, frame_at(0.0)))
        sim.sock.send(forged_tick)
        fc.sock.send(forged_actuators(0, sysid=99))
        _, applied = run_loop(sim, fc, 3)
    assert fc.stats.rejected_wrong_system == 1 and sim.stats.rejected_wrong_system == 1
    assert as_applied(applied) == as_sent(3)


@pytest.mark.parametrize("signed", [False, True])
def test_a_replayed_tick_is_not_taken_as_a_new_one(signed):
    key = new_signing_key() if signed else None
    sim, fc = make_link_pair(LinkConfig(signing_key=key, watchdog_s=0.3))
    with sim, fc:
        run_loop(sim, fc, 2)
        sim.send_step(2, 0.04, frame_at(0.04), truth_at(0.04))
        fc.recv_step()
        # the first tick again, byte for byte, from the sim's own socket
        first = ad.FastCodec(1, 200, key, 0, int((1.7e9 - ad.SIGNING_EPOCH_UNIX_S) * 1e5)).pack(
            ad.MSG_ID_HIL_SENSOR, ad.hil_sensor_fields(0, frame_at(0.0)))
        sim.sock.send(first)
        with pytest.raises(LinkTimeout):
            fc.recv_step()
    if signed:
        assert fc.stats.rejected_bad_signature == 1  # the signing timestamp is not newer
    else:
        assert fc.stats.rejected_stale == 1  # the tick time is not newer


def test_garbage_that_never_stops_ends_the_wait_at_the_watchdog():
    """A peer that only sends garbage: LinkTimeout after watchdog_s, the rejected stream does not extend it."""
    sim, fc = make_link_pair(LinkConfig(watchdog_s=0.3))
    stop = threading.Event()

    def garbage() -> None:
        t_end = time.monotonic() + 3.0
        while not stop.is_set() and time.monotonic() < t_end:
            fc.sock.send(b"\xfd\x00garbage")
            fc.sock.send(forged_actuators(999, sysid=1))  # well-formed, the wrong tick time
            time.sleep(0.0002)

    with sim, fc:
        sim.send_step(0, 0.0, frame_at(0.0), truth_at(0.0))
        th = threading.Thread(target=garbage, daemon=True)
        th.start()
        t0 = time.monotonic()
        try:
            with pytest.raises(LinkTimeout, match="watchdog_s=0.3"):
                sim.wait_actuators(0)
            elapsed = time.monotonic() - t0
        finally:
            stop.set()
            th.join()
    assert 0.25 < elapsed < 1.0
    assert sim.stats.parse_errors > 0 and sim.stats.late["actuator"] > 0


def test_gcs_reads_a_bounded_amount_per_step_under_a_flood():
    gcs = GcsTelemetry("udpin:127.0.0.1:0")
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    hb = ad.MAV.MAVLink(None, 255, 190).heartbeat_encode(6, 8, 0, 0, 0).pack(ad.MAV.MAVLink(None, 255, 190))
    with gcs, peer:
        for _ in range(100):  # fewer than the socket buffer holds
            peer.sendto(hb, gcs.address)
        time.sleep(0.05)
        t0 = time.perf_counter()
        gcs.update(0.0, truth_at(0.0))
        one_step_s = time.perf_counter() - t0
        assert gcs.stats.datagrams_received == MAX_DATAGRAMS_PER_POLL
        assert one_step_s < 0.05
        # someone else on the same port once the GCS is known: dropped and counted
        with Hostile(lambda i: (hb, gcs.address), max_datagrams=3) as h:
            time.sleep(0.1)
        for _ in range(200):
            gcs.update(0.0, truth_at(0.0))
    assert h.sent == 3 and gcs.stats.rejected_wrong_peer == 3
    assert gcs.stats.recv_msgs_by_type["HEARTBEAT"] == 100


def test_gcs_udpin_garbage_first_does_not_take_the_ground_station_slot():
    """A 1-byte datagram or junk sent first locks nothing: the first sender of valid MAVLink is the GCS."""
    gcs = GcsTelemetry("udpin:127.0.0.1:0")
    junk, real = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    hb = ad.MAV.MAVLink(None, 255, 190).heartbeat_encode(6, 8, 0, 0, 0).pack(ad.MAV.MAVLink(None, 255, 190))
    with gcs, junk, real:
        junk.bind(("127.0.0.1", 0))
        real.bind(("127.0.0.1", 0))
        junk.sendto(b"\x00", gcs.address)
        junk.sendto(b"\xfd\x09garbage-not-mavlink", gcs.address)
        time.sleep(0.05)
        gcs.update(0.0, truth_at(0.0))
        assert gcs.peer is None and gcs.stats.parse_errors >= 2
        real.sendto(hb, gcs.address)
        time.sleep(0.05)
        gcs.update(0.0, truth_at(0.0))
        assert gcs.peer == real.getsockname()
        junk.sendto(hb, gcs.address)  # valid MAVLink, but not from the ground station: dropped
        time.sleep(0.05)
        gcs.update(0.0, truth_at(0.0))
        assert gcs.stats.rejected_wrong_peer == 1
        gcs.update(2.0, truth_at(2.0))  # the next heartbeat is due
        real.settimeout(2.0)
        assert real.recv(65535)  # telemetry goes to the ground station


def test_gcs_udpout_does_not_bind_to_the_destination_host():
    """udpout to an address this machine does not own (never reached: UDP sends nothing until update)."""
    gcs = GcsTelemetry("udpout:127.0.0.3:14550")
    with gcs:
        assert gcs.peer == ("127.0.0.3", 14550)
        assert gcs.address[0] == "127.0.0.1"


@pytest.mark.slow
def test_a_live_run_under_attack_flies_the_same_as_an_unattacked_one(monkeypatch):
    """A real run (JSBSim, filter, controller): forged commands, forged ticks and a flood, all from another
    address, leave every metric as it is."""
    import harness.sim.mavlink_link as ml
    from harness.sim.flight import FlightConfig, run_flight

    cfg = FlightConfig(heading_change_deg=45.0, airspeed_kt=70.0, seed=4, lead_in_s=3.0, lead_out_s=3.0)
    quiet = run_flight(cfg)
    ports: dict[str, tuple[str, int]] = {}
    real = ml.make_link_pair

    def capture(*a, **kw):
        sim, fc = real(*a, **kw)
        ports["sim"], ports["fc"] = sim.address, fc.address
        return sim, fc

    monkeypatch.setattr(ml, "make_link_pair", capture)
    started = threading.Event()

    def make(i: int):
        started.wait(30.0)
        if i % 2:
            return forged_actuators((i // 2) % 2000 * 20000), ports["sim"]
        tick = ad.FastCodec(1, 200).pack(ad.MSG_ID_HIL_SENSOR, ad.hil_sensor_fields((i // 2) % 2000 * 20000,
                                                                                    frame_at(0.0)))
        return tick, ports["fc"]

    def progress(_t: float) -> None:
        started.set()

    with Hostile(make, max_datagrams=200000, max_s=60.0) as h:
        attacked = run_flight(cfg, progress=progress)
    assert h.sent > 1000
    assert attacked.status == quiet.status
    for k, v in quiet.metrics.items():
        if isinstance(v, float) and np.isfinite(v) and k not in ("real_time_factor",) and "wall" not in k:
            assert attacked.metrics[k] == v, k


@pytest.mark.parametrize("command", [["regress"], ["validate", "w.toml"], ["tune", "d.json", "-o", "w.toml"],
                                     ["demo"], ["fly", "--heading-change-deg", "90", "--airspeed-kt", "70"]])
def test_every_flying_command_takes_the_signing_flags(command, capsys, tmp_path):
    """--signing-key and --no-signing exist wherever a run flies, and exclude each other; a bad key file is
    one line before any work."""
    from tests.clihelp import run_cli

    rc, _, err = run_cli([*command, "--signing-key", "k", "--no-signing"], capsys)
    assert rc == 2 and "not allowed with argument" in err
    bad = tmp_path / "bad.key"
    bad.write_bytes(b"short")
    rc, _, err = run_cli([*command, "--signing-key", str(bad)], capsys)
    assert rc == 2 and err.count("\n") == 1 and "bad.key" in err


def test_a_flying_run_is_signed_by_default_and_unsigned_only_when_asked():
    from harness.sim.flight import FlightConfig, run_flight

    cfg = FlightConfig(heading_change_deg=45.0, airspeed_kt=70.0, lead_in_s=0.5, lead_out_s=0.0)
    signed = run_flight(cfg)
    unsigned = run_flight(dataclasses.replace(cfg, signing=False))
    # a signed MAVLink 2 HIL_SENSOR carries 13 bytes of signature more
    per_msg = {name: signed.link_stats["sim"]["sent_bytes_by_type"][name] / n
               for name, n in signed.link_stats["sim"]["sent_msgs_by_type"].items()}
    per_msg_u = {name: unsigned.link_stats["sim"]["sent_bytes_by_type"][name] / n
                 for name, n in unsigned.link_stats["sim"]["sent_msgs_by_type"].items()}
    assert per_msg["HIL_SENSOR"] - per_msg_u["HIL_SENSOR"] == 13
    assert signed.metrics["bank_rms_err_deg"] == unsigned.metrics["bank_rms_err_deg"]

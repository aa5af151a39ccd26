"""`fly --tlog` for the standard MAVLink tools: the ground-station set, the run's date, seeded content; pacing."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink import mavutil

from harness.sim.flight import FlightConfig, run_flight

# A short flight: 45 deg, 2 s before and after the turn (~12 s of sim time)
SHORT = FlightConfig(heading_change_deg=45.0, airspeed_kt=70.0, lead_in_s=2.0, lead_out_s=2.0, seed=3)


def _records(path: Path) -> list[tuple[float, str, bytes]]:
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_msg()) is not None:
        out.append((m._timestamp, m.get_type(), bytes(m.get_msgbuf())))
    return out


@pytest.fixture(scope="module")
def two_tlogs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tlogs")
    # every run is signed with a fresh random key unless one is given: a fixed key makes the bytes reproducible
    key = d / "key.bin"
    key.write_bytes(bytes(range(32)))
    paths, starts = [], []
    for name in ("a", "b"):
        starts.append(time.time())
        res = run_flight(replace(SHORT, tlog_path=str(d / f"{name}.tlog"), signing_key_file=str(key)))
        assert res.ok, res.message
        paths.append(d / f"{name}.tlog")
        time.sleep(1.1)  # the second run starts on another wall-clock second
    return paths, starts


def test_tlog_holds_the_ground_station_set_at_its_rates(two_tlogs):
    recs = _records(two_tlogs[0][0])
    counts: dict[str, int] = {}
    for _, typ, _ in recs:
        counts[typ] = counts.get(typ, 0) + 1
    sim_s = recs[-1][0] - recs[0][0]
    for typ in ("HIL_SENSOR", "HIL_GPS", "HIL_ACTUATOR_CONTROLS"):
        assert counts.get(typ, 0) > 0, typ
    assert counts["HEARTBEAT"] == pytest.approx(sim_s * 1.0, abs=1.5)  # 1 Hz
    assert counts["SYS_STATUS"] == counts["HEARTBEAT"]
    for typ in ("ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD", "GPS_RAW_INT"):  # 10 Hz
        assert counts[typ] == pytest.approx(sim_s * 10.0, abs=2.5), typ
    hb = mavutil.mavlink_connection(str(two_tlogs[0][0])).recv_match(type="HEARTBEAT")
    assert hb.type == mavutil.mavlink.MAV_TYPE_HELICOPTER


def test_tlog_times_are_the_runs_date_and_content_is_seeded(two_tlogs):
    (a, b), (start_a, start_b) = two_tlogs
    ra, rb = _records(a), _records(b)
    # record times: the wall-clock start of each run (the air start takes a few seconds) plus sim time
    assert start_a - 1.0 <= ra[0][0] <= start_a + 30.0
    assert start_b - 1.0 <= rb[0][0] <= start_b + 30.0
    assert rb[0][0] - ra[0][0] >= 1.0  # two runs, two dates
    # the same seed: the same messages, byte for byte, once the 8-byte record times are stripped
    assert [(t, m) for _, t, m in ra] == [(t, m) for _, t, m in rb]
    # sim-time spacing survives the shift
    att = [t for t, typ, _ in ra if typ == "ATTITUDE"]
    assert att[1] - att[0] == pytest.approx(0.1, abs=1e-6)


def _tool(name: str) -> str:
    exe = shutil.which(name) or str(Path(sys.executable).with_name(name))
    if not Path(exe).exists():
        pytest.skip(f"{name} not installed")
    return exe


def test_mavlogdump_and_mavsummarize_show_the_flight(two_tlogs):
    path = two_tlogs[0][0]
    day = time.strftime("%Y-%m-%d", time.localtime(_records(path)[0][0]))
    out = subprocess.run([sys.executable, _tool("mavlogdump.py"), "--types", "ATTITUDE", str(path)],
                         capture_output=True, text=True, timeout=60).stdout.splitlines()
    assert len(out) > 50 and all(" ATTITUDE {" in line for line in out)
    assert out[0].startswith(day)
    summary = subprocess.run([sys.executable, _tool("mavsummarize.py"), str(path)],
                             capture_output=True, text=True, timeout=60).stdout
    assert "No messages found" not in summary
    assert f"Log started at about {day}" in summary
    dist = float(summary.split("Total distance : ")[1].split("m")[0])
    assert 300.0 < dist < 1500.0  # ~12 s at 70 kt (36 m/s)


def test_realtime_paces_the_loop_to_the_wall_clock():
    factor = 8.0
    res = run_flight(replace(SHORT, realtime_factor=factor))
    assert res.ok, res.message
    sim_s, wall_s = res.metrics["sim_time_s"], res.metrics["loop_wall_s"]
    assert wall_s == pytest.approx(sim_s / factor, rel=0.05)


def test_realtime_factor_must_be_positive():
    with pytest.raises(ValueError, match="realtime_factor: expected a finite number > 0, got 0"):
        run_flight(replace(SHORT, realtime_factor=0.0))


def test_ground_station_set_is_the_bytes_pymavlink_writes(tmp_path):
    """GroundStationLog packs with FastCodec: the same bytes as pymavlink's encoders and MAVLink.send, message
    for message, with the same sequence numbers (over more than 256 packets, so the sequence wraps)."""
    import numpy as np

    from harness.sim import mavlink_adapter as ad
    from harness.sim.tlog import GroundStationLog, TlogWriter
    from harness.sim.types import TruthState

    class Sink:
        def __init__(self):
            self.packets = []

        def write(self, b):
            self.packets.append(bytes(b))

    origin = ad.GeoOrigin(37.6, -122.4, 120.0)
    path = tmp_path / "gs.tlog"
    with TlogWriter(path) as tlog:
        log = GroundStationLog(tlog, origin, epoch_unix_s=1.7e9)
        sink = Sink()
        mav = ad.MAV.MAVLink(sink, 1, 1)
        rng = np.random.default_rng(4)
        for k in range(800):
            t = k * 0.02
            s = TruthState(t, rng.normal(size=3) * 300.0, rng.normal(size=3) * 40.0, rng.normal(size=3),
                           rng.normal(size=3), rng.normal(size=3), 35.0 + rng.normal(), 0.01, 300.0, 250.0, 37.6,
                           -122.4, 323.0)
            log.update(t, s)
            ref = GroundStationLog._next_due  # the same schedule, from pymavlink messages
            if k == 0 or t >= ref_hb:
                for msg in (ad.encode_heartbeat(mav), ad.encode_sys_status(mav)):
                    mav.send(msg)
                ref_hb = ref(ref_hb if k else -float("inf"), 1.0, t)
            if k == 0 or t >= ref_st:
                for msg in ad.encode_gcs_state(mav, t, s, origin) + [ad.encode_gps_raw_int(mav, t, s, origin)]:
                    mav.send(msg)
                ref_st = ref(ref_st if k else -float("inf"), 0.1, t)
    data = path.read_bytes()
    got, i = [], 0
    while i < len(data):
        n = 8 + 12 + data[i + 9]
        got.append(data[i + 8:i + n])
        i += n
    assert len(sink.packets) > 300
    assert got == sink.packets

"""The geodetic origin: every MAVLink position of a flown run is where JSBSim flies the aircraft.

The defect this holds (issue 12, item 1): the link took its origin from a
``hasattr(vehicle, "lat_deg")`` test that was always false, so HIL_GPS,
HIL_STATE_QUATERNION, the ground-station stream and every demonstration
extracted from a flown tlog put the aircraft ~500 km away (near San
Francisco) from where JSBSim flew it (34.95 N, 117.87 W).
"""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from harness.sim.jsbsim_vehicle import JsbsimVehicle
from harness.sim.flight import FlightConfig, run_flight

pytestmark = pytest.mark.slow

EARTH_MEAN_RADIUS_M = 6371008.8  # a check independent of the harness's own WGS-84 projection


def _distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Haversine great-circle distance [m]."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2.0 * EARTH_MEAN_RADIUS_M * math.asin(math.sqrt(a))


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """A short turn over MAVLink with a tlog and a ground-station stream; JSBSim's own lat/lon at every step."""
    where: dict[float, tuple[float, float]] = {}
    original = JsbsimVehicle._read  # every truth the vehicle makes (reset, _truth and step) is read here

    def recording_read(self, *args):
        s, v = original(self, *args)
        where[round(s.t_s, 6)] = (s.lat_deg, s.lon_deg)
        return s, v

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    gcs.bind(("127.0.0.1", 0))
    tlog = tmp_path_factory.mktemp("origin") / "run.tlog"
    # GPS with little noise and no latency: what is left between HIL_GPS and JSBSim is the projection
    cfg = FlightConfig(heading_change_deg=90.0, airspeed_kt=70.0, seed=3, tlog_path=str(tlog),
                       gcs_url=f"udpout:127.0.0.1:{gcs.getsockname()[1]}",
                       sensor_overrides={"gps_pos_sigma_m": 0.1, "gps_alt_sigma_m": 0.1, "gps_latency_s": 0.0})
    mp = pytest.MonkeyPatch()
    mp.setattr(JsbsimVehicle, "_read", recording_read)
    try:
        res = run_flight(cfg)
    finally:
        mp.undo()
    gcs.setblocking(False)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    gcs_msgs = []
    while True:
        try:
            data = gcs.recv(65536)
        except BlockingIOError:
            break
        gcs_msgs.extend(m for m in (parser.parse_buffer(data) or []) if m.get_type() == "GLOBAL_POSITION_INT")
    gcs.close()
    assert res.ok, res.message
    assert len(where) > 100, "the hook saw too few truths: it no longer sits where the vehicle reads them"
    return res, tlog, where, gcs_msgs


def _tlog_messages(path, kinds):
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    out = []
    while (m := conn.recv_msg()) is not None:
        if m.get_type() in kinds:
            out.append(m)
    conn.close()
    return out


def _max_offset_m(msgs, where, t_of) -> float:
    times = np.array(sorted(where))
    worst = 0.0
    for m in msgs:
        t = times[np.argmin(np.abs(times - t_of(m)))]
        lat, lon = where[float(t)]
        worst = max(worst, _distance_m(m.lat * 1e-7, m.lon * 1e-7, lat, lon))
    return worst


def test_hil_gps_and_state_quaternion_are_where_jsbsim_flies(flown):
    _, tlog, where, _ = flown
    for kind in ("HIL_GPS", "HIL_STATE_QUATERNION"):
        msgs = _tlog_messages(tlog, {kind})
        assert len(msgs) > 100, kind
        assert _max_offset_m(msgs, where, lambda m: m.time_usec * 1e-6) < 10.0, kind


def test_ground_station_stream_is_where_jsbsim_flies(flown):
    _, _, where, gcs_msgs = flown
    assert len(gcs_msgs) > 100
    # GLOBAL_POSITION_INT carries sim time in ms (truncated): match it to the step at or before it
    assert _max_offset_m(gcs_msgs, where, lambda m: m.time_boot_ms * 1e-3) < 10.0


def test_demonstration_extracted_from_the_flown_tlog_starts_there(flown):
    from tuning.logs import read_log

    _, tlog, where, _ = flown
    record = read_log(str(tlog))
    lat0, lon0 = where[min(where)]
    assert _distance_m(record.meta["origin_lat_deg"], record.meta["origin_lon_deg"], lat0, lon0) < 10.0

"""MAVLink telemetry logs (``.tlog``): 8-byte timestamp + MAVLink 1/2 packet, via pymavlink.

Sources, in order of preference (the one used is written into ``notes``):

* attitude: ATTITUDE, ATTITUDE_QUATERNION, HIL_STATE_QUATERNION
* position: GLOBAL_POSITION_INT, HIL_STATE_QUATERNION, LOCAL_POSITION_NED, HIL_GPS, GPS_RAW_INT
* velocity: the position message's own (GPS_RAW_INT has none -> derived)
* rates: the attitude message's rollspeed/pitchspeed/yawspeed
* airspeed: VFR_HUD.airspeed, else HIL_STATE_QUATERNION.true_airspeed

Times are the vehicle's (``time_boot_ms`` / ``time_usec``) so that a simulator
logging faster than real time still gives the right seconds; a message without
one (VFR_HUD) or whose clock disagrees with the attitude clock (HIL_GPS with a
UNIX-epoch ``time_usec``) is placed on the attitude clock through the tlog's own
receive timestamps.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict

import numpy as np

from tuning.logs.common import (Stream, quiet, assemble_record, geodetic_stream, local_stream,
                                quaternion_to_euler)
from tuning.record import FlightRecord, LogFormatError

WANTED = ("ATTITUDE", "ATTITUDE_QUATERNION", "HIL_STATE_QUATERNION", "GLOBAL_POSITION_INT",
          "LOCAL_POSITION_NED", "HIL_GPS", "GPS_RAW_INT", "VFR_HUD")
MAVLINK_MAGIC = (0xFE, 0xFD)
MAX_MESSAGES = 5_000_000


def looks_like_tlog(head: bytes) -> bool:
    """True when the bytes start with a plausible tlog record (timestamp, then a MAVLink magic)."""
    if len(head) < 9 or head[8] not in MAVLINK_MAGIC:
        return False
    usec = int.from_bytes(head[:8], "big")
    return 0 <= usec < 2 ** 62


def _read_messages(path: str) -> tuple[dict[str, list], int]:
    """{type: [(tlog_time_s, src_system, fields)]} and the count of unparsable chunks."""
    from pymavlink import mavutil

    out: dict[str, list] = defaultdict(list)
    bad = 0
    try:
        with quiet():
            conn = mavutil.mavlogfile(path, robust_parsing=True)
            try:
                for _ in range(MAX_MESSAGES):
                    m = conn.recv_msg()
                    if m is None:
                        break
                    mtype = m.get_type()
                    if mtype == "BAD_DATA":
                        bad += 1
                        continue
                    if mtype in WANTED:
                        out[mtype].append((float(getattr(m, "_timestamp", math.nan)),
                                           int(m.get_srcSystem()), m.to_dict()))
            finally:
                conn.close()
    except LogFormatError:
        raise
    except Exception as exc:  # pymavlink raises many kinds on garbage; name the cause
        raise LogFormatError(f"{path}: not a readable MAVLink telemetry log "
                             f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
    return out, bad


def _vehicle_time(fields: dict) -> float:
    if "time_boot_ms" in fields:
        return fields["time_boot_ms"] / 1e3
    if "time_usec" in fields:
        return fields["time_usec"] / 1e6
    return math.nan


class _Clock:
    """Maps tlog receive time to the attitude stream's vehicle clock."""

    def __init__(self, rows: list):
        tl = np.array([r[0] for r in rows], dtype=float)
        tv = np.array([_vehicle_time(r[2]) for r in rows], dtype=float)
        ok = np.isfinite(tl) & np.isfinite(tv)
        tl, tv = tl[ok], tv[ok]
        order = np.argsort(tl, kind="stable")
        self.tl, self.tv = tl[order], tv[order]

    def times(self, rows: list) -> np.ndarray:
        tl = np.array([r[0] for r in rows], dtype=float)
        tv = np.array([_vehicle_time(r[2]) for r in rows], dtype=float)
        if self.tl.size < 2:
            return tl
        mapped = np.interp(tl, self.tl, self.tv, left=np.nan, right=np.nan)
        ok = np.isfinite(tv) & np.isfinite(mapped)
        if ok.sum() >= 2 and np.nanmedian(np.abs(tv[ok] - mapped[ok])) < 1.0:
            return tv
        # Outside the attitude span extrapolate with slope 1 (receive time ~ vehicle time).
        lo, hi = tl < self.tl[0], tl > self.tl[-1]
        mapped[lo] = self.tv[0] + (tl[lo] - self.tl[0])
        mapped[hi] = self.tv[-1] + (tl[hi] - self.tl[-1])
        return mapped


def _col(rows, key, scale=1.0):
    return np.array([r[2].get(key, math.nan) for r in rows], dtype=float) * scale


def read_tlog(path: str, rate_hz: float | None = None) -> FlightRecord:
    """Read a MAVLink ``.tlog`` into a FlightRecord (see module docstring for sources)."""
    path = str(path)
    if os.path.getsize(path) == 0:
        raise LogFormatError(f"{path}: empty file")
    with open(path, "rb") as fh:
        head = fh.read(64)
    if not looks_like_tlog(head):
        raise LogFormatError(f"{path}: not a MAVLink telemetry log (no timestamped MAVLink packet "
                             f"at the start; first bytes {head[:8]!r})")
    msgs, bad = _read_messages(path)
    return record_from_messages(path, "tlog", msgs, bad, rate_hz)


def record_from_messages(path: str, fmt: str, msgs: dict[str, list], bad: int = 0,
                         rate_hz: float | None = None) -> FlightRecord:
    """FlightRecord from ``{type: [(receive_time_s, src_system, fields)]}`` of MAVLink messages."""
    msgs = {k: v for k, v in msgs.items() if v}
    if not msgs:
        detail = f" ({bad} unparsable chunks)" if bad else ""
        raise LogFormatError(f"{path}: no MAVLink position/attitude messages found{detail}")
    # One vehicle: the system that sent the most attitude-bearing messages.
    counts: dict[int, int] = defaultdict(int)
    for mtype in ("ATTITUDE", "ATTITUDE_QUATERNION", "HIL_STATE_QUATERNION"):
        for row in msgs.get(mtype, []):
            counts[row[1]] += 1
    notes = []
    if counts:
        sysid = max(counts, key=counts.get)
        msgs = {k: [r for r in v if r[1] == sysid] for k, v in msgs.items()}
        if len(counts) > 1:
            notes.append(f"several vehicles in log; used system {sysid}")
    if bad:
        notes.append(f"skipped {bad} unparsable chunks")

    att_type = next((k for k in ("ATTITUDE", "ATTITUDE_QUATERNION", "HIL_STATE_QUATERNION")
                     if msgs.get(k)), None)
    pos_type = next((k for k in ("GLOBAL_POSITION_INT", "HIL_STATE_QUATERNION", "LOCAL_POSITION_NED",
                                 "HIL_GPS", "GPS_RAW_INT") if msgs.get(k)), None)
    missing = [what for what, k in (("attitude (ATTITUDE/ATTITUDE_QUATERNION/HIL_STATE_QUATERNION)", att_type),
                                    ("position (GLOBAL_POSITION_INT/HIL_STATE_QUATERNION/"
                                     "LOCAL_POSITION_NED/HIL_GPS/GPS_RAW_INT)", pos_type)) if k is None]
    if missing:
        raise LogFormatError(f"{path}: no {' and no '.join(missing)} messages")

    clock = _Clock(msgs[att_type])
    rows = msgs[att_type]
    t_att = clock.times(rows)
    if att_type == "ATTITUDE":
        phi, theta, psi = _col(rows, "roll"), _col(rows, "pitch"), _col(rows, "yaw")
    elif att_type == "ATTITUDE_QUATERNION":
        phi, theta, psi = quaternion_to_euler(_col(rows, "q1"), _col(rows, "q2"), _col(rows, "q3"),
                                              _col(rows, "q4"))
    else:
        q = np.array([r[2].get("attitude_quaternion", [math.nan] * 4) for r in rows],
                     dtype=float).reshape(-1, 4)
        phi, theta, psi = quaternion_to_euler(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    attitude = Stream(att_type, t_att, {"phi": phi, "theta": theta, "psi": psi})
    rates = Stream(att_type, t_att, {"p": _col(rows, "rollspeed"), "q": _col(rows, "pitchspeed"),
                                     "r": _col(rows, "yawspeed")})
    notes.append(f"attitude from {att_type}")

    meta: dict = {"tlog_messages": {k: len(v) for k, v in msgs.items()}}
    rows = msgs[pos_type]
    t_pos = clock.times(rows)
    velocity = None
    if pos_type in ("GLOBAL_POSITION_INT", "HIL_STATE_QUATERNION", "HIL_GPS", "GPS_RAW_INT"):
        position = geodetic_stream(pos_type, t_pos, _col(rows, "lat", 1e-7), _col(rows, "lon", 1e-7),
                                   _col(rows, "alt", 1e-3), meta)
        if pos_type == "GPS_RAW_INT":
            fix = _col(rows, "fix_type")
            for key in position.cols:
                position.cols[key][fix < 3] = math.nan
        vkeys = {"GLOBAL_POSITION_INT": ("vx", "vy", "vz"), "HIL_STATE_QUATERNION": ("vx", "vy", "vz"),
                 "HIL_GPS": ("vn", "ve", "vd")}.get(pos_type)
        if vkeys:
            velocity = Stream(pos_type, t_pos, {"vn": _col(rows, vkeys[0], 0.01),
                                                "ve": _col(rows, vkeys[1], 0.01),
                                                "vd": _col(rows, vkeys[2], 0.01)})
    else:
        position = local_stream(pos_type, t_pos, _col(rows, "x"), _col(rows, "y"), _col(rows, "z"))
        velocity = Stream(pos_type, t_pos, {"vn": _col(rows, "vx"), "ve": _col(rows, "vy"),
                                            "vd": _col(rows, "vz")})
    notes.append(f"position from {pos_type}")

    airspeed = None
    if msgs.get("VFR_HUD"):
        rows = msgs["VFR_HUD"]
        airspeed = Stream("VFR_HUD", clock.times(rows), {"airspeed": _col(rows, "airspeed")})
    elif msgs.get("HIL_STATE_QUATERNION"):
        rows = msgs["HIL_STATE_QUATERNION"]
        airspeed = Stream("HIL_STATE_QUATERNION", clock.times(rows),
                          {"airspeed": _col(rows, "true_airspeed", 0.01)})
    return assemble_record(path, fmt, attitude=attitude, position=position, velocity=velocity,
                           rates=rates, airspeed=airspeed, notes=notes, meta=meta, rate_hz=rate_hz)

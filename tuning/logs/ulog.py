"""PX4 ULog (``.ulg``) via pyulog (optional extra: ``pip install heliturn[ulog]``).

Topics used (instance 0), in order of preference:

* attitude: vehicle_attitude ``q[0..3]`` (w, x, y, z; body to NED)
* position: vehicle_local_position ``x, y, z`` [m] NED (and ``vx, vy, vz``),
  else vehicle_global_position ``lat, lon, alt`` [deg, deg, m]
* rates: vehicle_angular_velocity ``xyz[0..2]``, else sensor_combined
  ``gyro_rad[0..2]`` [rad/s], else derived from the attitude
* airspeed: airspeed_validated ``true_airspeed_m_s``, else airspeed ``true_airspeed_m_s``

All topics carry ``timestamp`` [us since boot].
"""

from __future__ import annotations

import os

import numpy as np

from tuning.logs.common import (Stream, quiet, assemble_record, geodetic_stream, local_stream,
                                quaternion_to_euler)
from tuning.record import FlightRecord, LogFormatError

ULOG_MAGIC = b"ULog\x01\x12\x35"
TOPICS = ["vehicle_attitude", "vehicle_local_position", "vehicle_global_position",
          "vehicle_angular_velocity", "sensor_combined", "airspeed_validated", "airspeed"]


def looks_like_ulog(head: bytes) -> bool:
    """True when the bytes start with the ULog magic."""
    return head.startswith(ULOG_MAGIC)


def _need(path: str, topic: str, data: dict, keys) -> None:
    for key in keys:
        if key not in data:
            raise LogFormatError(f"{path}: {topic} has no field {key}")


def read_ulog(path: str, rate_hz: float | None = None) -> FlightRecord:
    """Read a PX4 ``.ulg`` into a FlightRecord (see module docstring for topics)."""
    path = str(path)
    try:
        from pyulog import ULog
    except ImportError:
        raise LogFormatError(f"{path}: reading PX4 ULog needs pyulog: pip install heliturn[ulog]") from None
    if os.path.getsize(path) == 0:
        raise LogFormatError(f"{path}: empty file")
    with open(path, "rb") as fh:
        head = fh.read(16)
    if not looks_like_ulog(head):
        raise LogFormatError(f"{path}: not a PX4 ULog file (no ULog header; first bytes {head[:8]!r})")
    try:
        with quiet():
            ulog = ULog(path, TOPICS)
    except Exception as exc:  # pyulog raises bare Exception on bad headers
        msg = str(exc).splitlines()[0] if str(exc) else ""
        raise LogFormatError(f"{path}: not a readable PX4 ULog ({type(exc).__name__}: {msg})") from None
    topics = {}
    for d in ulog.data_list:
        if d.multi_id == 0 and d.name not in topics and len(d.data.get("timestamp", ())):
            topics[d.name] = d.data
    notes = []
    if ulog.file_corruption:
        notes.append("pyulog reported file corruption; read what was there")
    pos_topic = next((k for k in ("vehicle_local_position", "vehicle_global_position") if k in topics), None)
    missing = [what for what, ok in (("attitude (vehicle_attitude)", "vehicle_attitude" in topics),
                                     ("position (vehicle_local_position/vehicle_global_position)",
                                      pos_topic is not None)) if not ok]
    if missing:
        raise LogFormatError(f"{path}: no {' and no '.join(missing)} messages")

    att = topics["vehicle_attitude"]
    _need(path, "vehicle_attitude", att, ("q[0]", "q[1]", "q[2]", "q[3]"))
    phi, theta, psi = quaternion_to_euler(att["q[0]"], att["q[1]"], att["q[2]"], att["q[3]"])
    attitude = Stream("vehicle_attitude", att["timestamp"] / 1e6, {"phi": phi, "theta": theta, "psi": psi})
    notes.append("attitude from vehicle_attitude")

    meta: dict = {"ulog_topics": sorted(topics)}
    pos = topics[pos_topic]
    t_pos = pos["timestamp"] / 1e6
    velocity = None
    if pos_topic == "vehicle_local_position":
        _need(path, pos_topic, pos, ("x", "y", "z"))
        position = local_stream(pos_topic, t_pos, pos["x"], pos["y"], pos["z"])
        if all(k in pos for k in ("vx", "vy", "vz")):
            velocity = Stream(pos_topic, t_pos, {"vn": pos["vx"], "ve": pos["vy"], "vd": pos["vz"]})
        for key, name in (("ref_lat", "origin_lat_deg"), ("ref_lon", "origin_lon_deg"),
                          ("ref_alt", "origin_alt_m")):
            if key in pos:
                meta[name] = float(pos[key][0])
    else:
        _need(path, pos_topic, pos, ("lat", "lon", "alt"))
        position = geodetic_stream(pos_topic, t_pos, pos["lat"], pos["lon"], pos["alt"], meta)
        if all(k in pos for k in ("vel_n", "vel_e", "vel_d")):
            velocity = Stream(pos_topic, t_pos, {"vn": pos["vel_n"], "ve": pos["vel_e"], "vd": pos["vel_d"]})
    notes.append(f"position from {pos_topic}")

    rates = None
    for topic, prefix in (("vehicle_angular_velocity", "xyz"), ("sensor_combined", "gyro_rad")):
        d = topics.get(topic)
        if d is not None and all(f"{prefix}[{k}]" in d for k in range(3)):
            rates = Stream(topic, d["timestamp"] / 1e6, {"p": d[f"{prefix}[0]"], "q": d[f"{prefix}[1]"],
                                                         "r": d[f"{prefix}[2]"]})
            notes.append(f"body rates from {topic}")
            break
    airspeed = None
    for topic in ("airspeed_validated", "airspeed"):
        d = topics.get(topic)
        if d is not None and "true_airspeed_m_s" in d:
            airspeed = Stream(topic, d["timestamp"] / 1e6, {"airspeed": np.asarray(d["true_airspeed_m_s"])})
            break
    return assemble_record(path, "ulog", attitude=attitude, position=position, velocity=velocity,
                           rates=rates, airspeed=airspeed, notes=notes, meta=meta, rate_hz=rate_hz)

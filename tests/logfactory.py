"""Writers of small flight logs in every format heliturn reads, from one known flight.

Test-side only. :func:`synthetic_flight` makes a straight leg, a 90 deg
coordinated right turn at 35 m/s with bank up to 25 deg, and a straight leg,
starting on heading 300 deg so the turn crosses north (tests unwrapping).
Each ``write_*`` function writes that flight in one format and returns the path.

DataFlash ``.bin`` and ULog ``.ulg`` files are packed here with ``struct``
(pymavlink has no DataFlash writer; pyulog can only re-write a parsed log),
following the documented formats: ArduPilot's ``FMT`` self-describing records
(0xA3 0x95 header) and PX4's ULog file format (header, 'B' flags, 'F' format,
'A' add-subscription and 'D' data messages).
"""

from __future__ import annotations

import math
import os
import shutil
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

G = 9.80665


def m_per_deg(lat_deg: float) -> tuple[float, float]:
    """Length of one degree of latitude and of longitude [m] at ``lat_deg`` on the WGS-84 ellipsoid,
    from the standard series (independent of the radii formula heliturn's code uses)."""
    p = math.radians(lat_deg)
    lat = 111132.954 - 559.822 * math.cos(2 * p) + 1.175 * math.cos(4 * p)
    lon = 111412.84 * math.cos(p) - 93.5 * math.cos(3 * p) + 0.118 * math.cos(5 * p)
    return lat, lon
ORIGIN = (47.0, 8.0, 500.0)  # lat deg, lon deg, alt m (MSL)


@dataclass(frozen=True)
class Flight:
    """Truth at ``rate_hz``: SI units, NED about ORIGIN, angles in rad (psi unwrapped)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    vn: np.ndarray
    ve: np.ndarray
    vd: np.ndarray
    phi: np.ndarray
    theta: np.ndarray
    psi: np.ndarray
    p: np.ndarray
    q: np.ndarray
    r: np.ndarray
    airspeed: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray

    speed_mps = 35.0
    bank_peak_deg = 25.0
    heading_change_deg = 90.0
    heading0_deg = 300.0


def synthetic_flight(rate_hz: float = 50.0, straight_s: float = 8.0, ramp_s: float = 3.0,
                     theta_deg: float = 2.0) -> Flight:
    """The known flight. Heading changes by exactly 90 deg (hold time solved for)."""
    v = Flight.speed_mps
    phi_max = math.radians(Flight.bank_peak_deg)
    # heading change during one smooth ramp 0 -> phi_max
    s = np.linspace(0.0, ramp_s, 2001)
    ramp_phi = phi_max * 0.5 * (1 - np.cos(np.pi * s / ramp_s))
    ramp_dpsi = np.trapezoid(G * np.tan(ramp_phi) / v, s)
    hold_s = (math.radians(Flight.heading_change_deg) - 2 * ramp_dpsi) / (G * math.tan(phi_max) / v)
    total = 2 * straight_s + 2 * ramp_s + hold_s
    fine = np.arange(0.0, total + 1e-9, 0.001)

    def bank(tt):
        a, b = straight_s, straight_s + ramp_s
        c, d = b + hold_s, b + hold_s + ramp_s
        out = np.zeros_like(tt)
        m = (tt >= a) & (tt < b)
        out[m] = phi_max * 0.5 * (1 - np.cos(np.pi * (tt[m] - a) / ramp_s))
        out[(tt >= b) & (tt < c)] = phi_max
        m = (tt >= c) & (tt < d)
        out[m] = phi_max * 0.5 * (1 + np.cos(np.pi * (tt[m] - c) / ramp_s))
        return out

    phi_f = bank(fine)
    psi_f = math.radians(Flight.heading0_deg) + np.concatenate(
        [[0.0], np.cumsum(0.5 * (np.tan(phi_f[1:]) + np.tan(phi_f[:-1])) * G / v * 0.001)])
    x_f = np.concatenate([[0.0], np.cumsum(v * 0.5 * (np.cos(psi_f[1:]) + np.cos(psi_f[:-1])) * 0.001)])
    y_f = np.concatenate([[0.0], np.cumsum(v * 0.5 * (np.sin(psi_f[1:]) + np.sin(psi_f[:-1])) * 0.001)])
    t = np.arange(0.0, total, 1.0 / rate_hz)
    phi = np.interp(t, fine, phi_f)
    psi = np.interp(t, fine, psi_f)
    x, y = np.interp(t, fine, x_f), np.interp(t, fine, y_f)
    theta = np.full_like(t, math.radians(theta_deg))
    phi_dot = np.interp(t, fine, np.gradient(phi_f, fine))
    psi_dot = G * np.tan(phi) / v
    p = phi_dot - psi_dot * np.sin(theta)
    q = psi_dot * np.sin(phi) * np.cos(theta)
    r = psi_dot * np.cos(phi) * np.cos(theta)
    z = np.zeros_like(t)
    lat = ORIGIN[0] + x / m_per_deg(ORIGIN[0])[0]
    lon = ORIGIN[1] + y / m_per_deg(ORIGIN[0])[1]
    return Flight(t=t, x=x, y=y, z=z, vn=v * np.cos(psi), ve=v * np.sin(psi), vd=np.zeros_like(t),
                  phi=phi, theta=theta, psi=psi, p=p, q=q, r=r, airspeed=np.full_like(t, v),
                  lat_deg=lat, lon_deg=lon, alt_m=ORIGIN[2] - z)


def _every(flight: Flight, rate_hz: float) -> np.ndarray:
    """Indices of ``flight`` samples at ``rate_hz``."""
    step = max(1, int(round((1.0 / rate_hz) / (flight.t[1] - flight.t[0]))))
    return np.arange(0, flight.t.size, step)


def _wrap360(deg):
    return np.mod(deg, 360.0)


def _wrap180(rad):
    return (rad + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------- MAVLink tlog

def _mav():
    from pymavlink.dialects.v20 import common

    class _Sink:
        def write(self, _b):  # pymavlink wants a file-like; we pack by hand
            pass
    return common, common.MAVLink(_Sink(), srcSystem=1, srcComponent=1)


def _euler_to_quat(phi, theta, psi):
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def write_tlog(path: str | os.PathLike, flight: Flight, kind: str = "telemetry",
               rate_hz: float = 10.0, epoch_s: float = 1.7e9, omit: tuple[str, ...] = ()) -> Path:
    """A MAVLink 2 ``.tlog`` (8-byte big-endian usec timestamp + packet per message).

    ``kind="telemetry"``: HEARTBEAT, ATTITUDE, GLOBAL_POSITION_INT, VFR_HUD.
    ``kind="hil"``: HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, HIL_ACTUATOR_CONTROLS
    (what heliturn's simulator writes). Message types in ``omit`` are not written.
    """
    common, mav = _mav()
    path = Path(path)
    out = bytearray()

    def put(t_s, msg):
        if msg.get_type() in omit:
            return
        out.extend(struct.pack(">Q", int(round((epoch_s + t_s) * 1e6))))
        out.extend(msg.pack(mav))

    f = flight
    for n, i in enumerate(_every(f, rate_hz)):
        t = float(f.t[i])
        boot_ms = int(round(t * 1000)) + 5000
        if kind == "telemetry":
            if n % int(rate_hz) == 0:
                put(t, common.MAVLink_heartbeat_message(4, 3, 0, 0, 0, 3))
            put(t, common.MAVLink_attitude_message(boot_ms, f.phi[i], f.theta[i], _wrap180(f.psi[i]),
                                                   f.p[i], f.q[i], f.r[i]))
            put(t + 0.001, common.MAVLink_global_position_int_message(
                boot_ms, int(round(f.lat_deg[i] * 1e7)), int(round(f.lon_deg[i] * 1e7)),
                int(round(f.alt_m[i] * 1000)), int(round(-f.z[i] * 1000)),
                int(round(f.vn[i] * 100)), int(round(f.ve[i] * 100)), int(round(f.vd[i] * 100)),
                int(round(_wrap360(math.degrees(f.psi[i])) * 100)) % 36000))
            put(t + 0.002, common.MAVLink_vfr_hud_message(
                f.airspeed[i], math.hypot(f.vn[i], f.ve[i]),
                int(round(_wrap360(math.degrees(f.psi[i])))) % 360, 50, f.alt_m[i], -f.vd[i]))
        elif kind == "hil":
            usec = int(round(t * 1e6)) + 5_000_000
            put(t, common.MAVLink_hil_sensor_message(usec, 0, 0, -G, f.p[i], f.q[i], f.r[i],
                                                     0.2, 0, 0.4, 950.0, 0, 0, 20.0, 0x1FFF))
            put(t, common.MAVLink_hil_gps_message(
                usec, 3, int(round(f.lat_deg[i] * 1e7)), int(round(f.lon_deg[i] * 1e7)),
                int(round(f.alt_m[i] * 1000)), 100, 100, int(round(math.hypot(f.vn[i], f.ve[i]) * 100)),
                int(round(f.vn[i] * 100)), int(round(f.ve[i] * 100)), int(round(f.vd[i] * 100)),
                int(round(_wrap360(math.degrees(f.psi[i])) * 100)) % 36000, 10))
            put(t, common.MAVLink_hil_state_quaternion_message(
                usec, _euler_to_quat(f.phi[i], f.theta[i], f.psi[i]), f.p[i], f.q[i], f.r[i],
                int(round(f.lat_deg[i] * 1e7)), int(round(f.lon_deg[i] * 1e7)),
                int(round(f.alt_m[i] * 1000)), int(round(f.vn[i] * 100)), int(round(f.ve[i] * 100)),
                int(round(f.vd[i] * 100)), int(round(f.airspeed[i] * 100)),
                int(round(f.airspeed[i] * 100)), 0, 0, 1000))
            put(t, common.MAVLink_hil_actuator_controls_message(usec, [0.1] * 16, 0, 1))
        else:
            raise ValueError(f"unknown tlog kind {kind!r}")
    path.write_bytes(bytes(out))
    return path


# --------------------------------------------------------------------------- DataFlash

_DF_STRUCT = {"b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d",
              "n": "4s", "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I",
              "L": "i", "M": "B", "q": "q", "Q": "Q"}
_DF_MULT = {"c": 100.0, "C": 100.0, "e": 100.0, "E": 100.0, "L": 1e7}


def _df_messages(flight: Flight, variant: str, ekf: bool, att_roll_offset_deg: float):
    """[(name, fmt, columns, rows)] for one DataFlash log; rows are tuples of SI-ish values."""
    f = flight
    old = variant == "old"
    tkey = "TimeMS" if old else "TimeUS"
    tfmt = "I" if old else "Q"
    tscale = 1e3 if old else 1e6
    boot = 20.0  # s since boot at the first sample
    msgs = []
    i_att = _every(f, 25.0)
    i_gps = _every(f, 5.0)

    def ts(i):
        return int(round((f.t[i] + boot) * tscale))

    deg = np.degrees
    if old:
        att_cols, att_fmt = [tkey, "Roll", "Pitch", "Yaw", "ErrRP", "ErrYaw"], tfmt + "ccCcc"
        att_rows = [(ts(i), deg(f.phi[i]) + att_roll_offset_deg, deg(f.theta[i]),
                     _wrap360(deg(f.psi[i])), 0.0, 0.0) for i in i_att]
    else:
        att_cols = [tkey, "DesRoll", "Roll", "DesPitch", "Pitch", "DesYaw", "Yaw", "ErrRP", "ErrYaw"]
        att_fmt = tfmt + "ffffffff"  # current ArduPilot logs ATT as floats
        att_rows = [(ts(i), 0.0, deg(f.phi[i]) + att_roll_offset_deg, 0.0, deg(f.theta[i]), 0.0,
                     _wrap360(deg(f.psi[i])), 0.0, 0.0) for i in i_att]
    msgs.append(("ATT", att_fmt, att_cols, att_rows))
    if old:
        gps_cols = ["Status", tkey, "Week", "NSats", "HDop", "Lat", "Lng", "RelAlt", "Alt"]
        gps_fmt = "B" + tfmt + "HBcLLff"
        gps_rows = [(3, ts(i), 2000, 12, 0.8, f.lat_deg[i], f.lon_deg[i], -f.z[i], f.alt_m[i])
                    for i in i_gps]
    else:
        gps_cols = [tkey, "I", "Status", "GMS", "GWk", "NSats", "HDop", "Lat", "Lng", "Alt",
                    "Spd", "GCrs", "VZ", "Yaw", "U"]
        gps_fmt = tfmt + "BBIHBcLLeffffB"
        gps_rows = [(ts(i), 0, 3, 0, 2000, 12, 0.8, f.lat_deg[i], f.lon_deg[i], f.alt_m[i],
                     math.hypot(f.vn[i], f.ve[i]), _wrap360(deg(math.atan2(f.ve[i], f.vn[i]))),
                     f.vd[i], 0.0, 1) for i in i_gps]
    msgs.append(("GPS", gps_fmt, gps_cols, gps_rows))
    if not old:
        msgs.append(("POS", tfmt + "LLfff", [tkey, "Lat", "Lng", "Alt", "RelHomeAlt", "RelOriginAlt"],
                     [(ts(i), f.lat_deg[i], f.lon_deg[i], f.alt_m[i], -f.z[i], -f.z[i]) for i in i_att]))
        msgs.append(("IMU", tfmt + "BffffffIIfBBHH",
                     [tkey, "I", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ", "EG", "EA", "T",
                      "GH", "AH", "GHz", "AHz"],
                     [(ts(i), 0, f.p[i], f.q[i], f.r[i], 0.0, 0.0, -G, 0, 0, 25.0, 1, 1, 400, 400)
                      for i in i_att]))
    if ekf:
        if old:
            name, cols = "EKF1", [tkey, "Roll", "Pitch", "Yaw", "VN", "VE", "VD", "PN", "PE", "PD",
                                  "GX", "GY", "GZ"]
            fmt = tfmt + "ccCffffffccc"
        else:
            name, cols = "XKF1", [tkey, "C", "Roll", "Pitch", "Yaw", "VN", "VE", "VD", "dPD", "PN",
                                  "PE", "PD", "GX", "GY", "GZ", "OH"]
            fmt = tfmt + "BccCfffffffffff"
        rows = []
        for i in i_att:
            row = [ts(i)] + ([] if old else [0]) + [
                deg(f.phi[i]), deg(f.theta[i]), _wrap360(deg(f.psi[i])), f.vn[i], f.ve[i], f.vd[i]]
            row += ([] if old else [0.0]) + [f.x[i] + 12.0, f.y[i] - 7.0, f.z[i] - 3.0, 0.0, 0.0, 0.0]
            row += [] if old else [0.0]
            rows.append(tuple(row))
        msgs.append((name, fmt, cols, rows))
    return msgs


def write_dataflash(path: str | os.PathLike, flight: Flight, variant: str = "modern",
                    text: bool = False, ekf: bool = True, att_roll_offset_deg: float = 0.0,
                    omit: tuple[str, ...] = ()) -> Path:
    """An ArduPilot DataFlash log, binary ``.bin`` (``text=False``) or text ``.log``.

    ``variant="modern"``: TimeUS, ATT with DesRoll, GPS with Spd/GCrs/VZ, POS, IMU, XKF1.
    ``variant="old"`` (ArduCopter 3.x style): TimeMS, ATT without DesRoll, GPS with
    Lat/Lng/RelAlt and no Spd/VZ, EKF1 instead of NKF1/XKF1, no POS/IMU.
    ``att_roll_offset_deg`` biases ATT.Roll only, so a test can tell which source was used.
    Message types in ``omit`` are not written.
    """
    path = Path(path)
    msgs = [m for m in _df_messages(flight, variant, ekf, att_roll_offset_deg) if m[0] not in omit]
    fmt_fmt, fmt_cols = "BBnNZ", "Type,Length,Name,Format,Columns"
    if text:
        lines = [f"FMT, 128, 89, FMT, {fmt_fmt}, {fmt_cols}"]
        for k, (name, fmt, cols, _rows) in enumerate(msgs):
            length = 3 + struct.calcsize("<" + "".join(_DF_STRUCT[c] for c in fmt))
            lines.append(f"FMT, {129 + k}, {length}, {name}, {fmt}, {','.join(cols)}")
        events = []
        for name, fmt, cols, rows in msgs:
            for row in rows:
                vals = []
                for c, v in zip(fmt, row):
                    vals.append(f"{v:.7f}" if c == "L" else (f"{v:.6g}" if isinstance(v, float) else str(v)))
                events.append((row[cols.index("TimeUS" if "TimeUS" in cols else "TimeMS")],
                               f"{name}, " + ", ".join(vals)))
        events.sort(key=lambda e: e[0])
        path.write_text("\n".join(lines + [e[1] for e in events]) + "\n")
        return path
    out = bytearray()

    def rec(mtype, sfmt, values):
        out.extend(b"\xa3\x95" + bytes([mtype]) + struct.pack("<" + sfmt, *values))

    fmt_struct = "".join(_DF_STRUCT[c] for c in fmt_fmt)
    rec(0x80, fmt_struct, (0x80, 89, b"FMT", fmt_fmt.encode(), fmt_cols.encode()))
    events = []
    for k, (name, fmt, cols, rows) in enumerate(msgs):
        mtype = 129 + k
        sfmt = "".join(_DF_STRUCT[c] for c in fmt)
        length = 3 + struct.calcsize("<" + sfmt)
        rec(0x80, fmt_struct, (mtype, length, name.encode(), fmt.encode(), ",".join(cols).encode()))
        tcol = cols.index("TimeUS" if "TimeUS" in cols else "TimeMS")
        for row in rows:
            vals = []
            for c, v in zip(fmt, row):
                if c in _DF_MULT:
                    vals.append(int(round(v * _DF_MULT[c])))
                elif c in "fd":
                    vals.append(float(v))
                elif c in "nNZ":
                    vals.append(v if isinstance(v, bytes) else str(v).encode())
                else:
                    vals.append(int(v))
            events.append((row[tcol], mtype, sfmt, vals))
    events.sort(key=lambda e: (e[0], e[1]))
    for _t, mtype, sfmt, vals in events:
        rec(mtype, sfmt, vals)
    path.write_bytes(bytes(out))
    return path


def write_mavlogdump_csvs(bin_path: str | os.PathLike, out_dir: str | os.PathLike,
                          types: tuple[str, ...] = ("ATT", "GPS", "XKF1", "POS")) -> list[Path]:
    """Run pymavlink's ``mavlogdump.py --format csv --types T`` once per type (one CSV each).

    Types absent from the log are skipped. Uses the installed script next to the
    interpreter; raises FileNotFoundError if it is not installed.
    """
    script = Path(sys.executable).with_name("mavlogdump.py")
    if not script.exists():
        found = shutil.which("mavlogdump.py")
        if found is None:
            raise FileNotFoundError("mavlogdump.py is not installed")
        script = Path(found)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for mtype in types:
        res = subprocess.run([sys.executable, str(script), "--format", "csv", "--types", mtype,
                              str(bin_path)], capture_output=True, text=True, check=False)
        if res.returncode != 0 or "," not in res.stdout:
            continue
        p = out_dir / f"{mtype}.csv"
        p.write_text(res.stdout)
        paths.append(p)
    return paths


# --------------------------------------------------------------------------- ULog

_ULOG_TYPES = {"uint64_t": "Q", "float": "f", "uint8_t": "B", "bool": "B", "double": "d", "int32_t": "i"}


def write_ulog(path: str | os.PathLike, flight: Flight, rate_hz: float = 25.0) -> Path:
    """A minimal PX4 ULog (v1) with vehicle_attitude, vehicle_local_position, vehicle_angular_velocity.

    Hand-packed with struct after the ULog file-format spec (pyulog cannot write a log
    from scratch). Timestamps in us since boot.
    """
    f = flight
    topics = {
        "vehicle_attitude": [("uint64_t", "timestamp"), ("float[4]", "q")],
        "vehicle_local_position": [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"),
                                   ("float", "z"), ("float", "vx"), ("float", "vy"), ("float", "vz"),
                                   ("double", "ref_lat"), ("double", "ref_lon"), ("float", "ref_alt")],
        "vehicle_angular_velocity": [("uint64_t", "timestamp"), ("float[3]", "xyz")],
    }
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))

    def msg(kind, payload):
        out.extend(struct.pack("<HB", len(payload), ord(kind)) + payload)

    msg("B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
    for name, fields in topics.items():
        msg("F", (name + ":" + "".join(f"{t} {n};" for t, n in fields)).encode())
    for k, name in enumerate(topics):
        msg("A", struct.pack("<BH", 0, k) + name.encode())

    def pack(fields, values):
        b = bytearray()
        for (t, _n), v in zip(fields, values):
            base = t.split("[")[0]
            code = _ULOG_TYPES[base]
            if "[" in t:
                b.extend(struct.pack("<" + code * len(v), *v))
            else:
                b.extend(struct.pack("<" + code, v))
        return bytes(b)

    for i in _every(f, rate_hz):
        us = int(round(f.t[i] * 1e6)) + 3_000_000
        msg("D", struct.pack("<H", 0) + pack(topics["vehicle_attitude"],
                                              [us, _euler_to_quat(f.phi[i], f.theta[i], f.psi[i])]))
        msg("D", struct.pack("<H", 1) + pack(topics["vehicle_local_position"],
                                              [us, f.x[i], f.y[i], f.z[i], f.vn[i], f.ve[i], f.vd[i],
                                               ORIGIN[0], ORIGIN[1], ORIGIN[2]]))
        msg("D", struct.pack("<H", 2) + pack(topics["vehicle_angular_velocity"],
                                              [us, [f.p[i], f.q[i], f.r[i]]]))
    path = Path(path)
    path.write_bytes(bytes(out))
    return path


# --------------------------------------------------------------------------- heliturn CSV

def flight_record(flight: Flight):
    """The truth as a tuning.record.FlightRecord (what a perfect reader would return)."""
    from tuning.record import FlightRecord

    f = flight
    return FlightRecord(t=f.t, x=f.x, y=f.y, z=f.z, vn=f.vn, ve=f.ve, vd=f.vd, phi=f.phi,
                        theta=f.theta, psi=f.psi, p=f.p, q=f.q, r=f.r, airspeed=f.airspeed,
                        source="synthetic", format="truth")


def write_heliturn(path: str | os.PathLike, flight: Flight) -> Path:
    """The truth in heliturn's own CSV, written by tuning.logs.write_heliturn_csv."""
    from tuning.logs import write_heliturn_csv

    return write_heliturn_csv(flight_record(flight), path)


# --------------------------------------------------------------------------- real-flying structures

class ManoeuvreBuilder:
    """A flight built manoeuvre by manoeuvre, with the structures of real flying (see issue 11):
    turns a fraction of a second apart, loops and rolls next to turns, climbing turns, ground runs.

    Attitude is composed as rotations (heading, then pitch, then bank), so loops and rolls come out
    in ZYX Euler angles with the flips a real log has (bank and heading jump by 180 deg at pitch 90).
    The velocity is along the body x axis (no sideslip, no wind); turns are coordinated
    (``psi_dot = g tan(phi) / v_h``) unless ``coordinated=False``.
    """

    def __init__(self, rate_hz: float = 25.0, speed_mps: float = 25.0, heading_deg: float = 0.0):
        self.dt = 1.0 / rate_hz
        self.v = speed_mps
        self.psi = math.radians(heading_deg)
        self.rows: list[tuple[float, float, float, float, float]] = []  # psi, theta, phi, speed, gamma

    def _add(self, psi, theta, phi, speed, gamma) -> "ManoeuvreBuilder":
        for row in zip(np.atleast_1d(psi), np.atleast_1d(theta), np.atleast_1d(phi),
                       np.broadcast_to(speed, np.shape(np.atleast_1d(psi))),
                       np.broadcast_to(gamma, np.shape(np.atleast_1d(psi)))):
            self.rows.append(tuple(float(x) for x in row))
        return self

    def _n(self, duration_s: float) -> int:
        return max(1, int(round(duration_s / self.dt)))

    def level(self, duration_s: float, bank_deg: float = 0.0, speed_mps: float | None = None,
              yaw_rate_deg_s: float = 0.0) -> "ManoeuvreBuilder":
        n = self._n(duration_s)
        psi = self.psi + math.radians(yaw_rate_deg_s) * self.dt * np.arange(1, n + 1)
        self._add(psi, np.zeros(n), np.full(n, math.radians(bank_deg)), self.v if speed_mps is None else speed_mps,
                  0.0)
        self.psi = float(psi[-1])
        return self

    def turn(self, heading_change_deg: float, bank_deg: float = 30.0, ramp_s: float = 1.5,
             climb_deg: float = 0.0, coordinated: bool = True, bump_deg: float = 0.0) -> "ManoeuvreBuilder":
        """A turn of exactly ``heading_change_deg``: bank ramps (raised cosine), a hold solved for, ramps down.
        ``bump_deg`` adds a second bank lobe of that height after the main one (a double-peaked turn)."""
        s = math.copysign(1.0, heading_change_deg)
        phi_max = math.radians(abs(bank_deg))
        vh = self.v * math.cos(math.radians(climb_deg))
        ramp = phi_max * 0.5 * (1 - np.cos(np.pi * np.arange(1, self._n(ramp_s) + 1) / self._n(ramp_s)))
        rate_of = (lambda ph: G * np.tan(ph) / vh) if coordinated else (lambda ph: 0.0 * ph)
        dpsi_ramps = 2 * float(np.sum(rate_of(ramp))) * self.dt
        hold_rate = float(rate_of(np.array(phi_max)))
        bump = np.zeros(0)
        if bump_deg:
            k = self._n(2.0)
            dip = phi_max - (phi_max - math.radians(bump_deg)) * np.sin(np.pi * np.arange(1, k + 1) / k)
            bump = dip
        n_hold = max(1, int(round((math.radians(abs(heading_change_deg)) - dpsi_ramps
                                   - float(np.sum(rate_of(bump))) * self.dt) / max(hold_rate, 1e-9) / self.dt)))
        if not coordinated:
            n_hold = self._n(4.0)
        half = n_hold // 2
        phi = np.concatenate([ramp, np.full(half, phi_max), bump, np.full(n_hold - half, phi_max), ramp[::-1]])
        psi = self.psi + s * np.cumsum(rate_of(phi)) * self.dt
        self._add(psi, np.full(phi.size, math.radians(climb_deg)), s * phi, self.v, math.radians(climb_deg))
        self.psi = float(psi[-1])
        return self

    def _rotations(self, duration_s: float, axis: str) -> "ManoeuvreBuilder":
        from scipy.spatial.transform import Rotation

        n = self._n(duration_s)
        ang = 2 * np.pi * np.arange(1, n + 1) / n
        rot = Rotation.from_euler("z", self.psi) * Rotation.from_euler(axis, ang[:, None])
        psi, theta, phi = rot.as_euler("ZYX").T
        fwd = rot.apply([1.0, 0.0, 0.0])
        gamma = np.arcsin(np.clip(-fwd[:, 2], -1, 1))
        self._add(psi, theta, phi, self.v, gamma)
        self.psi = float(psi[-1])
        return self

    def loop(self, duration_s: float = 6.0) -> "ManoeuvreBuilder":
        """An inside loop (nose up through 360 deg), heading kept."""
        return self._rotations(duration_s, "y")

    def roll(self, duration_s: float = 3.0) -> "ManoeuvreBuilder":
        """An aileron roll through 360 deg, heading and altitude kept."""
        return self._rotations(duration_s, "x")

    def flight(self) -> Flight:
        a = np.array(self.rows)
        psi, theta, phi, speed, gamma = a.T
        psi = np.unwrap(psi)
        n = psi.size
        t = np.arange(n) * self.dt
        # velocity along the body x axis: past the vertical of a loop the Euler heading has flipped
        # with the horizontal direction of flight, so the track is the Euler heading throughout
        vh = speed * np.cos(gamma)
        vn, ve, vd = vh * np.cos(psi), vh * np.sin(psi), -speed * np.sin(gamma)
        x = np.concatenate([[0.0], np.cumsum(vn[:-1] * self.dt)])
        y = np.concatenate([[0.0], np.cumsum(ve[:-1] * self.dt)])
        z = -300.0 + np.concatenate([[0.0], np.cumsum(vd[:-1] * self.dt)])
        uphi = np.unwrap(phi)
        phid, thd, psid = (np.gradient(a_, t) for a_ in (uphi, theta, psi))
        p = phid - psid * np.sin(theta)
        q = thd * np.cos(phi) + psid * np.sin(phi) * np.cos(theta)
        r = -thd * np.sin(phi) + psid * np.cos(phi) * np.cos(theta)
        lat = ORIGIN[0] + x / m_per_deg(ORIGIN[0])[0]
        lon = ORIGIN[1] + y / m_per_deg(ORIGIN[0])[1]
        wrapped_phi = (phi + math.pi) % (2 * math.pi) - math.pi
        return Flight(t=t, x=x, y=y, z=z, vn=vn, ve=ve, vd=vd, phi=wrapped_phi, theta=theta, psi=psi, p=p, q=q,
                      r=r, airspeed=speed.copy(), lat_deg=lat, lon_deg=lon, alt_m=ORIGIN[2] - z)

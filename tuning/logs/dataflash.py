"""ArduPilot DataFlash logs: binary ``.bin`` and text ``.log``, via pymavlink's DFReader.

Message tables (``{type: {field: array}}``) are turned into a FlightRecord by
:func:`record_from_tables`, which the mavlogdump-CSV reader shares. Sources, in
order of preference (the ones used are written into ``notes``):

* attitude: XKF1, NKF1, EKF1 (EKF; Roll/Pitch/Yaw deg), then ATT, then AHR2
* position: POS (Lat/Lng/Alt), then the EKF message's PN/PE/PD, then GPS
  (Lat/Lng/Alt, or RelAlt on old firmware; only samples with Status >= 3)
* velocity: the EKF message's VN/VE/VD, then GPS Spd/GCrs/VZ, else derived
  from the positions
* rates: IMU GyrX/GyrY/GyrZ (rad/s), else the EKF's GX/GY/GZ are *not* used
  (they are gyro biases), else derived from the attitude
* airspeed: ARSP.Airspeed

Times: ``TimeUS`` [us] or, on ArduCopter/ArduPlane 3.x, ``TimeMS`` [ms]; if a
used message has neither, DFReader's own clock (``_timestamp``) is used for all.
Multi-instance messages (GPS ``I``, XKF1 ``C``, IMU ``I``) keep the lowest instance.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections import defaultdict

import numpy as np

from tuning.logs.common import Stream, quiet, assemble_record, geodetic_stream, local_stream
from tuning.record import FlightRecord, LogFormatError

EKF_TYPES = ("XKF1", "NKF1", "EKF1")
ATT_TYPES = EKF_TYPES + ("ATT", "AHR2")
WANTED = ATT_TYPES + ("POS", "GPS", "IMU", "ARSP")
DF_HEAD = b"\xa3\x95"
MAX_MESSAGES = 20_000_000

Tables = dict[str, dict[str, np.ndarray]]


def looks_like_dataflash_bin(head: bytes) -> bool:
    """True when the bytes start with a DataFlash FMT record."""
    return head[:3] == DF_HEAD + b"\x80"


def looks_like_dataflash_text(head: bytes) -> bool:
    """True when the text has a DataFlash ``FMT,`` line near its start."""
    return b"FMT," in head[:8000] and (head.startswith(b"FMT") or b"\nFMT," in head[:8000])


def _clean_text_copy(path: str, notes: list[str]) -> str | None:
    """Path of a temporary copy without undecodable lines, or None if the text is clean.

    DFReader_text stops with UnicodeDecodeError at the first corrupt byte; dropping
    those lines keeps the rest of the log readable.
    """
    with open(path, "rb") as fh:
        raw = fh.read()
    try:
        raw.decode("utf-8")
        return None
    except UnicodeDecodeError:
        pass
    good, dropped = [], 0
    for line in raw.split(b"\n"):
        try:
            line.decode("utf-8")
            good.append(line)
        except UnicodeDecodeError:
            dropped += 1
    fd, tmp = tempfile.mkstemp(suffix=".log", prefix="heliturn_df_")
    with os.fdopen(fd, "wb") as fh:
        fh.write(b"\n".join(good))
    notes.append(f"dropped {dropped} undecodable (corrupt) lines")
    return tmp


def read_tables(path: str, text: bool, notes: list[str] | None = None) -> Tables:
    """Read the wanted message types of a DataFlash log into column arrays."""
    from pymavlink import DFReader

    if os.path.getsize(path) == 0:
        raise LogFormatError(f"{path}: empty file")
    notes = [] if notes is None else notes
    rows: dict[str, list[dict]] = defaultdict(list)
    tmp = _clean_text_copy(path, notes) if text else None
    try:
        with quiet():
            reader = (DFReader.DFReader_text if text else DFReader.DFReader_binary)(tmp or path)
            for _ in range(MAX_MESSAGES):
                m = reader.recv_match(type=list(WANTED))
                if m is None:
                    break
                d = m.to_dict()
                d["_timestamp"] = float(getattr(m, "_timestamp", math.nan))
                rows[m.get_type()].append(d)
    except LogFormatError:
        raise
    except Exception as exc:  # DFReader raises assorted errors on garbage; name the cause
        kind = "text" if text else "binary"
        msg = str(exc).splitlines()[0] if str(exc) else ""
        raise LogFormatError(f"{path}: not a readable DataFlash {kind} log "
                             f"({type(exc).__name__}: {msg})") from None
    finally:
        if tmp is not None:
            os.unlink(tmp)
    return {k: _columns(v) for k, v in rows.items()}


def _columns(rows: list[dict]) -> dict[str, np.ndarray]:
    keys = [k for k in rows[0] if k != "mavpackettype"]
    out = {}
    for k in keys:
        try:
            out[k] = np.array([r.get(k, math.nan) for r in rows], dtype=float)
        except (TypeError, ValueError):
            continue  # strings (e.g. names) are not needed
    return out


def _lowest_instance(table: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    for key in ("C", "I", "Core"):
        if key in table and np.isfinite(table[key]).any():
            keep = table[key] == np.nanmin(table[key])
            return {k: v[keep] for k, v in table.items()}
    return table


def _need(path: str, mtype: str, table: dict, keys: tuple[str, ...]) -> None:
    for key in keys:
        if key not in table:
            raise LogFormatError(f"{path}: {mtype} has no field {key}")


def record_from_tables(path: str, fmt: str, tables: Tables, rate_hz: float | None = None,
                       notes: list[str] | None = None) -> FlightRecord:
    """Build a FlightRecord from DataFlash message tables (see module docstring)."""
    tables = {k: _lowest_instance(v) for k, v in tables.items() if v and len(next(iter(v.values())))}
    notes = list(notes or [])
    att_type = next((k for k in ATT_TYPES if k in tables), None)
    gps = tables.get("GPS")
    if gps is not None and "Status" in gps:
        fixed = gps["Status"] >= 3
        if not fixed.any():
            notes.append("GPS has no 3D fix")
            gps = None
        else:
            gps = {k: v[fixed] for k, v in gps.items()}
    ekf = tables.get(att_type) if att_type in EKF_TYPES else next(
        (tables[k] for k in EKF_TYPES if k in tables), None)
    ekf_type = att_type if att_type in EKF_TYPES else next((k for k in EKF_TYPES if k in tables), None)
    pos_type = ("POS" if "POS" in tables else
                ekf_type if ekf is not None and "PN" in ekf else
                "GPS" if gps is not None else None)
    missing = []
    if att_type is None:
        missing.append("attitude (" + "/".join(ATT_TYPES) + ")")
    if pos_type is None:
        missing.append("position (POS/" + "/".join(EKF_TYPES) + "/GPS with 3D fix)")
    if missing:
        raise LogFormatError(f"{path}: no {' and no '.join(missing)} messages")

    used = [att_type, pos_type]
    vel_type = (ekf_type if ekf is not None and "VN" in ekf else
                "GPS" if gps is not None and "Spd" in gps and "GCrs" in gps else None)
    if vel_type:
        used.append(vel_type)
    rate_type = "IMU" if "IMU" in tables and "GyrX" in tables["IMU"] else None
    if rate_type:
        used.append(rate_type)
    if "ARSP" in tables:
        used.append("ARSP")

    def table(mtype):
        return gps if mtype == "GPS" else tables[mtype]

    own_time = all(("TimeUS" in table(k) or "TimeMS" in table(k)) for k in used)

    def times(mtype):
        tab = table(mtype)
        if own_time:
            return tab["TimeUS"] / 1e6 if "TimeUS" in tab else tab["TimeMS"] / 1e3
        return tab["_timestamp"]
    if not own_time:
        notes.append("some messages have no TimeUS/TimeMS; used DFReader's clock")

    att = tables[att_type]
    _need(path, att_type, att, ("Roll", "Pitch", "Yaw"))
    attitude = Stream(att_type, times(att_type), {"phi": np.radians(att["Roll"]),
                                                  "theta": np.radians(att["Pitch"]),
                                                  "psi": np.radians(att["Yaw"])})
    others = [k for k in ATT_TYPES if k in tables and k != att_type]
    kind = "EKF" if att_type in EKF_TYPES else "raw"
    notes.append(f"attitude from {att_type} ({kind})" +
                 (f"; also present, not used: {', '.join(others)}" if others else ""))

    meta: dict = {"dataflash_messages": {k: int(len(next(iter(v.values())))) for k, v in tables.items()}}
    pos = table(pos_type)
    if pos_type in EKF_TYPES:
        _need(path, pos_type, pos, ("PN", "PE", "PD"))
        position = local_stream(pos_type, times(pos_type), pos["PN"], pos["PE"], pos["PD"])
    else:
        _need(path, pos_type, pos, ("Lat", "Lng"))
        if "Alt" in pos:
            alt = pos["Alt"]
        elif "RelAlt" in pos:
            alt = pos["RelAlt"]
            notes.append(f"{pos_type} has no Alt; used RelAlt")
        else:
            raise LogFormatError(f"{path}: {pos_type} has no field Alt (nor RelAlt)")
        position = geodetic_stream(pos_type, times(pos_type), pos["Lat"], pos["Lng"], alt, meta)
    notes.append(f"position from {pos_type}")

    velocity = None
    if vel_type in EKF_TYPES:
        velocity = Stream(vel_type, times(vel_type), {"vn": ekf["VN"], "ve": ekf["VE"],
                                                      "vd": ekf.get("VD", np.zeros_like(ekf["VN"]))})
        notes.append(f"velocity from {vel_type}")
    elif vel_type == "GPS":
        crs = np.radians(gps["GCrs"])
        vd = gps["VZ"] if "VZ" in gps else None
        if vd is None:
            # Vertical speed from the GPS altitude, horizontal from Spd/GCrs.
            alt_key = "Alt" if "Alt" in gps else "RelAlt" if "RelAlt" in gps else None
            t_gps = times("GPS")
            vd = (-np.gradient(gps[alt_key], t_gps) if alt_key and t_gps.size > 1
                  else np.zeros_like(crs))
            notes.append("GPS has no VZ; vertical speed derived from GPS altitude")
        velocity = Stream("GPS", times("GPS"), {"vn": gps["Spd"] * np.cos(crs),
                                                "ve": gps["Spd"] * np.sin(crs), "vd": vd})
        notes.append("velocity from GPS Spd/GCrs")

    rates = None
    if rate_type:
        imu = tables["IMU"]
        _need(path, "IMU", imu, ("GyrX", "GyrY", "GyrZ"))
        rates = Stream("IMU", times("IMU"), {"p": imu["GyrX"], "q": imu["GyrY"], "r": imu["GyrZ"]})
        notes.append("body rates from IMU gyros")

    airspeed = None
    if "ARSP" in tables and "Airspeed" in tables["ARSP"]:
        airspeed = Stream("ARSP", times("ARSP"), {"airspeed": tables["ARSP"]["Airspeed"]})
    return assemble_record(path, fmt, attitude=attitude, position=position, velocity=velocity,
                           rates=rates, airspeed=airspeed, notes=notes, meta=meta, rate_hz=rate_hz)


def read_dataflash(path: str, text: bool | None = None, rate_hz: float | None = None) -> FlightRecord:
    """Read a DataFlash ``.bin`` (``text=False``) or ``.log`` (``text=True``; None: by content)."""
    path = str(path)
    if os.path.getsize(path) == 0:
        raise LogFormatError(f"{path}: empty file")
    with open(path, "rb") as fh:
        head = fh.read(8192)
    if text is None:
        text = not looks_like_dataflash_bin(head)
    if text and not looks_like_dataflash_text(head):
        raise LogFormatError(f"{path}: not a DataFlash text log (no FMT line at the start)")
    if not text and not looks_like_dataflash_bin(head):
        raise LogFormatError(f"{path}: not a DataFlash binary log (does not start with an FMT record)")
    notes: list[str] = []
    tables = read_tables(path, text, notes)
    if not tables:
        raise LogFormatError(f"{path}: no attitude or position messages ({', '.join(WANTED)})")
    return record_from_tables(path, "dataflash-text" if text else "dataflash-bin", tables, rate_hz,
                              notes)

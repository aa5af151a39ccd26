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

Times: each message type keeps its own time base (:class:`MessageClock`):
``TimeUS`` [us]; on ArduCopter/ArduPlane 3.x ``TimeMS`` [ms] boot time, except
that GPS ``TimeMS`` (3.1) and ``Time`` (3.0.x) are GPS time of week, so GPS
takes its boot-time field ``T`` [ms] where it has one, and a GPS time that
disagrees with the other messages' boot clock is not used. A type with no time
field of its own (ATT and IMU on ArduCopter 3.0/3.1) gets times interpolated
between the clocked messages around it, by position in the file; the notes
say so. Only for mavlogdump CSV sets (no file positions) does a missing time
field fall back to DFReader's clock (``_timestamp``) for all.
Multi-instance messages (GPS ``I``, XKF1 ``C``, IMU ``I``) keep the lowest instance.
"""

from __future__ import annotations

import functools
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
GPS_TYPES = ("GPS", "GPS2")
DF_HEAD = b"\xa3\x95"
MAX_MESSAGES = 20_000_000
GPS_WEEK_S = 604800.0
# A GPS time this far [s] from the boot time of the messages around it is on another clock.
# Interpolating by file position errs by about one message interval (< 1 s).
CLOCK_MISMATCH_S = 2.0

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


@functools.cache
def _reader_class(text: bool) -> type:
    """pymavlink's DFReader_text / DFReader_binary without DFReader's clock.

    The one place heliturn works around DFReader's time handling. pymavlink
    2.4.50's ``DFReader.init_clock`` guesses a clock from the GPS message; on
    ArduCopter 3.0.x logs GPS has ``Time`` but no ``Week``/``TimeMS``, and
    ``DFReaderClock_gps_interpolated.gps_message_arrived`` then calls
    ``_gpsTimeToTime(None, None)``: TypeError while the reader is being built.
    Where it does not fail, the clock only advances at clocked messages, so
    an ATT without a time field gets duplicate times. heliturn takes every
    time from the messages' own fields (:class:`MessageClock`), so the reader
    is built with no clock at all (``clock = None`` is DFReader's own state
    before ``init_clock``; every use of it checks for None).
    """
    from pymavlink import DFReader

    base = DFReader.DFReader_text if text else DFReader.DFReader_binary

    class _Reader(base):
        def init_clock(self):
            self.clock = None

    _Reader.__name__ = _Reader.__qualname__ = f"Unclocked{base.__name__}"
    return _Reader


def _record_starts(reader) -> np.ndarray:
    """Sorted file offsets of every record (text: line) DFReader indexed, all types."""
    offsets = reader.offsets.values() if isinstance(reader.offsets, dict) else reader.offsets
    parts = [np.asarray(o, dtype=np.int64) for o in offsets if len(o)]
    return np.sort(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)


def read_tables(path: str, text: bool, notes: list[str] | None = None) -> Tables:
    """Read the wanted message types of a DataFlash log into column arrays.

    Each table also has ``_pos``: the message's ordinal among all records of the
    file (every type, in file order), which :class:`MessageClock` interpolates
    times against for messages that have no time field.
    """
    if os.path.getsize(path) == 0:
        raise LogFormatError(f"{path}: empty file")
    notes = [] if notes is None else notes
    rows: dict[str, list[dict]] = defaultdict(list)
    tmp = _clean_text_copy(path, notes) if text else None
    try:
        with quiet():
            reader = _reader_class(text)(tmp or path)
            starts = _record_starts(reader)
            for _ in range(MAX_MESSAGES):
                m = reader.recv_match(type=list(WANTED))
                if m is None:
                    break
                d = m.to_dict()
                # reader.offset is just past this message: the last record start before it is its own.
                d["_pos"] = float(np.searchsorted(starts, reader.offset, side="left") - 1)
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


def own_clock(mtype: str, table: dict[str, np.ndarray]) -> tuple[str, np.ndarray] | None:
    """``(field, t [s])`` from a message type's own time field, or None if it has none.

    GPS prefers ``T`` (ArduCopter 3.1: boot time [ms]) over ``TimeMS`` (there:
    GPS time of week [ms]); ``Time`` is ArduCopter 3.0.x's GPS time of week [ms].
    """
    if "TimeUS" in table:
        return "TimeUS", table["TimeUS"] * 1e-6
    if mtype in GPS_TYPES and "T" in table:
        return "T", table["T"] * 1e-3
    if "TimeMS" in table:
        return "TimeMS", table["TimeMS"] * 1e-3
    if mtype in GPS_TYPES and "Time" in table:
        return "Time", table["Time"] * 1e-3
    return None


def _unwrap_week(t: np.ndarray) -> np.ndarray:
    """GPS time of week [s] made continuous across a week rollover (a drop of > half a week)."""
    if t.size < 2:
        return t
    jumps = np.concatenate([[0.0], np.where(np.diff(t) < -GPS_WEEK_S / 2, GPS_WEEK_S, 0.0)])
    return t + np.cumsum(jumps)


def _increasing(pos: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Anchors in file order, each kept only if its time is finite and later than all kept."""
    order = np.argsort(pos, kind="stable")
    pos, t = pos[order], t[order]
    keep = np.zeros(t.shape, dtype=bool)
    last = -math.inf
    for i in np.flatnonzero(np.isfinite(t)):
        if t[i] > last:
            keep[i] = True
            last = t[i]
    return pos[keep], t[keep]


class MessageClock:
    """Times [s] per message type of one DataFlash log, each type on its own time base.

    Built from all message tables (before instance or GPS-fix filtering, so that
    every clocked message is an anchor), each with a ``_pos`` column (see
    :func:`read_tables`); it adds a ``_t`` column [s] to each table, which the
    filters then carry along. The reference clock is the boot clock (``TimeUS``,
    ``TimeMS``, GPS ``T``) where any message has it, else (ArduCopter 3.0.x) the
    GPS time of week. A GPS ``TimeMS``/``Time`` is judged from the data: if it
    differs by more than ``CLOCK_MISMATCH_S`` from the boot time interpolated at
    its file position, it is GPS time of week, and GPS is timed like a message
    without a time field: ``t`` interpolated linearly in file position between
    the reference-clock messages before and after it. Messages before the first
    or after the last of those get NaN (dropped later, and counted in the note).
    """

    def __init__(self, path: str, tables: Tables, notes: list[str]):
        self.path = path
        self.notes = notes
        self.interpolated: dict[str, str] = {}  # type -> why it has no usable time field
        self._noted: set[str] = set()
        clocks = {k: own_clock(k, v) for k, v in tables.items()}
        boot = {k: c for k, c in clocks.items()
                if c is not None and not (k in GPS_TYPES and c[0] in ("TimeMS", "Time"))}
        gps_tow = {k: (c[0], _unwrap_week(c[1])) for k, c in clocks.items()
                   if c is not None and k not in boot}
        if boot:
            pos, t = self._anchors(tables, boot)
            for k, (field, t_k) in gps_tow.items():
                p_k = tables[k]["_pos"]
                inside = (p_k > pos[0]) & (p_k < pos[-1]) if pos.size > 1 else p_k < -1
                off = (float(np.median(t_k[inside] - np.interp(p_k[inside], pos, t)))
                       if inside.any() else math.nan)
                if abs(off) <= CLOCK_MISMATCH_S:
                    boot[k] = (field, t_k)
                elif math.isnan(off):
                    self.interpolated[k] = f"{k}.{field} cannot be compared with the boot clock"
                else:
                    self.interpolated[k] = (f"{k}.{field} is {off:.0f} s off the boot clock "
                                            "(GPS time of week)")
            own = boot
        else:
            own = gps_tow
            pos, t = self._anchors(tables, own)
            for k, (field, _t) in own.items():
                tow = " (GPS time of week)" if field == "Time" or "Week" in tables[k] else ""
                self.notes.append(f"times from {k}.{field}{tow}; no message has a boot time")
        gps = tables.get("GPS", {})
        if own.get("GPS", ("",))[0] == "T" and "TimeMS" in gps:
            off = float(np.nanmedian(gps["TimeMS"] - gps["T"])) * 1e-3
            self.notes.append("GPS times from GPS.T (boot time)" if abs(off) <= CLOCK_MISMATCH_S else
                              "GPS.TimeMS is GPS time of week; GPS times from GPS.T (boot time)")
        self.anchor_pos, self.anchor_t = pos, t
        for k, table in tables.items():
            if k in own:
                table["_t"] = own[k][1]
                continue
            self.interpolated.setdefault(k, f"{k} has no time field")
            if pos.size >= 2:
                inside = (table["_pos"] >= pos[0]) & (table["_pos"] <= pos[-1])
                table["_t"] = np.where(inside, np.interp(table["_pos"], pos, t), np.nan)

    @staticmethod
    def _anchors(tables: Tables, clocks: dict) -> tuple[np.ndarray, np.ndarray]:
        pos = np.concatenate([tables[k]["_pos"] for k in clocks] or [np.zeros(0)])
        t = np.concatenate([c[1] for c in clocks.values()] or [np.zeros(0)])
        return _increasing(pos, t)

    def times(self, mtype: str, table: dict[str, np.ndarray]) -> np.ndarray:
        """``t`` [s] of the rows of ``table`` (type ``mtype``, maybe filtered); notes interpolation."""
        if "_t" not in table:
            raise LogFormatError(f"{self.path}: {self.interpolated[mtype]} (TimeUS/TimeMS), and too "
                                 f"few clocked messages ({self.anchor_pos.size}) to interpolate "
                                 "between")
        t = table["_t"]
        if mtype in self.interpolated and mtype not in self._noted:
            self._noted.add(mtype)
            timed = np.isfinite(t)
            note = (f"{self.interpolated[mtype]}: times interpolated between clocked messages "
                    f"({int(timed.sum())} samples)")
            if not timed.all():
                note += (f"; {int((~timed).sum())} before the first or after the last clocked "
                         "message have no time (dropped)")
            self.notes.append(note)
        return t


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
    tables = {k: dict(v) for k, v in tables.items() if v and len(next(iter(v.values())))}
    notes = list(notes or [])
    # DataFlash files give each message's file position; mavlogdump CSV sets do not.
    clock = MessageClock(path, tables, notes) if all("_pos" in v for v in tables.values()) else None
    tables = {k: _lowest_instance(v) for k, v in tables.items()}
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

    own_time = clock is not None or all(own_clock(k, table(k)) is not None for k in used)

    def times(mtype):
        if clock is not None:
            return clock.times(mtype, table(mtype))
        return own_clock(mtype, table(mtype))[1] if own_time else table(mtype)["_timestamp"]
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

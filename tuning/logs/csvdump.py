"""CSV exports made by pymavlink's ``mavlogdump.py --format csv --types MSG``.

One flight is a *set* of files, one per message type (``ATT.csv``, ``GPS.csv``,
``XKF1.csv``, ``POS.csv`` ...), given as several paths or as a directory.
Each file has a header row whose first column is ``timestamp`` [s] and whose
other columns are the message's fields:

* from a DataFlash log: the bare field names (``TimeUS,Roll,Pitch,Yaw``); the
  message type is taken from the file name (``ATT.csv``, ``flight_ATT.csv``) or,
  failing that, guessed from the columns. The DataFlash rules of
  :mod:`tuning.logs.dataflash` then apply.
* from a tlog: ``TYPE.field`` names (``ATTITUDE.roll``); one file may hold
  several types (each row fills only its own type's cells). The tlog rules of
  :mod:`tuning.logs.tlog` then apply, with ``timestamp`` as receive time.
"""

from __future__ import annotations

import csv
import math
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from tuning.logs import dataflash, tlog
from tuning.record import FlightRecord, LogFormatError

# Fields a DataFlash table must have for the reader to use it.
REQUIRED = {"ATT": ("Roll", "Pitch", "Yaw"), "AHR2": ("Roll", "Pitch", "Yaw"),
            "XKF1": ("Roll", "Pitch", "Yaw"), "NKF1": ("Roll", "Pitch", "Yaw"),
            "EKF1": ("Roll", "Pitch", "Yaw"), "GPS": ("Lat", "Lng"), "POS": ("Lat", "Lng", "Alt"),
            "IMU": ("GyrX", "GyrY", "GyrZ"), "ARSP": ("Airspeed",)}


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def _type_from_name(path: Path) -> str | None:
    stem = path.stem.upper()
    for token in [stem] + stem.replace("-", "_").split("_")[::-1]:
        if token in REQUIRED:
            return token
    return None


def _type_from_columns(cols: list[str]) -> str | None:
    s = set(cols)
    if {"Roll", "Pitch", "Yaw", "VN"} <= s:
        return "XKF1"
    if {"Roll", "Pitch", "Yaw"} <= s:
        return "ATT"
    if {"Lat", "Lng"} <= s:
        return "GPS" if ("Status" in s or "Spd" in s or "NSats" in s) else "POS"
    if {"GyrX", "GyrY", "GyrZ"} <= s:
        return "IMU"
    return None


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError:
        raise LogFormatError(f"{path}: not a text CSV file (undecodable bytes)") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise LogFormatError(f"{path}: empty file")
    header = [c.strip() for c in rows[0]]
    if header[0] != "timestamp":
        raise LogFormatError(f"{path}: first column is {header[0]!r}, expected 'timestamp' "
                             "(a mavlogdump.py --format csv export)")
    return header, rows[1:]


def _collect_files(paths) -> list[Path]:
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            found = sorted(p.glob("*.csv"))
            if not found:
                raise LogFormatError(f"{p}: directory has no .csv files")
            files.extend(found)
        elif not p.exists():
            raise LogFormatError(f"{p}: no such file")
        else:
            files.append(p)
    if not files:
        raise LogFormatError("no CSV files given")
    return files


def read_csv_set(paths, rate_hz: float | None = None) -> FlightRecord:
    """Read a set of mavlogdump CSV files (paths and/or directories) as one flight."""
    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    files = _collect_files(paths)
    source = str(paths[0]) if len(paths) == 1 else ", ".join(str(p) for p in paths)
    df_tables: dict[str, dict[str, np.ndarray]] = {}
    mav_msgs: dict[str, list] = defaultdict(list)
    for path in files:
        header, rows = _read_csv(path)
        width = len(header)
        if any("." in c for c in header[1:]):
            for row in rows:
                row = (row + [""] * width)[:width]
                fields: dict[str, dict] = defaultdict(dict)
                for name, cell in zip(header[1:], row[1:]):
                    if cell.strip() == "" or "." not in name:
                        continue
                    mtype, field = name.split(".", 1)
                    fields[mtype][field] = _float(cell)
                for mtype, vals in fields.items():
                    mav_msgs[mtype].append((_float(row[0]), 1, vals))
            continue
        mtype = _type_from_name(path) or _type_from_columns(header[1:])
        if mtype is None:
            raise LogFormatError(f"{path}: cannot tell the message type from the file name or the "
                                 f"columns ({', '.join(header[1:6])}...)")
        for field in REQUIRED[mtype]:
            if field not in header:
                raise LogFormatError(f"{path}: column {field} missing ({mtype} needs "
                                     f"{', '.join(REQUIRED[mtype])})")
        if mtype in df_tables:
            raise LogFormatError(f"{path}: a second {mtype} file in the set")
        data = np.array([[_float(c) for c in (r + [""] * width)[:width]] for r in rows],
                        dtype=float).reshape(-1, width)
        table = {name: data[:, k] for k, name in enumerate(header) if name != "timestamp"}
        table["_timestamp"] = data[:, 0]
        df_tables[mtype] = table
    if df_tables and mav_msgs:
        raise LogFormatError(f"{source}: mixes DataFlash and tlog CSV exports")
    if mav_msgs:
        return tlog.record_from_messages(source, "mavlogdump-csv", dict(mav_msgs), 0, rate_hz)
    if not any(len(t["_timestamp"]) for t in df_tables.values()):
        raise LogFormatError(f"{source}: CSV files have a header but no data rows")
    return dataflash.record_from_tables(source, "mavlogdump-csv", df_tables, rate_hz)

"""Flight-log readers: every supported format -> one :class:`~tuning.record.FlightRecord`.

>>> rec = read_log("flight.tlog")                       # doctest: +SKIP
>>> rec = read_log(["ATT.csv", "GPS.csv", "XKF1.csv"])  # doctest: +SKIP  mavlogdump set
>>> rec = read_log("csv_dir/")                          # doctest: +SKIP  same, as a directory

The format is decided by the file's content (magic bytes / header line) and,
where the content says nothing, by its extension. Every failure is a
:class:`~tuning.record.LogFormatError` whose one-line message names the file
and the cause.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from tuning.logs import csvdump, dataflash, heliturn_csv, tlog, ulog
from tuning.logs.heliturn_csv import write_heliturn_csv
from tuning.record import FlightRecord, LogFormatError

__all__ = ["read_log", "read_logs", "flights_from_paths", "Flight", "write_heliturn_csv", "sniff_format",
           "SUPPORTED_FORMATS", "FlightRecord", "LogFormatError"]

SUPPORTED_FORMATS: dict[str, str] = {
    "tlog": "MAVLink telemetry log (.tlog, .mavlink)",
    "dataflash-bin": "ArduPilot DataFlash binary log (.bin)",
    "dataflash-text": "ArduPilot DataFlash text log (.log)",
    "mavlogdump-csv": "pymavlink mavlogdump.py --format csv export: a set of .csv files or a directory",
    "ulog": "PX4 ULog (.ulg; needs pip install heliturn[ulog])",
    "heliturn-csv": "heliturn flight-record CSV (.csv with t_s,x_m,... header)",
}

_BY_EXTENSION = {".tlog": "tlog", ".mavlink": "tlog", ".bin": "dataflash-bin",
                 ".log": "dataflash-text", ".ulg": "ulog", ".csv": "csv"}

_FOREIGN_MAGIC = ((b"\x89PNG", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
                  (b"%PDF", "a PDF document"), (b"PK\x03\x04", "a ZIP archive"),
                  (b"\x1f\x8b", "a gzip archive"), (b"GIF8", "a GIF image"),
                  (b"\x7fELF", "an executable"))


def sniff_format(head: bytes) -> str | None:
    """Format name from a file's first bytes (8 KiB suffice), or None if unrecognised."""
    if ulog.looks_like_ulog(head):
        return "ulog"
    if dataflash.looks_like_dataflash_bin(head):
        return "dataflash-bin"
    if tlog.looks_like_tlog(head):
        return "tlog"
    if dataflash.looks_like_dataflash_text(head):
        return "dataflash-text"
    if heliturn_csv.looks_like_heliturn_csv(head):
        return "heliturn-csv"
    first = head.lstrip().split(b"\n", 1)[0]
    if first.startswith(b"timestamp,"):
        return "mavlogdump-csv"
    return None


def _describe(head: bytes) -> str:
    for magic, what in _FOREIGN_MAGIC:
        if head.startswith(magic):
            return what
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return "binary data of unknown format"
    first = text.strip().splitlines()[0][:40] if text.strip() else ""
    return f"text starting {first!r}"


def _read_one(path: Path, rate_hz: float | None) -> FlightRecord:
    if path.is_dir():
        return csvdump.read_csv_set([path], rate_hz=rate_hz)
    if not path.exists():
        raise LogFormatError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise LogFormatError(f"{path}: empty file")
    with open(path, "rb") as fh:
        head = fh.read(8192)
    by_content = sniff_format(head)
    by_ext = _BY_EXTENSION.get(path.suffix.lower())
    if by_content is None:
        expected = (SUPPORTED_FORMATS.get(by_ext, "CSV (heliturn or mavlogdump)") if by_ext
                    else "supported flight log")
        raise LogFormatError(f"{path}: not a {expected}: content is {_describe(head)}")
    fmt = by_content
    src = str(path)
    if fmt == "tlog":
        rec = tlog.read_tlog(src, rate_hz=rate_hz)
    elif fmt == "dataflash-bin":
        rec = dataflash.read_dataflash(src, text=False, rate_hz=rate_hz)
    elif fmt == "dataflash-text":
        rec = dataflash.read_dataflash(src, text=True, rate_hz=rate_hz)
    elif fmt == "ulog":
        rec = ulog.read_ulog(src, rate_hz=rate_hz)
    elif fmt == "heliturn-csv":
        rec = heliturn_csv.read_heliturn_csv(src)
    else:
        rec = csvdump.read_csv_set([path], rate_hz=rate_hz)
    if by_ext not in (None, "csv") and by_ext != fmt:
        rec.notes.append(f"extension {path.suffix} but content is {fmt}; read as {fmt}")
    return rec


def read_log(path_or_paths: str | os.PathLike | Iterable[str | os.PathLike],
             rate_hz: float | None = None) -> FlightRecord:
    """Read one flight from a log file, a directory of mavlogdump CSVs, or a set of CSV paths.

    Parameters
    ----------
    path_or_paths : one path, or several paths that together are one flight
        (mavlogdump CSV files, one per message type).
    rate_hz : None keeps the attitude stream's own time base (decimated to
        <= 50 Hz); a number resamples everything onto a uniform grid [Hz].

    Raises
    ------
    LogFormatError
        Whatever goes wrong; the message names the file and the cause.
    """
    if isinstance(path_or_paths, (str, os.PathLike)):
        paths = [Path(path_or_paths)]
    else:
        paths = [Path(p) for p in path_or_paths]
    if not paths:
        raise LogFormatError("read_log: no path given")
    label = str(paths[0]) if len(paths) == 1 else ", ".join(map(str, paths))
    try:
        if len(paths) == 1:
            return _read_one(paths[0], rate_hz)
        bad = [p for p in paths if not (p.is_dir() or p.suffix.lower() == ".csv")]
        if bad:
            raise LogFormatError(f"{bad[0]}: several paths make one flight only as a set of "
                                 "mavlogdump CSV files (.csv or directories)")
        return csvdump.read_csv_set(paths, rate_hz=rate_hz)
    except LogFormatError:
        raise
    except Exception as exc:  # a library failing deep inside: one line, file named
        msg = str(exc).splitlines()[0] if str(exc) else ""
        raise LogFormatError(f"{label}: could not be read ({type(exc).__name__}: {msg})") from exc


def read_logs(paths: Iterable[str | os.PathLike], rate_hz: float | None = None) -> list[FlightRecord]:
    """One FlightRecord per flight of :func:`flights_from_paths` (folders and CSV sets grouped)."""
    return [read_log(f.paths, rate_hz=rate_hz) for f in flights_from_paths(paths)]


# Message types a mavlogdump export is named after (``NAME_att.csv``, ``NAME-GLOBAL_POSITION_INT.csv``,
# ``ATT.csv``): DataFlash names and the MAVLink messages heliturn reads. A CSV file whose name ends in
# none of them is a flight of its own.
_CSV_MESSAGE_TYPES = tuple(sorted({
    *csvdump.REQUIRED, "BARO", "CTUN", "NTUN", "RCIN", "RCOU", "MODE", "MSG", "VIBE", "BAT", "CURR", "PARM",
    "GPA", "MAG", "RATE", "PSC", "CMD", "EV", "ERR", "XKF2", "XKF3", "XKF4", "NKF2", "NKF3", "NKF4", "EKF2",
    "EKF3", "EKF4", "AOA", "TECS", "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED", "VFR_HUD", "GPS_RAW_INT", "RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "HEARTBEAT",
    "SYS_STATUS", "HIL_STATE_QUATERNION", "HIL_GPS", "HIL_SENSOR", "SERVO_OUTPUT_RAW", "RC_CHANNELS"},
    key=len, reverse=True))


@dataclass(frozen=True)
class Flight:
    """One flight to read: a single log file, or the mavlogdump CSV files of one flight."""

    label: str
    paths: tuple[Path, ...]


def _csv_stem(path: Path) -> str | None:
    """The flight name of a mavlogdump CSV file (``NAME`` of ``NAME_att.csv``; ``""`` for ``ATT.csv``),
    or None when its name ends in no message type."""
    stem = path.stem
    upper = stem.upper()
    for mtype in _CSV_MESSAGE_TYPES:
        if upper == mtype:
            return ""
        for sep in ("_", "-", "."):
            if upper.endswith(sep + mtype):
                return stem[: -len(mtype) - 1]
    return None


def _is_heliturn_csv(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return heliturn_csv.looks_like_heliturn_csv(fh.read(8192))
    except OSError:
        return False


def _group(files: list[Path], folder: Path | None) -> list[Flight]:
    """Files -> flights: CSV exports sharing a folder and a flight name are one flight, the rest one each."""
    groups: dict[tuple, list[Path]] = {}
    for i, f in enumerate(files):
        stem = _csv_stem(f) if f.suffix.lower() == ".csv" and not _is_heliturn_csv(f) else None
        groups.setdefault(("file", i) if stem is None else (f.parent, stem), []).append(f)
    out = []
    for key, members in groups.items():
        if len(members) == 1:
            out.append(Flight(str(members[0]), (members[0],)))
            continue
        parent, stem = key
        label = str(parent / f"{stem}_*.csv") if stem or folder is None else str(folder)
        out.append(Flight(f"{label} ({len(members)} files)", tuple(members)))
    return out


def flights_from_paths(paths: Iterable[str | os.PathLike]) -> list[Flight]:
    """The flights in log paths given on a command line, in the order given.

    * a log file is a flight;
    * CSV files exported by mavlogdump that share a folder and a flight name
      (``NAME_att.csv``, ``NAME_gps.csv``, ``NAME_nkf1.csv``; or ``ATT.csv``,
      ``GPS.csv``, ...) are one flight;
    * a folder holds flights: its CSV sets grouped as above, every other log file
      in it (``.tlog``, ``.bin``, ``.log``, ``.ulg``, heliturn ``.csv``) a flight of
      its own (not recursive).

    Raises
    ------
    LogFormatError
        A path that does not exist, or a folder with no log file in it.
    """
    out: list[Flight] = []
    loose: list[Path] = []

    def flush() -> None:
        out.extend(_group(loose, None))
        loose.clear()

    for p in map(Path, paths):
        if p.is_dir():
            flush()
            files = sorted(f for f in p.iterdir() if f.is_file()
                           and f.suffix.lower() in (*_BY_EXTENSION, ".csv") and not f.name.startswith("."))
            if not files:
                raise LogFormatError(f"{p}: folder has no flight logs ({', '.join(sorted(_BY_EXTENSION))} files)")
            out.extend(_group(files, p))
        elif not p.exists():
            raise LogFormatError(f"{p}: no such file or folder")
        else:
            loose.append(p)
    flush()
    if not out:
        raise LogFormatError("no flight logs given")
    return out

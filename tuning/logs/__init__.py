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
from pathlib import Path
from typing import Iterable

from tuning.logs import csvdump, dataflash, heliturn_csv, tlog, ulog
from tuning.logs.heliturn_csv import write_heliturn_csv
from tuning.record import FlightRecord, LogFormatError

__all__ = ["read_log", "read_logs", "write_heliturn_csv", "sniff_format", "SUPPORTED_FORMATS",
           "FlightRecord", "LogFormatError"]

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
    """One FlightRecord per path (a directory counts as one mavlogdump CSV set)."""
    return [read_log(p, rate_hz=rate_hz) for p in paths]

"""MAVLink telemetry log (``.tlog``) writer: what mavlogdump, MAVExplorer and the tlog reader read.

(Moved from ``harness/mavlink_link.py``.) Each record is an 8-byte big-endian
unix time in microseconds followed by one MAVLink packet.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import BinaryIO

from planner.atomic import check_output_path


class TlogWriter:
    """A MAVLink ``.tlog``: per packet an 8-byte big-endian Unix time [us] then the raw packet.

    Written to ``.NAME.*.tmp`` beside ``path`` and renamed over it by
    :meth:`close` (fsynced first): a run that is killed never destroys the
    previous tlog, and its own is in the temporary file. Flushed every
    ``flush_interval_s`` of wall time, so that file is readable while the
    run flies (at most the last interval is missing).
    """

    def __init__(self, path: str | Path, flush_interval_s: float = 0.5) -> None:
        self.path = check_output_path(path, what="tlog")
        fd, self.tmp_path = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.chmod(self.tmp_path, 0o644)
        self._fh: BinaryIO = os.fdopen(fd, "wb")
        self._flush_interval_s = flush_interval_s
        self._next_flush = time.monotonic() + flush_interval_s
        self.packets = 0

    def write(self, time_unix_us: int, packet: bytes) -> None:
        self._fh.write(time_unix_us.to_bytes(8, "big") + packet)
        self.packets += 1
        now = time.monotonic()
        if now >= self._next_flush:
            self._fh.flush()
            self._next_flush = now + self._flush_interval_s

    def close(self) -> None:
        """Flush, fsync and rename the file into place (idempotent)."""
        if self._fh.closed:
            return
        try:
            self._fh.flush()
            os.fsync(self._fh.fileno())
        except BaseException:
            self._fh.close()
            Path(self.tmp_path).unlink(missing_ok=True)
            raise
        self._fh.close()
        os.replace(self.tmp_path, self.path)

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

"""MAVLink telemetry log (``.tlog``) writer: what mavlogdump, MAVExplorer and the tlog reader read.

(Moved from ``harness/mavlink_link.py``.) Each record is an 8-byte big-endian
unix time in microseconds followed by one MAVLink packet.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import BinaryIO


class TlogWriter:
    """A MAVLink ``.tlog``: per packet an 8-byte big-endian Unix time [us] then the raw packet.

    Flushed every ``flush_interval_s`` of wall time (and on close), so a run
    that dies leaves a readable file (at most the last interval is lost).
    """

    def __init__(self, path: str | Path, flush_interval_s: float = 0.5) -> None:
        self.path = Path(path)
        self._fh: BinaryIO = open(self.path, "wb")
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
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

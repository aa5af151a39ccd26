"""MAVLink telemetry log (``.tlog``) writer: what mavlogdump, MAVExplorer and the tlog reader read.

(Moved from ``harness/mavlink_link.py``.) Each record is an 8-byte big-endian
unix time in microseconds followed by one MAVLink packet.

Two clocks: the packets' content (``time_boot_ms``, ``time_usec``, signing
timestamps) is stamped from a fixed epoch plus sim time, so that the same
seed gives the same message bytes; the 8-byte record times can be shifted
(``start_unix_s``) to the wall-clock start of the run, so that mavlogdump and
mavsummarize show the date the run was flown. :class:`GroundStationLog`
writes the ground-station message set (HEARTBEAT at 1 Hz, SYS_STATUS,
ATTITUDE, GLOBAL_POSITION_INT, VFR_HUD, GPS_RAW_INT) into a tlog, so that the standard
tools show the flight and not only the ``HIL_*`` traffic.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

if TYPE_CHECKING:
    from .mavlink_adapter import GeoOrigin
    from .types import TruthState

from planner.atomic import check_output_path


class TlogWriter:
    """A MAVLink ``.tlog``: per packet an 8-byte big-endian Unix time [us] then the raw packet.

    Written to ``.NAME.*.tmp`` beside ``path`` and renamed over it by
    :meth:`close` (fsynced first): a run that is killed never destroys the
    previous tlog, and its own is in the temporary file. Flushed every
    ``flush_interval_s`` of wall time, so that file is readable while the
    run flies (at most the last interval is missing).

    ``start_unix_s`` with ``epoch_unix_s``: record times are written shifted
    by ``start_unix_s - epoch_unix_s``, i.e. a packet stamped ``epoch + t``
    by its sender is logged at ``start + t`` (the run's wall-clock date; the
    packet bytes are untouched). Without ``start_unix_s`` times are written
    as given (byte-identical files, as ``make-demos`` needs).
    """

    def __init__(self, path: str | Path, flush_interval_s: float = 0.5, *, start_unix_s: float | None = None,
                 epoch_unix_s: float = 0.0) -> None:
        self.path = check_output_path(path, what="tlog")
        self.shift_us = 0 if start_unix_s is None else int(round((start_unix_s - epoch_unix_s) * 1e6))
        fd, self.tmp_path = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.chmod(self.tmp_path, 0o644)
        self._fh: BinaryIO = os.fdopen(fd, "wb")
        self._flush_interval_s = flush_interval_s
        self._next_flush = time.monotonic() + flush_interval_s
        self.packets = 0

    def write(self, time_unix_us: int, packet: bytes) -> None:
        self._fh.write((time_unix_us + self.shift_us).to_bytes(8, "big") + packet)
        self.packets += 1  # _written(1), written out (a call per packet of the run)
        now = time.monotonic()
        if now >= self._next_flush:
            self._fh.flush()
            self._next_flush = now + self._flush_interval_s

    def write_many(self, time_unix_us: int, packets: list[bytes]) -> None:
        """Several packets with the same record time, in order (what :meth:`write` would write one by one)."""
        stamp = (time_unix_us + self.shift_us).to_bytes(8, "big")
        self._fh.write(stamp + stamp.join(packets))
        self._written(len(packets))

    def _written(self, n: int) -> None:
        """Count ``n`` packets written; flush once the flush interval has passed."""
        self.packets += n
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


class GroundStationLog:
    """The ground-station message set, written into a tlog (the :class:`~harness.sim.types.Telemetry` role).

    At sim time ``t_s``: HEARTBEAT (``MAV_TYPE_HELICOPTER``) and SYS_STATUS at
    ``heartbeat_hz``, ATTITUDE, GLOBAL_POSITION_INT, VFR_HUD and GPS_RAW_INT at
    ``stream_hz`` (the rates of the live stream, :class:`harness.sim.gcs.GcsTelemetry`).
    Packets are stamped ``epoch_unix_s + t_s`` (the tlog writer may shift the
    record time, never the content). Sent as the flight controller (system 1,
    component 1) with its own MAVLink sequence, as a telemetry radio would see it.
    Packed by :class:`~harness.sim.mavlink_adapter.FastCodec` from the values of
    the adapter's ``*_args`` functions: the bytes pymavlink's encoders and
    ``MAVLink.send`` would write (tested), at a fraction of their cost.
    """

    def __init__(self, tlog: TlogWriter, origin: "GeoOrigin", *, epoch_unix_s: float, heartbeat_hz: float = 1.0,
                 stream_hz: float = 10.0, system_id: int = 1, component_id: int = 1) -> None:
        from . import mavlink_adapter as ad

        if heartbeat_hz <= 0.0 or stream_hz <= 0.0:
            raise ValueError(f"GroundStationLog: heartbeat_hz and stream_hz must be > 0, got {heartbeat_hz}, {stream_hz}")
        self._ad = ad
        self.tlog = tlog
        self.origin = origin
        self._epoch_us = int(round(epoch_unix_s * 1e6))
        # unsigned, its own sequence: the bytes pymavlink's MAVLink.send would write for the same values (tested)
        self.codec = ad.FastCodec(system_id, component_id)
        self._names = {mid: ad.MAV.mavlink_map[mid].msgname for mid in (
            ad.MSG_ID_HEARTBEAT, ad.MSG_ID_SYS_STATUS, ad.MSG_ID_ATTITUDE, ad.MSG_ID_GLOBAL_POSITION_INT,
            ad.MSG_ID_VFR_HUD, ad.MSG_ID_GPS_RAW_INT)}
        self._hb_period_s, self._stream_period_s = 1.0 / heartbeat_hz, 1.0 / stream_hz
        self._next_hb_s = self._next_stream_s = -float("inf")
        self.sent_msgs_by_type: dict[str, int] = {}

    @staticmethod
    def _next_due(prev_s: float, period_s: float, t_s: float) -> float:
        nxt = prev_s + period_s
        return nxt if nxt > t_s else t_s + period_s

    def update(self, t_s: float, state: "TruthState") -> None:
        if t_s < self._next_hb_s and t_s < self._next_stream_s:
            return  # nothing due (4 steps in 5 at 50 Hz)
        ad = self._ad
        msgs: list[tuple[int, tuple]] = []
        if t_s >= self._next_hb_s:
            msgs += [(ad.MSG_ID_HEARTBEAT, ad.heartbeat_args()), (ad.MSG_ID_SYS_STATUS, ad.sys_status_args())]
            self._next_hb_s = self._next_due(self._next_hb_s, self._hb_period_s, t_s)
        if t_s >= self._next_stream_s:
            msgs += ad.gcs_state_args(t_s, state, self.origin)
            msgs.append((ad.MSG_ID_GPS_RAW_INT, ad.gps_raw_int_args(t_s, state, self.origin)))
            self._next_stream_s = self._next_due(self._next_stream_s, self._stream_period_s, t_s)
        pack, wire, names, sent = self.codec.pack, ad.wire_order, self._names, self.sent_msgs_by_type
        self.tlog.write_many(self._epoch_us + ad.t_to_usec(t_s), [pack(mid, wire(mid, args)) for mid, args in msgs])
        for mid, _ in msgs:
            name = names[mid]
            sent[name] = sent.get(name, 0) + 1

    def close(self) -> None:
        """Nothing of its own to close: the tlog belongs to the run."""

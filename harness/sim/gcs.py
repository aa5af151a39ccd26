"""Ground-station telemetry stream on its own UDP port (MAVProxy, QGroundControl can watch a run).

(Moved from ``harness/mavlink_link.py``.)
"""

from __future__ import annotations

import math
import socket
from typing import Any

from . import mavlink_adapter as ad
from .mavlink_adapter import GeoOrigin
from .mavlink_link import _MAX_DATAGRAM, FC_COMPONENT_ID, FC_SYSTEM_ID, LinkStats, _PacketSink
from .tlog import TlogWriter
from .types import EstimateState, TruthState


MAX_DATAGRAMS_PER_POLL = 4  # per control step: 200/s at 50 Hz, far above what MAVProxy or QGC send


def _next_due(prev_s: float, period_s: float, t_s: float) -> float:
    """Next send time on a fixed grid; restart the grid at ``t_s`` if we fell behind (no bursts)."""
    nxt = prev_s + period_s
    return nxt if nxt > t_s else t_s + period_s


class GcsTelemetry:
    """Ground-station telemetry stream on its own UDP socket (unsigned, non-blocking).

    ``url`` is ``udpout:HOST:PORT`` (send to a listening GCS, e.g. MAVProxy
    ``--master=udpin:HOST:PORT``; the socket is connected to it, so the
    kernel picks the local address that reaches HOST and only the GCS's
    datagrams come back) or ``udpin:HOST:PORT`` (bind there and answer the first sender of a valid
    MAVLink message, a GCS's HEARTBEAT typically; garbage before it locks
    nothing and is counted in ``parse_errors``; later datagrams from anyone
    else are dropped and counted in ``rejected_wrong_peer``). Rates are in SIM time: HEARTBEAT
    (``MAV_TYPE_HELICOPTER``) at ``heartbeat_hz``, ATTITUDE,
    GLOBAL_POSITION_INT and VFR_HUD at ``stream_hz``. Incoming traffic is
    read on every :meth:`update` without blocking, at most
    :data:`MAX_DATAGRAMS_PER_POLL` datagrams (a flood on the port costs the
    run a bounded amount per step; the rest waits in, or overflows, the
    socket buffer): COMMAND_LONG is answered with COMMAND_ACK
    ``MAV_RESULT_UNSUPPORTED``; everything else (PARAM_REQUEST_LIST,
    REQUEST_DATA_STREAM, FILE_TRANSFER_PROTOCOL, HEARTBEAT, ...) is counted
    in ``stats.recv_msgs_by_type`` and ignored. Send/receive errors are
    counted, never raised.
    """

    def __init__(self, url: str = "udpout:127.0.0.1:14550", origin: GeoOrigin | None = None,
                 heartbeat_hz: float = 1.0, stream_hz: float = 10.0, system_id: int = FC_SYSTEM_ID,
                 component_id: int = FC_COMPONENT_ID, tlog: TlogWriter | None = None, epoch_unix_s: float = 1.7e9) -> None:
        kind, _, rest = url.partition(":")
        host, _, port_s = rest.rpartition(":")
        if kind not in ("udpout", "udpin") or not host or not port_s.isdigit():
            raise ValueError(f"GcsTelemetry url: expected 'udpout:HOST:PORT' or 'udpin:HOST:PORT', got {url!r}")
        if heartbeat_hz <= 0.0 or stream_hz <= 0.0:
            raise ValueError(f"GcsTelemetry: heartbeat_hz and stream_hz must be > 0, got {heartbeat_hz}, {stream_hz}")
        self.origin = origin or GeoOrigin()
        self.stats = LinkStats()
        self.tlog = tlog
        self._epoch_us = int(round(epoch_unix_s * 1e6))
        self._sink = _PacketSink()
        self.mav = ad.MAV.MAVLink(self._sink, system_id, component_id)
        self.mav.robust_parsing = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if kind == "udpin":
            self.sock.bind((host, int(port_s)))
            self.peer: tuple[str, int] | None = None
        else:  # connect, not bind to HOST: binding to a remote destination host fails
            self.sock.connect((host, int(port_s)))
            self.peer = self.sock.getpeername()
        self.sock.setblocking(False)
        self._hb_period_s, self._stream_period_s = 1.0 / heartbeat_hz, 1.0 / stream_hz
        self._next_hb_s = self._next_stream_s = -math.inf
        self._t_s = 0.0

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def update(self, t_s: float, state: TruthState | EstimateState, throttle_pct: int = 0) -> None:
        """Send what is due at sim time ``t_s`` [s] from ``state`` (TruthState or EstimateState); drain input."""
        self._t_s = t_s
        msgs = []
        if t_s >= self._next_hb_s:
            msgs.append(ad.encode_heartbeat(self.mav))
            self._next_hb_s = _next_due(self._next_hb_s, self._hb_period_s, t_s)
        if t_s >= self._next_stream_s:
            msgs.extend(ad.encode_gcs_state(self.mav, t_s, state, self.origin, throttle_pct))
            self._next_stream_s = _next_due(self._next_stream_s, self._stream_period_s, t_s)
        if msgs:
            self._send(msgs)
        self.poll()

    def poll(self, max_datagrams: int = MAX_DATAGRAMS_PER_POLL) -> int:
        """Read and handle up to ``max_datagrams`` pending datagrams; return how many messages were handled."""
        handled = 0
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                return handled
            except OSError:
                self.stats.parse_errors += 1
                return handled
            if self.peer is not None and addr != self.peer:
                self.stats.rejected_wrong_peer += 1
                continue
            self.stats.datagrams_received += 1
            self.mav.buf, self.mav.buf_index = bytearray(), 0
            msgs = []
            msg = self.mav.parse_char(data)
            while msg is not None:
                msgs.append(msg)
                msg = self.mav.parse_char(b"")
            if self.peer is None:  # udpin: the ground station is the first sender of a valid MAVLink message
                if not any(m.get_type() != "BAD_DATA" for m in msgs):
                    self.stats.parse_errors += 1
                    continue
                self.peer = addr
            for m in msgs:
                handled += 1
                self._handle(m)
        return handled

    def _handle(self, msg: Any) -> None:
        name = msg.get_type()
        st = self.stats
        if name == "BAD_DATA":
            st.parse_errors += 1
            return
        raw = msg.get_msgbuf()
        st.recv_msgs_by_type[name] = st.recv_msgs_by_type.get(name, 0) + 1
        st.recv_bytes_by_type[name] = st.recv_bytes_by_type.get(name, 0) + len(raw)
        if self.tlog is not None:
            self.tlog.write(self._epoch_us + ad.t_to_usec(self._t_s), bytes(raw))
        if name == "COMMAND_LONG":
            self._send([self.mav.command_ack_encode(msg.command, ad.MAV.MAV_RESULT_UNSUPPORTED, 0, 0,
                                                    msg.get_srcSystem(), msg.get_srcComponent())])

    def _send(self, msgs: list[Any]) -> None:
        packets = []
        for msg in msgs:
            self.mav.send(msg)
            pkt = self._sink.packets.pop()
            packets.append(pkt)
            name = msg.msgname
            self.stats.sent_msgs_by_type[name] = self.stats.sent_msgs_by_type.get(name, 0) + 1
            self.stats.sent_bytes_by_type[name] = self.stats.sent_bytes_by_type.get(name, 0) + len(pkt)
            if self.tlog is not None:
                self.tlog.write(self._epoch_us + ad.t_to_usec(self._t_s), pkt)
        if self.peer is None:
            return
        try:
            self.sock.sendto(b"".join(packets), self.peer)  # (a connected socket accepts its own peer here)
            self.stats.datagrams_sent += 1
        except OSError:  # no GCS listening (ICMP port unreachable) must not disturb a run
            self.stats.send_errors += 1

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "GcsTelemetry":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

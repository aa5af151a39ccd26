"""MAVLink 2 lockstep link between the simulator node and the flight-control node.

Two UDP endpoints (127.0.0.1 by default, port 0 = any free port). Per control
step the sim node sends ONE datagram holding ``HIL_SENSOR`` (always: it is the
step tick), ``HIL_GPS`` (when the delivered sample has a GPS fix) and
``HIL_STATE_QUATERNION`` (truth, every ``truth_every_n_steps``); the FC node
answers with ``HIL_ACTUATOR_CONTROLS`` whose ``time_usec`` echoes the tick.
The sim does not advance until that answer arrives (lockstep), so a run does
not depend on the machine's speed; a silent peer raises ``LinkTimeout`` after
``watchdog_s`` of wall time.

Impairments (:class:`Impairment`) are applied by the sim node at the
application level, with the link's seeded ``numpy.random.Generator``, so that
they are deterministic:

* sensor direction: a lost sample is replaced by a tick with
  ``fields_updated=0`` (the FC's ``recv_step`` returns ``frame=None``); a
  delayed sample is sent ``d`` whole steps later, stamped with the tick time
  of the step that carries it (as a receiver would stamp it on arrival); when
  several samples fall due together the newest is sent and older ones are
  counted ``late``.
* actuator direction: the message always arrives (lockstep needs it); if
  "lost" the sim keeps applying the previous command; if delayed it takes
  effect ``d`` steps later. Before any command took effect, the hold command
  is ``hold_cmd`` (give the trim) or else the first command received.
* ``d = ceil(max(0, latency_ms + jitter_ms * z) / step_ms)``, ``z ~ N(0, 1)``
  drawn per message (jitter is one sigma). Per step and direction exactly
  one uniform (loss) and one normal (jitter) are drawn, in a fixed order.

The FC's ``step_index`` is its own count of ticks (0, 1, ...); the binding
identity between the two nodes is ``time_usec``.

Peers: each end knows its peer from setup, before the first tick -- its
address and port (the UDP socket is ``connect``-ed to it, so the kernel does
not even queue datagrams from anyone else: a flood from another address
cannot fill the socket buffer and push a tick out) and its system and
component ids. The connected socket is read with ``recv``: the kernel hands it
nothing but the peer's datagrams, so ``rejected_wrong_peer`` stays 0 for the
link (the counter is the GCS endpoint's). A packet with another system or
component id (``rejected_wrong_system``), or a tick not newer than the last one
(``rejected_stale``) is dropped. Drops never extend the watchdog: a stream of
rejected traffic ends the wait at ``watchdog_s`` like silence does.

Signing: give both ends the same 32-byte key (:func:`load_signing_key`;
production runs get a fresh random one per run, :func:`new_signing_key`).
Outgoing packets are signed; incoming unsigned or wrongly signed packets are
dropped and counted (``rejected_unsigned``, ``rejected_bad_signature``), so a
wrong key ends in ``LinkTimeout``. Replayed packets (a signing timestamp not
newer than the last of its stream) count as bad signatures. Signing
timestamps start at ``epoch_unix_s``.

The tlog (:class:`TlogWriter`) is written by the sim node: every packet it
sends and every accepted packet it receives, stamped ``epoch_unix_s + t_s``.

Size (~540 lines): the two link ends, their impairment schedule and the
watchdog; the tlog writer is :mod:`.tlog`, the ground-station stream :mod:`.gcs`.
"""

from __future__ import annotations

import math
import secrets
import select
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import mavlink_adapter as ad
from .mavlink_adapter import GeoOrigin, load_signing_key  # noqa: F401  (re-exported)
from .tlog import TlogWriter
from .types import ActuatorCommand, LinkTimeout, SensorFrame, TruthState

SIM_SYSTEM_ID, SIM_COMPONENT_ID = 1, 200
FC_SYSTEM_ID, FC_COMPONENT_ID = 1, 1  # the flight controller is the "autopilot"
_MAX_DATAGRAM = 65535


def new_signing_key() -> bytes:
    """A fresh random 32-byte MAVLink 2 signing key (one per run; both ends of the run share it in-process)."""
    return secrets.token_bytes(32)


@dataclass(frozen=True)
class Impairment:
    """Application-level link faults for one direction: loss probability, one-way latency, jitter (1 sigma)."""

    loss_prob: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss_prob <= 1.0:
            raise ValueError(f"Impairment.loss_prob: must be in [0, 1], got {self.loss_prob}")
        if self.latency_ms < 0.0 or self.jitter_ms < 0.0:
            raise ValueError(f"Impairment.latency_ms/jitter_ms: must be >= 0, got {self.latency_ms}/{self.jitter_ms}")

    @property
    def active(self) -> bool:
        return self.loss_prob > 0.0 or self.latency_ms > 0.0 or self.jitter_ms > 0.0

    def delay_steps(self, z: float, step_ms: float) -> int:
        """Whole control steps of delay for a standard-normal draw ``z`` (jitter is one sigma)."""
        return max(0, math.ceil((self.latency_ms + self.jitter_ms * z) / step_ms - 1e-9))


@dataclass(frozen=True)
class LinkConfig:
    """Link settings shared by both nodes (give both the same one)."""

    host: str = "127.0.0.1"
    sim_port: int = 0
    fc_port: int = 0
    watchdog_s: float = 2.0
    control_rate_hz: float = 50.0  # converts impairment ms to whole steps
    truth_every_n_steps: int = 1
    origin: GeoOrigin = field(default_factory=GeoOrigin)
    signing_key: bytes | None = None
    signing_link_id: int = 0
    epoch_unix_s: float = 1.7e9  # tlog and signing timestamps = epoch + sim time (reproducible bytes)
    sensor_impairment: Impairment = field(default_factory=Impairment)
    actuator_impairment: Impairment = field(default_factory=Impairment)

    def __post_init__(self) -> None:
        if self.watchdog_s <= 0.0:
            raise ValueError(f"LinkConfig.watchdog_s: must be > 0, got {self.watchdog_s}")
        if self.control_rate_hz <= 0.0:
            raise ValueError(f"LinkConfig.control_rate_hz: must be > 0, got {self.control_rate_hz}")
        if self.truth_every_n_steps < 0:
            raise ValueError(f"LinkConfig.truth_every_n_steps: must be >= 0 (0 = never), got {self.truth_every_n_steps}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"LinkConfig.signing_key: must be 32 bytes, got {len(self.signing_key)}")


@dataclass
class LinkStats:
    """Counters of one endpoint. ``*_by_type`` map MAVLink message names to counts/bytes."""

    sent_msgs_by_type: dict[str, int] = field(default_factory=dict)
    sent_bytes_by_type: dict[str, int] = field(default_factory=dict)
    recv_msgs_by_type: dict[str, int] = field(default_factory=dict)
    recv_bytes_by_type: dict[str, int] = field(default_factory=dict)
    datagrams_sent: int = 0
    datagrams_received: int = 0
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0
    rejected_wrong_peer: int = 0  # datagrams from an address that is not the peer's (the GCS's udpin)
    rejected_wrong_system: int = 0  # packets with a system/component id that is not the peer's
    rejected_stale: int = 0  # ticks not newer than the last one accepted
    parse_errors: int = 0
    send_errors: int = 0
    dropped_by_impairment: dict[str, int] = field(default_factory=lambda: {"sensor": 0, "actuator": 0})
    delayed_by_impairment: dict[str, int] = field(default_factory=lambda: {"sensor": 0, "actuator": 0})
    late: dict[str, int] = field(default_factory=lambda: {"sensor": 0, "actuator": 0})

    def as_dict(self) -> dict[str, Any]:
        return {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.__dict__.items()}


class PeerStopped(LinkTimeout):
    """The other node signalled (on one of ``abort_fds``) that it stopped: no point waiting for the watchdog."""


_NAMES: dict[int, str] = {mid: cls.msgname for mid, cls in ad.MAV.mavlink_map.items()}
_HIL_SENSOR, _HIL_GPS = ad.MSG_ID_HIL_SENSOR, ad.MSG_ID_HIL_GPS
_HIL_STATE_QUATERNION, _HIL_ACTUATOR_CONTROLS = ad.MSG_ID_HIL_STATE_QUATERNION, ad.MSG_ID_HIL_ACTUATOR_CONTROLS
_NAME_HSQ, _NAME_HS = _NAMES[_HIL_STATE_QUATERNION], _NAMES[_HIL_SENSOR]
_NAME_HAC = _NAMES[_HIL_ACTUATOR_CONTROLS]
_ID_HS, _ID_HAC = _HIL_SENSOR.to_bytes(3, "little"), _HIL_ACTUATOR_CONTROLS.to_bytes(3, "little")  # header bytes 7..9
_WIRE_HS = ad.MAV.mavlink_map[_HIL_SENSOR].unpacker
_EXTRA_HS, _EXTRA_HAC = (bytes((ad.MAV.mavlink_map[mid].crc_extra,)) for mid in (_HIL_SENSOR, _HIL_ACTUATOR_CONTROLS))
_WIRE_HAC_USED = struct.Struct("<Q8xffff")  # HIL_ACTUATOR_CONTROLS's time_usec and controls[0..3], what the sim uses
_OPEN = {mid: (bytes((ad.MAV.mavlink_map[mid].crc_extra,)), ad.MAV.mavlink_map[mid].unpacker)
         for mid in (_HIL_SENSOR, _HIL_GPS, _HIL_ACTUATOR_CONTROLS)}  # FastCodec.open's arguments: the full fields
_ACT_HEAD, _ACT_TAIL = ad._ACT_HEAD.pack, ad._ACT_TAIL  # ad.actuator_payload, written out
_PACK_HIL_SENSOR, _PACK_HIL_GPS, _PACK_HIL_STATE_QUATERNION = (
    ad.MAV.mavlink_map[mid].unpacker.pack for mid in (_HIL_SENSOR, _HIL_GPS, _HIL_STATE_QUATERNION))


def _what(waiting_for: str | tuple) -> str:
    """What a wait was for: a string, or (format, *args) formatted only when a message needs it."""
    return waiting_for if isinstance(waiting_for, str) else waiting_for[0].format(*waiting_for[1:])


def _packets(data: bytes):
    """``(msgid, packet)`` of each MAVLink 2 packet in a datagram (:func:`ad.split_packets`): a datagram that is
    exactly one well-formed packet, the common case, without building the list."""
    n = len(data)
    if n >= 12 and data[0] == 0xFD and n == 12 + data[1] + (13 if data[2] & 0x01 else 0):
        return ((data[7] | (data[8] << 8) | (data[9] << 16), data),)
    return ad.split_packets(data)


class _PacketSink:
    """File-like object pymavlink's ``MAVLink`` writes packed messages into."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.packets.append(buf)


class _Endpoint:
    """One UDP socket + a raw pymavlink ``MAVLink`` object (no mavutil)."""

    def __init__(self, config: LinkConfig, port: int, system_id: int, component_id: int,
                 peer_ids: tuple[int, int]) -> None:
        self.config = config
        self.peer_ids = peer_ids  # (system id, component id) every accepted packet must carry
        self._peer_sys, self._peer_comp = peer_ids
        self._peer_ids_bytes = bytes(peer_ids)  # header bytes 5 and 6 of every accepted packet
        self._head_hs, self._head_hac = self._peer_ids_bytes + _ID_HS, self._peer_ids_bytes + _ID_HAC  # bytes 5..9
        self.stats = LinkStats()
        st = self.stats  # the per-packet counters, bound once
        self._sent_n, self._sent_b = st.sent_msgs_by_type, st.sent_bytes_by_type
        self._recv_n, self._recv_b = st.recv_msgs_by_type, st.recv_bytes_by_type
        ts0 = int((config.epoch_unix_s - ad.SIGNING_EPOCH_UNIX_S) * 1e5)
        self.codec = ad.FastCodec(system_id, component_id, config.signing_key, config.signing_link_id, ts0)
        self._seal, self._unpack, self._open = self.codec.seal, self.codec.unpack, self.codec.open  # bound once
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((config.host, port))
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None = None
        self.spin_s = 0.0  # see _recv_datagram
        self.abort_fds: tuple[Any, ...] = ()

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def connect_peer(self, address: tuple[str, int]) -> None:
        """Fix the peer's (host, port): only its datagrams are received from now on (``connect``)."""
        self.sock.connect(address)
        self.peer = self.sock.getpeername()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _sealed(self, msgid: int, payload: bytes) -> bytes:
        """The packet around a packed payload (:meth:`FastCodec.seal`), counted as sent."""
        pkt = self._seal(msgid, payload)
        name = _NAMES[msgid]
        n = self._sent_n
        if name in n:
            n[name] += 1
            self._sent_b[name] += len(pkt)
        else:
            n[name] = 1
            self._sent_b[name] = len(pkt)
        return pkt

    def _send_datagram(self, data: bytes) -> None:
        """Send one datagram (the packets of one step, joined) to the peer."""
        if self.peer is None:
            raise RuntimeError("mavlink_link: no peer set up (connect_peer)")
        try:
            self.sock.send(data)
        except OSError:  # ICMP port unreachable from a dead peer: the watchdog reports it
            self.stats.send_errors += 1
            return
        self.stats.datagrams_sent += 1

    def _recv_datagram(self, deadline: float, waiting_for: str | tuple) -> bytes:
        """Next datagram, or LinkTimeout at ``deadline`` (time.monotonic()).

        The socket is ``connect``-ed to the peer, so the kernel delivers only
        the peer's datagrams (``recv``, no sender address to compare). Polls
        for up to ``spin_s`` of wall time before it sleeps in ``select`` (a
        peer in another process answers within tens of microseconds, and
        waking from ``select`` costs more than that on a VM). While asleep it
        also watches ``abort_fds``: one becoming readable raises
        :class:`PeerStopped`.
        """
        if self.peer is None:
            raise RuntimeError("mavlink_link: no peer set up (connect_peer) before the first tick")
        sock = self.sock
        try:
            data = sock.recv(_MAX_DATAGRAM)  # in the one-process loop the answer is always there already
        except (BlockingIOError, ConnectionRefusedError):
            spin_until = time.perf_counter() + self.spin_s if self.spin_s > 0.0 else None
            while True:
                try:
                    data = sock.recv(_MAX_DATAGRAM)
                    break
                except (BlockingIOError, ConnectionRefusedError):
                    if spin_until is not None and time.perf_counter() < spin_until:
                        continue
                    remaining = deadline - time.monotonic()
                    if remaining <= 0.0:
                        self._timeout(waiting_for)
                    ready = select.select([sock, *self.abort_fds], [], [], remaining)[0]
                    if ready and sock not in ready:  # only an abort fd woke us
                        raise PeerStopped(f"mavlink_link: the peer node stopped while this end waited for "
                                          f"{_what(waiting_for)}") from None
        self.stats.datagrams_received += 1
        return data

    def check_deadline(self, deadline: float, waiting_for: str | tuple) -> None:
        """LinkTimeout if ``deadline`` has passed: rejected traffic must not keep a wait alive."""
        if time.monotonic() > deadline:
            self._timeout(waiting_for)

    def _timeout(self, waiting_for: str | tuple) -> None:
        st = self.stats
        raise LinkTimeout(
            f"mavlink_link: no {_what(waiting_for)} within watchdog_s={self.config.watchdog_s} s "
            f"(rejected unsigned={st.rejected_unsigned}, bad signature={st.rejected_bad_signature}, "
            f"wrong peer={st.rejected_wrong_peer}, wrong system={st.rejected_wrong_system}, "
            f"stale={st.rejected_stale}, parse errors={st.parse_errors})"
        ) from None

    def _decode(self, msgid: int, pkt: bytes) -> tuple | None:
        """Wire-order fields of one packet; None (and counted) if rejected by its ids, signing or malformed."""
        if msgid < 0:
            self.stats.parse_errors += 1
            return None
        if pkt[5:7] != self._peer_ids_bytes:
            self.stats.rejected_wrong_system += 1
            return None
        per_step = _OPEN.get(msgid)
        fields = None if per_step is None else self._open(pkt, *per_step)  # the sound packet's short way
        if fields is None:  # anything else, or what is wrong with it
            try:
                fields = self._unpack(pkt)[1]
            except ad.CodecError as exc:
                st = self.stats
                if exc.kind == "unsigned":
                    st.rejected_unsigned += 1
                elif exc.kind == "bad_signature":
                    st.rejected_bad_signature += 1
                else:
                    st.parse_errors += 1
                return None
        name = _NAMES[msgid]  # unpack knows only the dialect's ids
        n = self._recv_n
        if name in n:
            n[name] += 1
            self._recv_b[name] += len(pkt)
        else:
            n[name] = 1
            self._recv_b[name] = len(pkt)
        return fields


class SimLink(_Endpoint):
    """The simulator node's end: sends sensor ticks, waits for the actuator answer.

    Parameters
    ----------
    config : LinkConfig
    fc_address : (host, port) of the FcLink socket.
    rng : numpy Generator for the impairments (required if any is active).
    tlog : optional TlogWriter receiving both directions.
    hold_cmd : command applied before any actuator message took effect (trim).
    """

    takes_wire = True  # send_step takes HIL_SENSOR's fields from the caller (the loop checks this class attribute)

    def __init__(self, config: LinkConfig, fc_address: tuple[str, int], rng: np.random.Generator | None = None,
                 tlog: "TlogWriter | None" = None, hold_cmd: ActuatorCommand | None = None) -> None:
        super().__init__(config, config.sim_port, SIM_SYSTEM_ID, SIM_COMPONENT_ID, (FC_SYSTEM_ID, FC_COMPONENT_ID))
        if (config.sensor_impairment.active or config.actuator_impairment.active) and rng is None:
            raise ValueError("SimLink: rng (numpy.random.Generator) is required when an impairment is active")
        self.connect_peer(fc_address)
        self.rng = rng
        self.tlog = tlog
        self.hold_cmd = hold_cmd
        self._step_ms = 1000.0 / config.control_rate_hz
        self._epoch_us = int(round(config.epoch_unix_s * 1e6))
        self._pending: dict[int, int] = {}  # step -> tick time [us] of the ticks sent and not yet answered
        self.max_outstanding = 1  # ticks that may await their answer at once (2 when the FC runs in parallel)
        self._sensor_queue: list[tuple[int, int, SensorFrame]] = []  # (due step, sample step, frame)
        self._last_sensor_step = -1
        self._act_queue: list[tuple[int, int, ActuatorCommand]] = []
        self._last_act_step = -1
        self._sensor_impaired = config.sensor_impairment.active
        self._actuator_impaired = config.actuator_impairment.active
        self._truth_every = config.truth_every_n_steps
        self._origin = config.origin

    def send_step(self, step_index: int, t_s: float, frame: SensorFrame | None, truth: TruthState | None,
                  wire: np.ndarray | None = None, bits: int = 0) -> None:
        """Send the tick of ``step_index`` at sim time ``t_s`` [s] with this step's sensor sample and truth.

        ``wire``, ``bits``: HIL_SENSOR's float fields and ``fields_updated`` of ``frame``, if the caller has them
        (:meth:`SensorModel.sample_wire`: the values :func:`ad.hil_sensor_fields` gives); used unless the
        sensor impairment may send another frame."""
        pending = self._pending
        if len(pending) >= self.max_outstanding:
            raise RuntimeError(f"SimLink.send_step({step_index}): step(s) {sorted(pending)} still await "
                               f"their actuators")
        t_us = int(round(t_s * 1e6))  # ad.t_to_usec
        if self._sensor_impaired:
            frame = self._impair_sensor(step_index, frame)
            wire = None
        if wire is None:
            sensor = self._seal(_HIL_SENSOR, _PACK_HIL_SENSOR(*ad.hil_sensor_fields(t_us, frame)))
        else:
            sensor = self._seal(_HIL_SENSOR, _PACK_HIL_SENSOR(t_us, *wire.tolist(), bits, 0))
        n = self._sent_n  # counted as _sealed counts
        if _NAME_HS in n:
            n[_NAME_HS] += 1
            self._sent_b[_NAME_HS] += len(sensor)
        else:
            n[_NAME_HS] = 1
            self._sent_b[_NAME_HS] = len(sensor)
        packets = None
        if frame is not None and frame.gps_p_ned_m is not None and frame.gps_v_ned_mps is not None:
            packets = [sensor, self._sealed(_HIL_GPS, _PACK_HIL_GPS(
                *ad.hil_gps_fields(t_us, frame.gps_p_ned_m, frame.gps_v_ned_mps, self._origin)))]
        every = self._truth_every
        if truth is not None and every and step_index % every == 0:
            truth_pkt = self._sealed(_HIL_STATE_QUATERNION, _PACK_HIL_STATE_QUATERNION(
                *ad.hil_state_quaternion_fields(t_us, truth, self._origin)))
            if packets is None:
                packets = [sensor, truth_pkt]
            else:
                packets.append(truth_pkt)
        try:  # _send_datagram, written out (the socket is connected in __init__)
            self.sock.send(sensor if packets is None else b"".join(packets))
        except OSError:  # ICMP port unreachable from a dead peer: the watchdog reports it
            self.stats.send_errors += 1
        else:
            self.stats.datagrams_sent += 1
        if self.tlog is not None:
            self.tlog.write_many(self._epoch_us + t_us, [sensor] if packets is None else packets)
        pending[step_index] = t_us

    def wait_actuators(self, step_index: int) -> ActuatorCommand:
        """Block until the FC answers ``step_index``; return the command to apply this step.

        Raises LinkTimeout if no valid answer arrives within ``watchdog_s``.
        """
        want_us = self._pending.get(step_index)
        if want_us is None:
            raise RuntimeError(f"SimLink.wait_actuators({step_index}): no tick awaits its answer there "
                               f"(pending: {sorted(self._pending)})")
        deadline = time.monotonic() + self.config.watchdog_s
        sock = self.sock
        while True:
            try:  # in the one-process loop the answer is always there already
                data = sock.recv(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                data = self._recv_datagram(deadline, ("HIL_ACTUATOR_CONTROLS for step {} (t={} us)", step_index,
                                                      want_us))
            else:
                self.stats.datagrams_received += 1
            if data[5:10] == self._head_hac:  # the common answer, one signed HIL_ACTUATOR_CONTROLS from the peer's ids
                got = self._open(data, _EXTRA_HAC, _WIRE_HAC_USED)
                if got is not None:  # accepted: counted as _decode counts, logged, checked as below
                    n = self._recv_n
                    if _NAME_HAC in n:
                        n[_NAME_HAC] += 1
                        self._recv_b[_NAME_HAC] += len(data)
                    else:
                        n[_NAME_HAC] = 1
                        self._recv_b[_NAME_HAC] = len(data)
                    if self.tlog is not None:
                        self.tlog.write(self._epoch_us + want_us, data)
                    if got[0] != want_us:
                        self.stats.late["actuator"] += 1  # answer to an earlier tick (or garbage time)
                        self.check_deadline(deadline, ("HIL_ACTUATOR_CONTROLS for step {}", step_index))
                        continue
                    return self._take_answer(step_index, ActuatorCommand(got[1], got[2], got[3], got[4]))
            for msgid, pkt in _packets(data):
                fields = self._decode(msgid, pkt)
                if fields is None:
                    continue
                if self.tlog is not None:
                    self.tlog.write(self._epoch_us + want_us, pkt)
                if msgid != _HIL_ACTUATOR_CONTROLS:
                    continue
                if fields[0] != want_us:
                    self.stats.late["actuator"] += 1  # answer to an earlier tick (or garbage time)
                    self.check_deadline(deadline, ("HIL_ACTUATOR_CONTROLS for step {}", step_index))
                    continue
                return self._take_answer(step_index, ActuatorCommand(fields[2], fields[3], fields[4], fields[5]))

    def _take_answer(self, step_index: int, cmd: ActuatorCommand) -> ActuatorCommand:
        """The answer to tick ``step_index`` arrived (``cmd``, as :func:`ad.command_from_fields` gives it, from the
        one-pass fast path or a decoded packet): no longer pending; the command flown, through the actuator
        impairment if there is one, else held for the ticks whose answer is lost."""
        del self._pending[step_index]
        if self._actuator_impaired:
            return self._impair_actuator(step_index, cmd)
        self.hold_cmd = cmd
        return cmd

    def _impair_sensor(self, step: int, frame: SensorFrame | None) -> SensorFrame | None:
        imp = self.config.sensor_impairment
        if not imp.active:
            return frame
        self._schedule(imp, "sensor", self._sensor_queue, step, frame)
        return self._pop_due(self._sensor_queue, step, "sensor", "_last_sensor_step")

    def _impair_actuator(self, step: int, cmd: ActuatorCommand) -> ActuatorCommand:
        if self.hold_cmd is None:
            self.hold_cmd = cmd
        imp = self.config.actuator_impairment
        if not imp.active:
            self.hold_cmd = cmd
            return cmd
        self._schedule(imp, "actuator", self._act_queue, step, cmd)
        got = self._pop_due(self._act_queue, step, "actuator", "_last_act_step")
        if got is not None:
            self.hold_cmd = got
        return self.hold_cmd

    def _schedule(self, imp: Impairment, kind: str, queue: list, step: int, item: Any) -> None:
        """Draw this step's loss and jitter (always both, in this order), then drop ``item`` or queue it for
        the step it is due (``None``: nothing to send, the draws still happen)."""
        u_loss, u_jit = self.rng.random(), self.rng.standard_normal()
        if item is None:
            return
        if u_loss < imp.loss_prob:
            self.stats.dropped_by_impairment[kind] += 1
            return
        d = imp.delay_steps(u_jit, self._step_ms)
        if d > 0:
            self.stats.delayed_by_impairment[kind] += 1
        queue.append((step + d, step, item))

    def _pop_due(self, queue: list, step: int, kind: str, last_attr: str) -> Any | None:
        """Remove items due at ``step``; return the newest one not older than what was delivered."""
        due = [item for item in queue if item[0] <= step]
        if not due:
            return None
        queue[:] = [item for item in queue if item[0] > step]
        best = max(due, key=lambda item: item[1])
        self.stats.late[kind] += len(due) - 1
        if best[1] <= getattr(self, last_attr):
            self.stats.late[kind] += 1
            return None
        setattr(self, last_attr, best[1])
        return best[2]


class FcLink(_Endpoint):
    """The flight-control node's end: receives ticks, answers with actuator commands.

    Binds ``config.fc_port`` (0 = any free port, read ``.address``); the sim
    node's address is given at setup (``sim_address``, or :meth:`connect_peer`
    once the SimLink exists, as :func:`make_link_pair` does) and only its
    ticks are taken.
    """

    def __init__(self, config: LinkConfig, sim_address: tuple[str, int] | None = None) -> None:
        super().__init__(config, config.fc_port, FC_SYSTEM_ID, FC_COMPONENT_ID, (SIM_SYSTEM_ID, SIM_COMPONENT_ID))
        self._ticks = 0
        self._last_tick_us = -1
        self._origin = config.origin
        if sim_address is not None:
            self.connect_peer(sim_address)

    def recv_step(self, timeout_s: float | None = None) -> tuple[int, float, SensorFrame | None]:
        """Wait for the next tick; return (step_index, t_s [s], frame or None).

        Raises LinkTimeout after ``timeout_s`` (default ``watchdog_s``) without a valid tick.
        """
        deadline = time.monotonic() + (self.config.watchdog_s if timeout_s is None else timeout_s)
        sock = self.sock
        while True:
            if self.peer is None:
                raise RuntimeError("mavlink_link: no peer set up (connect_peer) before the first tick")
            try:  # in the one-process loop the tick is always there already
                data = sock.recv(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                data = self._recv_datagram(deadline, "HIL_SENSOR tick from the sim node")
            else:
                self.stats.datagrams_received += 1
            sensor = gps = None
            if data[5:10] == self._head_hs:  # the common tick, one signed HIL_SENSOR from the peer's ids
                sensor = self._open(data, _EXTRA_HS, _WIRE_HS)
            if sensor is not None:  # (counted as _decode counts)
                n = self._recv_n
                if _NAME_HS in n:
                    n[_NAME_HS] += 1
                    self._recv_b[_NAME_HS] += len(data)
                else:
                    n[_NAME_HS] = 1
                    self._recv_b[_NAME_HS] = len(data)
            else:
                for msgid, pkt in _packets(data):
                    if msgid == _HIL_STATE_QUATERNION:  # truth is for the record: counted, not decoded here
                        if pkt[5:7] == self._peer_ids_bytes:
                            n, b = self._recv_n, self._recv_b
                            n[_NAME_HSQ] = n.get(_NAME_HSQ, 0) + 1
                            b[_NAME_HSQ] = b.get(_NAME_HSQ, 0) + len(pkt)
                        else:
                            self.stats.rejected_wrong_system += 1
                        continue
                    msg = self._decode(msgid, pkt)
                    if msgid == _HIL_SENSOR:
                        sensor = msg
                    elif msgid == _HIL_GPS:
                        gps = msg
            if sensor is None:
                self.check_deadline(deadline, "HIL_SENSOR tick from the sim node")
                continue
            t_us = sensor[0]
            if t_us <= self._last_tick_us:  # tick times only grow (k * dt): an old tick is a replay
                self.stats.rejected_stale += 1
                self.check_deadline(deadline, "HIL_SENSOR tick from the sim node")
                continue
            self._last_tick_us = t_us
            step = self._ticks
            self._ticks = step + 1
            return step, t_us * 1e-6, ad.sensor_frame_from_fields(sensor, gps, self._origin)

    def send_actuators(self, step_index: int, t_s: float, cmd: ActuatorCommand) -> None:
        """Answer the tick at ``t_s`` [s] (as returned by recv_step) with ``cmd``."""
        self.send_command(t_s, cmd.collective, cmd.lateral, cmd.longitudinal, cmd.pedal)

    def send_command(self, t_s: float, collective: float, lateral: float, longitudinal: float, pedal: float) -> None:
        """:meth:`send_actuators` of the command of these four values (the flight computer's one path: no
        :class:`ActuatorCommand` made)."""
        if self.peer is None:  # (_send_datagram and _sealed, written out)
            raise RuntimeError("mavlink_link: no peer set up (connect_peer)")
        pkt = self._seal(_HIL_ACTUATOR_CONTROLS, _ACT_HEAD(int(round(t_s * 1e6)), ad.LOCKSTEP_FLAG, collective, lateral,
                                                           longitudinal, pedal) + _ACT_TAIL)
        n = self._sent_n
        if _NAME_HAC in n:
            n[_NAME_HAC] += 1
            self._sent_b[_NAME_HAC] += len(pkt)
        else:
            n[_NAME_HAC] = 1
            self._sent_b[_NAME_HAC] = len(pkt)
        try:
            self.sock.send(pkt)
        except OSError:  # ICMP port unreachable from a dead peer: the watchdog reports it
            self.stats.send_errors += 1
        else:
            self.stats.datagrams_sent += 1


def make_link_pair(config: LinkConfig | None = None, rng: np.random.Generator | None = None,
                   tlog: "TlogWriter | None" = None, hold_cmd: ActuatorCommand | None = None) -> tuple[SimLink, FcLink]:
    """A connected (SimLink, FcLink) on loopback, usable alternately from one thread; each end knows the
    other's address before the first tick."""
    config = config or LinkConfig()
    fc = FcLink(config)
    try:
        sim = SimLink(config, fc.address, rng=rng, tlog=tlog, hold_cmd=hold_cmd)
    except Exception:
        fc.close()
        raise
    fc.connect_peer(sim.address)
    return sim, fc

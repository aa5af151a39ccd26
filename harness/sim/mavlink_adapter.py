"""MAVLink 2 encode/decode for the harness: the ONLY place with MAVLink units and geodetic frames.

Everything outside this module speaks SI units in the NED frame of the run's
origin (see ``harness.sim.types``). Here those values become MAVLink's integer
units (degE7, mm, cm/s, cdeg, mG, hPa) and WGS-84 latitude/longitude, via the
local tangent-plane projection of :class:`planner.geodesy.GeoOrigin` (the one
the vehicle uses, so HIL_GPS shows the aircraft where JSBSim flies it).

Messages (dialect ``pymavlink.dialects.v20.common``, imported directly so
that no environment variable picks the dialect):

* ``HIL_SENSOR``: IMU gyro [rad/s] and accel [m/s^2] (float32), mag [gauss],
  ``pressure_alt`` [m] = ``SensorFrame.baro_alt_m`` and ``abs_pressure`` [hPa]
  from the ISA, ``diff_pressure`` [hPa] = ``0.5 * 1.225 * airspeed^2`` (so the
  airspeed is an indicated/equivalent airspeed), ``temperature`` ISA [degC].
  ``fields_updated`` says which are fresh (``0`` = a tick without sample).
* ``HIL_GPS``: lat/lon [degE7], alt MSL [mm], vn/ve/vd [cm/s], vel [cm/s],
  cog [cdeg], fix 3-D.
* ``HIL_STATE_QUATERNION``: truth, for the record. Its lat/lon/alt are
  computed from ``TruthState.p_ned_m`` with the same flat-earth projection
  as GPS (not from JSBSim's own geodetic position), so the two agree.
* ``HIL_ACTUATOR_CONTROLS``: ``controls[0..3]`` = collective, lateral,
  longitudinal, pedal (float32), ``flags`` = lockstep bit, ``mode`` = armed +
  HIL, ``time_usec`` = the step it answers.
"""

from __future__ import annotations

import hashlib
import math
import operator
import struct
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from harness.sim.types import ActuatorCommand, SensorFrame, TruthState, as_floats
from planner.units import G_MPS2
from planner.geodesy import GeoOrigin  # noqa: F401  (re-exported: the link and the GCS take one)

MAV = mavlink2
G0_MPS2 = G_MPS2
RHO0_KGPM3 = 1.225
P0_PA = 101325.0
T0_K = 288.15
LAPSE_KPM = 0.0065
ISA_EXP = 5.25588

# HIL_SENSOR fields_updated bits (HIL_SENSOR_UPDATED_FLAGS)
IMU_BITS = 0x3F  # xacc..zacc, xgyro..zgyro
MAG_BITS = 0x1C0
ABS_PRESSURE_BIT = 0x200
DIFF_PRESSURE_BIT = 0x400
PRESSURE_ALT_BIT = 0x800
TEMPERATURE_BIT = 0x1000
BARO_BITS = ABS_PRESSURE_BIT | PRESSURE_ALT_BIT | TEMPERATURE_BIT
_IMU_MAG_BITS = IMU_BITS | MAG_BITS

LOCKSTEP_FLAG = mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
HIL_MODE = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_HIL_ENABLED

MSG_ID_HIL_SENSOR = mavlink2.MAVLINK_MSG_ID_HIL_SENSOR
MSG_ID_HIL_GPS = mavlink2.MAVLINK_MSG_ID_HIL_GPS
MSG_ID_HIL_STATE_QUATERNION = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
MSG_ID_HIL_ACTUATOR_CONTROLS = mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS

SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01T00:00:00Z, MAVLink signing timestamps count 10 us from here


class SigningKeyError(ValueError):
    """A signing key file is missing or holds neither 32 raw bytes nor 64 hex digits."""


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte MAVLink 2 signing key.

    The file holds either exactly 32 raw bytes, or 64 hexadecimal digits
    (surrounding whitespace and a ``0x`` prefix allowed), e.g. made with
    ``python -c "import secrets; print(secrets.token_hex(32))" > key.hex``.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"{p}: cannot read signing key ({exc.strerror})") from exc
    text = data.strip()
    if text.lower().startswith(b"0x"):
        text = text[2:]
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise SigningKeyError(f"{p}: signing key must be 32 raw bytes or 64 hex digits, got {len(data)} bytes")


def isa_pressure_hpa(alt_m: float) -> float:
    """ISA static pressure [hPa] at pressure altitude ``alt_m`` (troposphere)."""
    return P0_PA * (1.0 - LAPSE_KPM * alt_m / T0_K) ** ISA_EXP / 100.0


def isa_temperature_degc(alt_m: float) -> float:
    return T0_K - LAPSE_KPM * alt_m - 273.15


def euler_to_quaternion(euler_rad: np.ndarray) -> list[float]:
    """ZYX Euler (phi, theta, psi) [rad] -> body-to-NED quaternion [w, x, y, z]."""
    hp, ht, hs = 0.5 * float(euler_rad[0]), 0.5 * float(euler_rad[1]), 0.5 * float(euler_rad[2])
    cp, sp, ct, st, cs, ss = math.cos(hp), math.sin(hp), math.cos(ht), math.sin(ht), math.cos(hs), math.sin(hs)
    return [cp * ct * cs + sp * st * ss, sp * ct * cs - cp * st * ss, cp * st * cs + sp * ct * ss, cp * ct * ss - sp * st * cs]


def quaternion_to_euler(q: list[float]) -> np.ndarray:
    """Quaternion [w, x, y, z] -> (3,) ZYX Euler (phi, theta, psi) [rad], psi in (-pi, pi]."""
    w, x, y, z = q
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([phi, theta, psi])


def t_to_usec(t_s: float) -> int:
    return int(round(t_s * 1e6))


def _i16(x: float) -> int:
    return max(-32767, min(32767, int(round(x))))


def _u16(x: float) -> int:
    return max(0, min(65534, int(round(x))))


# Field tuples below are in WIRE order (pymavlink's ``ordered_fieldnames``,
# arrays flattened), ready for ``FastCodec.pack`` / from ``FastCodec.unpack``.

def hil_sensor_fields(time_usec: int, frame: SensorFrame | None) -> tuple:
    """HIL_SENSOR for one tick; ``frame=None`` gives ``fields_updated=0`` (tick without sample).

    (Per step: the ISA formulas of :func:`isa_pressure_hpa` and :func:`isa_temperature_degc` are written out,
    the same operations.)"""
    if frame is None:
        return (time_usec, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0)
    ax, ay, az = as_floats(frame.accel_mps2)
    gx, gy, gz = as_floats(frame.gyro_rps)
    mag = frame.mag_b_gauss
    if mag is None:
        mx = my = mz = 0.0
        bits = IMU_BITS
    else:
        mx, my, mz = as_floats(mag)
        bits = _IMU_MAG_BITS
    alt = frame.baro_alt_m
    if alt is None:
        abs_p = alt = temp = 0.0
    else:
        alt = float(alt)
        abs_p = P0_PA * (1.0 - LAPSE_KPM * alt / T0_K) ** ISA_EXP / 100.0  # isa_pressure_hpa(alt)
        temp = T0_K - LAPSE_KPM * alt - 273.15  # isa_temperature_degc(alt)
        bits |= BARO_BITS
    v = frame.airspeed_mps
    if v is None:
        dp = 0.0
    else:
        v = float(v)
        dp = math.copysign(0.5 * RHO0_KGPM3 * v * v / 100.0, v)
        bits |= DIFF_PRESSURE_BIT
    return (time_usec, ax, ay, az, gx, gy, gz, mx, my, mz, abs_p, dp, alt, temp, bits, 0)


def _ned_to_geodetic(origin: GeoOrigin, p_ned_m: np.ndarray) -> tuple[float, float, float]:
    """``origin.ned_to_geodetic(p_ned_m)``, the same operations on the origin's radii computed once (its
    ``_scale``, which :meth:`GeoOrigin.geodetic_to_ne` uses) instead of per call."""
    n, e, d = as_floats(p_ned_m)
    r_m, r_n_cos = origin._scale
    return origin.lat_deg + math.degrees(n / r_m), origin.lon_deg + math.degrees(e / r_n_cos), origin.alt_msl_m - d


def hil_gps_fields(time_usec: int, p_ned_m: np.ndarray, v_ned_mps: np.ndarray, origin: GeoOrigin) -> tuple:
    """HIL_GPS from a (delayed) GPS NED position [m] and velocity [m/s]; 3-D fix, HDOP/VDOP 1.0, 10 sats."""
    lat, lon, alt = _ned_to_geodetic(origin, p_ned_m)
    vn, ve, vd = as_floats(v_ned_mps)
    cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000
    # _u16 and _i16 written out (the same clamps, as comparisons of the rounded int instead of max/min calls)
    g, i0, i1, i2 = (int(round(math.hypot(vn, ve) * 100.0)), int(round(vn * 100.0)), int(round(ve * 100.0)),
                     int(round(vd * 100.0)))
    return (time_usec, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)), 100, 100,
            g if 0 <= g <= 65534 else (65534 if g > 0 else 0),
            i0 if -32767 <= i0 <= 32767 else (32767 if i0 > 0 else -32767),
            i1 if -32767 <= i1 <= 32767 else (32767 if i1 > 0 else -32767),
            i2 if -32767 <= i2 <= 32767 else (32767 if i2 > 0 else -32767), cog, 3, 10, 0, 0)


def sensor_frame_from_fields(sensor: tuple, gps: tuple | None, origin: GeoOrigin) -> SensorFrame | None:
    """SensorFrame from HIL_SENSOR fields (and the HIL_GPS fields of the same tick); None if nothing is fresh."""
    (time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro, xmag, ymag, zmag,
     _abs_p, diff_p, p_alt, _temp, bits, _id) = sensor
    if not bits & IMU_BITS:
        return None
    mag = np.array((xmag, ymag, zmag)) if bits & MAG_BITS else None
    baro = p_alt if bits & PRESSURE_ALT_BIT else None
    airspeed = None
    if bits & DIFF_PRESSURE_BIT:
        dp_pa = diff_p * 100.0
        airspeed = math.copysign(math.sqrt(2.0 * abs(dp_pa) / RHO0_KGPM3), dp_pa)
    imu = np.array((xgyro, ygyro, zgyro, xacc, yacc, zacc))  # one array, two (3,) views: np.array is ~0.3 us a call
    if gps is None:  # (positional: SensorFrame's field order)
        return SensorFrame(time_usec * 1e-6, imu[0:3], imu[3:6], mag, baro, airspeed)
    gps_p = origin.geodetic_to_ned(gps[1] * 1e-7, gps[2] * 1e-7, gps[3] * 1e-3)
    gps_v = np.array((gps[7], gps[8], gps[9])) * 0.01
    return SensorFrame(time_usec * 1e-6, imu[0:3], imu[3:6], mag, baro, airspeed, gps_p, gps_v)


def hil_state_quaternion_fields(time_usec: int, truth: TruthState, origin: GeoOrigin) -> tuple:
    """HIL_STATE_QUATERNION from the truth (indicated airspeed = ISA equivalent airspeed)."""
    lat, lon, alt = _ned_to_geodetic(origin, truth.p_ned_m)
    w0, w1, w2 = as_floats(truth.omega_b_rps)
    v0, v1, v2 = as_floats(truth.v_ned_mps)
    f0, f1, f2 = as_floats(truth.f_b_mps2)
    # euler_to_quaternion, written out (the same operations on the same floats)
    e0, e1, e2 = as_floats(truth.euler_rad)
    hp, ht, hs = 0.5 * e0, 0.5 * e1, 0.5 * e2
    cp, sp, ct, st, cs, ss = math.cos(hp), math.sin(hp), math.cos(ht), math.sin(ht), math.cos(hs), math.sin(hs)
    sigma = max(0.0, 1.0 - LAPSE_KPM * truth.alt_msl_m / T0_K) ** (ISA_EXP - 1.0)
    mg = 1000.0 / G0_MPS2
    tas = truth.airspeed_mps
    # _i16 and _u16 written out (the same clamps, as comparisons of the rounded int instead of max/min calls)
    i0, i1, i2 = int(round(v0 * 100.0)), int(round(v1 * 100.0)), int(round(v2 * 100.0))
    u0, u1 = int(round(tas * math.sqrt(sigma) * 100.0)), int(round(tas * 100.0))
    a0, a1, a2 = int(round(f0 * mg)), int(round(f1 * mg)), int(round(f2 * mg))
    return (time_usec, cp * ct * cs + sp * st * ss, sp * ct * cs - cp * st * ss, cp * st * cs + sp * ct * ss,
            cp * ct * ss - sp * st * cs, w0, w1, w2,
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            i0 if -32767 <= i0 <= 32767 else (32767 if i0 > 0 else -32767),
            i1 if -32767 <= i1 <= 32767 else (32767 if i1 > 0 else -32767),
            i2 if -32767 <= i2 <= 32767 else (32767 if i2 > 0 else -32767),
            u0 if 0 <= u0 <= 65534 else (65534 if u0 > 0 else 0), u1 if 0 <= u1 <= 65534 else (65534 if u1 > 0 else 0),
            a0 if -32767 <= a0 <= 32767 else (32767 if a0 > 0 else -32767),
            a1 if -32767 <= a1 <= 32767 else (32767 if a1 > 0 else -32767),
            a2 if -32767 <= a2 <= 32767 else (32767 if a2 > 0 else -32767))


def truth_from_state_quaternion(msg: Any, origin: GeoOrigin) -> dict[str, Any]:
    """The truth a pymavlink HIL_STATE_QUATERNION message carries, in harness units (TruthState keys)."""
    return {
        "t_s": msg.time_usec * 1e-6,
        "p_ned_m": origin.geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3),
        "v_ned_mps": np.array([msg.vx, msg.vy, msg.vz]) * 0.01,
        "euler_rad": quaternion_to_euler(list(msg.attitude_quaternion)),
        "omega_b_rps": np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed]),
        "f_b_mps2": np.array([msg.xacc, msg.yacc, msg.zacc]) * (G0_MPS2 / 1000.0),
        "airspeed_mps": msg.true_airspeed * 0.01,
    }


_ZERO12 = (0.0,) * 12


def actuator_fields(time_usec: int, cmd: ActuatorCommand) -> tuple:
    """HIL_ACTUATOR_CONTROLS: time, flags (lockstep), controls[16], mode (armed + HIL)."""
    return (time_usec, LOCKSTEP_FLAG, float(cmd.collective), float(cmd.lateral), float(cmd.longitudinal),
            float(cmd.pedal), *_ZERO12, HIL_MODE)


_ACT_HEAD = struct.Struct("<QQffff")  # time_usec, flags, controls[0..3]
_ACT_TAIL = bytes(48) + bytes((HIL_MODE,))  # controls[4..15] = 0, mode


def actuator_payload(time_usec: int, cmd: ActuatorCommand) -> bytes:
    """HIL_ACTUATOR_CONTROLS's wire payload: its ``unpacker.pack(*actuator_fields(time_usec, cmd))`` (tested)."""
    return _ACT_HEAD.pack(time_usec, LOCKSTEP_FLAG, cmd.collective, cmd.lateral, cmd.longitudinal, cmd.pedal) + _ACT_TAIL


def command_from_fields(fields: tuple) -> ActuatorCommand:
    return ActuatorCommand(collective=fields[2], lateral=fields[3], longitudinal=fields[4], pedal=fields[5])


class CodecError(ValueError):
    """A packet failed to decode; ``kind`` is 'unsigned', 'bad_signature', 'crc', 'unknown' or 'malformed'."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)


_CRC = struct.Struct("<H")
_LEN_FLAGS_SEQ = struct.Struct("<BBBB5s")  # payload length, incompat flags (1: signed), compat flags, sequence,
# then system, component and message ids (FastCodec._heads)
_SIGN_TS = struct.Struct("<BIH")  # signing link id, timestamp (48 bits: low 32, high 16)
_SIGN_TAIL = struct.Struct("<HBQ")  # CRC, signing link id, timestamp (48 of its 64 bits go on the wire)
_CRC_SIGN_TAIL_LEN = 9  # CRC (2) + link id (1) + timestamp (6)
_LAYOUTS: dict[int, tuple[struct.Struct, bytes, int, str]] = {}
_ZEROS = bytes(256)


def _crc16_more(buf: bytes | memoryview, crc: int) -> int:
    """The MAVLink CRC (MCRF4XX) continued over ``buf`` from ``crc``."""
    if _MCRF4XX is not None:
        return _MCRF4XX(buf, crc)
    x = mavlink2.x25crc()
    x.crc = crc
    x.accumulate(bytes(buf))
    return x.crc


# the CRC function the codec calls per packet: pymavlink's C one directly (a Python wrapper per call costs more
# than the CRC of a HIL packet), else the pure-Python fallback above
_crc_more = _MCRF4XX if _MCRF4XX is not None else _crc16_more


def _layout(msgid: int) -> tuple[struct.Struct, bytes, int, str]:
    """(wire struct, CRC_EXTRA byte, payload size, name) of a message id, from pymavlink's message class (cached);
    KeyError for an id the dialect does not know."""
    got = _LAYOUTS.get(msgid)
    if got is None:
        cls = mavlink2.mavlink_map[msgid]
        got = _LAYOUTS[msgid] = (cls.unpacker, bytes((cls.crc_extra,)), cls.unpacker.size, cls.msgname)
    return got


for _mid in (MSG_ID_HIL_SENSOR, MSG_ID_HIL_GPS, MSG_ID_HIL_STATE_QUATERNION, MSG_ID_HIL_ACTUATOR_CONTROLS):
    _layout(_mid)  # the per-step messages are in the cache from the start


class FastCodec:
    """Wire-compatible MAVLink 2 pack/unpack (with signing) for the per-step HIL messages.

    Uses pymavlink's message metadata (``unpacker``, ``crc_extra``) but skips
    its per-message object construction; packets are byte-identical to
    ``pymavlink.MAVLink.send`` output (tested). ``unsigned``/``bad signature``
    follow the MAVLink 2 rules: wrong HMAC, or a timestamp not newer than the
    last one of its (link, system, component) stream, is rejected.

    :meth:`seal` frames an already packed payload (the link packs its
    per-step payloads itself: ``unpacker.pack`` of the ``*_fields``,
    :func:`actuator_payload`), :meth:`open` is the link's one-pass check of a
    received one; the signature hashes ``key + packet`` from a SHA-256 object
    that has taken the key once (``copy`` per packet, the same digest).
    """

    def __init__(self, system_id: int, component_id: int, key: bytes | None = None, link_id: int = 0,
                 timestamp0: int = 0) -> None:
        self.system_id, self.component_id = system_id, component_id
        self.key, self.link_id = key, link_id
        self.timestamp = timestamp0  # 10 us units since 2015-01-01
        self.seq = 0
        self._streams: dict[tuple[int, int, int], int] = {}
        self._heads: dict[int, tuple[bytes, bytes]] = {}  # msgid -> (header bytes after the sequence number, CRC_EXTRA)

    @property
    def key(self) -> bytes | None:
        return self._key

    @key.setter
    def key(self, key: bytes | None) -> None:
        self._key = key
        self._keyed = None if key is None else hashlib.sha256(key)  # copied per packet: sha256(key + packet)

    def _head(self, msgid: int) -> tuple[bytes, bytes]:
        head = self._heads[msgid] = (bytes((self.system_id, self.component_id, msgid & 0xFF, (msgid >> 8) & 0xFF,
                                            msgid >> 16)), _layout(msgid)[1])
        return head

    def pack(self, msgid: int, fields: tuple) -> bytes:
        layout = (_LAYOUTS.get(msgid) or _layout(msgid))[0]
        return self.seal(msgid, layout.pack(*fields))

    def seal(self, msgid: int, payload: bytes) -> bytes:
        """The packet of message ``msgid`` around ``payload`` (its full-length wire payload, as its
        ``unpacker`` packs it): trailing zeros cut, header, CRC and, with a key, the signature."""
        head, extra = self._heads.get(msgid) or self._head(msgid)
        payload = payload.rstrip(b"\0") or b"\0"
        seq = self.seq
        self.seq = (seq + 1) & 0xFF
        keyed = self._keyed
        # the CRC runs from the length byte to the end of the payload, then over CRC_EXTRA
        if keyed is None:
            body = _LEN_FLAGS_SEQ.pack(len(payload), 0, 0, seq, head) + payload
            return b"\xfd" + body + _CRC.pack(_crc_more(extra, _crc_more(body, 0xFFFF)))
        body = _LEN_FLAGS_SEQ.pack(len(payload), 1, 0, seq, head) + payload
        ts = self.timestamp
        self.timestamp = ts + 1
        tail = _SIGN_TAIL.pack(_crc_more(extra, _crc_more(body, 0xFFFF)), self.link_id, ts)[:_CRC_SIGN_TAIL_LEN]
        pkt = b"\xfd" + body + tail
        h = keyed.copy()
        h.update(pkt)
        return pkt + h.digest()[:6]

    def open(self, pkt: bytes, extra: bytes, wire: struct.Struct) -> tuple | None:
        """The link's per-packet path: ``wire.unpack_from`` of the payload (trailing zeros put back) of ``pkt``
        if it is exactly one sound, signed packet of the message whose CRC_EXTRA is ``extra`` (the caller has
        checked its id); None if anything is off or the codec does not sign (then :meth:`unpack` says what:
        it raises). Every check of :meth:`unpack` at once, in as few steps as can be; the stream's signing
        timestamp advances only when all passed."""
        keyed = self._keyed
        end = len(pkt) - 15
        if keyed is None or end < 10 or pkt[1] != end - 10 or pkt[0] != 0xFD or pkt[2] != 0x01:
            return None
        h = keyed.copy()
        h.update(pkt[:-6])
        ts = int.from_bytes(pkt[end + 3:end + 9], "little")
        stream = (pkt[end + 2], pkt[5], pkt[6])
        streams = self._streams
        if (h.digest()[:6] != pkt[-6:] or ts <= streams.get(stream, -1)
                or _crc_more(extra, _crc_more(pkt[1:end], 0xFFFF)) != pkt[end] | (pkt[end + 1] << 8)):
            return None
        streams[stream] = ts
        if ts > self.timestamp:
            self.timestamp = ts
        if end - 10 >= wire.size:
            return wire.unpack_from(pkt, 10)
        return wire.unpack_from(pkt[10:end] + _ZEROS)  # MAVLink 2 cut the payload's trailing zeros: put back

    def unpack(self, pkt: bytes) -> tuple[int, tuple]:
        """(msgid, wire-order fields) of one complete MAVLink 2 packet; raises CodecError."""
        n = len(pkt)
        if n < 12 or pkt[0] != 0xFD:
            raise CodecError("malformed", "mavlink_adapter: not a MAVLink 2 packet")
        end = 10 + pkt[1]
        signed = pkt[2] & 0x01
        if n != end + (15 if signed else 2):
            raise CodecError("malformed", f"mavlink_adapter: packet length {n} does not match header")
        msgid = pkt[7] | (pkt[8] << 8) | (pkt[9] << 16)
        got = _LAYOUTS.get(msgid)
        if got is None:
            try:
                got = _layout(msgid)
            except KeyError:
                raise CodecError("unknown", f"mavlink_adapter: unknown message id {msgid}") from None
        layout, extra, size, name = got
        if _crc_more(extra, _crc_more(pkt[1:end], 0xFFFF)) != pkt[end] | (pkt[end + 1] << 8):
            raise CodecError("crc", f"mavlink_adapter: bad CRC in {name}")
        keyed = self._keyed
        if keyed is not None:
            if not signed:
                raise CodecError("unsigned", f"mavlink_adapter: unsigned {name} rejected (signing is on)")
            h = keyed.copy()
            h.update(pkt[:-6])
            if h.digest()[:6] != pkt[-6:]:
                raise CodecError("bad_signature", f"mavlink_adapter: bad signature on {name}")
            link_id, ts_lo, ts_hi = _SIGN_TS.unpack_from(pkt, end + 2)
            ts = ts_lo | (ts_hi << 32)
            stream = (link_id, pkt[5], pkt[6])
            streams = self._streams
            if ts <= streams.get(stream, -1):
                raise CodecError("bad_signature", f"mavlink_adapter: replayed signature timestamp on {name}")
            streams[stream] = ts
            if ts > self.timestamp:
                self.timestamp = ts
        if end - 10 < size:  # MAVLink 2 cut the payload's trailing zeros
            return msgid, layout.unpack(pkt[10:end] + _ZEROS[: size + 10 - end])
        return msgid, layout.unpack_from(pkt, 10)


def split_packets(data: bytes) -> list[tuple[int, bytes]]:
    """Split a datagram holding back-to-back MAVLink 2 packets into ``(msgid, packet)``.

    Stops at the first byte that does not start a complete MAVLink 2 packet
    (the rest is returned as one ``(-1, rest)`` item so the caller can count it).
    """
    out: list[tuple[int, bytes]] = []
    i, n = 0, len(data)
    while i < n:
        if data[i] != 0xFD or i + 10 > n:
            out.append((-1, data[i:]))
            break
        length = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        if i + length > n:
            out.append((-1, data[i:]))
            break
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        out.append((msgid, data[i : i + length]))
        i += length
    return out


# The ground-station set. Each message has an ``*_args`` function giving its values in the order of
# pymavlink's ``X_encode`` (extension fields written out), so that the same values make either a pymavlink
# message (``encode_*``, the live GCS stream) or, through :func:`wire_order`, a FastCodec packet (the tlog's
# ground-station set): the bytes are the same (tested).

MSG_ID_HEARTBEAT = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
MSG_ID_SYS_STATUS = mavlink2.MAVLINK_MSG_ID_SYS_STATUS
MSG_ID_ATTITUDE = mavlink2.MAVLINK_MSG_ID_ATTITUDE
MSG_ID_GLOBAL_POSITION_INT = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_ID_VFR_HUD = mavlink2.MAVLINK_MSG_ID_VFR_HUD
MSG_ID_GPS_RAW_INT = mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT
_WIRE_ORDER: dict[int, tuple[int, Any]] = {}  # msgid -> (field count, encode order -> wire order)


def wire_order(msgid: int, args: tuple) -> tuple:
    """A message's values from encode order (all fields, extensions included) to wire order (FastCodec's)."""
    got = _WIRE_ORDER.get(msgid)
    if got is None:
        cls = mavlink2.mavlink_map[msgid]
        if any(cls.array_lengths):
            raise ValueError(f"mavlink_adapter.wire_order: {cls.msgname} has array fields (not supported)")
        perm = tuple(cls.fieldnames.index(name) for name in cls.ordered_fieldnames)
        # the permutation as one C call (itemgetter of one index would give the value, not a 1-tuple)
        got = _WIRE_ORDER[msgid] = (len(perm), operator.itemgetter(*perm) if len(perm) > 1
                                    else (lambda a, i=perm[0]: (a[i],)))
    n, permute = got
    if len(args) != n:
        raise ValueError(f"mavlink_adapter.wire_order: message {msgid} has {n} fields, got {len(args)}")
    return permute(args)


_SYS_STATUS_SENSORS = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                       | mavlink2.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | mavlink2.MAV_SYS_STATUS_SENSOR_GPS)


def heartbeat_args() -> tuple:
    """HEARTBEAT of a helicopter in HIL, armed and active (MAVLink version 3, pymavlink's default)."""
    return (mavlink2.MAV_TYPE_HELICOPTER, mavlink2.MAV_AUTOPILOT_GENERIC,
            HIL_MODE | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, mavlink2.MAV_STATE_ACTIVE, 3)


def sys_status_args() -> tuple:
    """SYS_STATUS of a simulated aircraft: sensors present and healthy, no battery model (unknown values)."""
    sensors = _SYS_STATUS_SENSORS
    # voltage UINT16_MAX, current and remaining -1: "not sent" in the MAVLink definition
    return (sensors, sensors, sensors, 0, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def gps_raw_int_args(t_s: float, state: TruthState, origin: GeoOrigin) -> tuple:
    """GPS_RAW_INT (3D fix) from a state at ``t_s`` [s]: what mavsummarize measures a flight's distance on."""
    lat, lon, alt = _ned_to_geodetic(origin, state.p_ned_m)
    v = state.v_ned_mps
    cog_cdeg = int(round(math.degrees(math.atan2(float(v[1]), float(v[0]))) % 360.0 * 100.0)) % 36000
    return (t_to_usec(t_s), mavlink2.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000.0)), 100, 150, int(round(math.hypot(float(v[0]), float(v[1])) * 100.0)), cog_cdeg, 12,
            0, 0, 0, 0, 0, 0)


def gcs_state_args(t_s: float, truth: TruthState, origin: GeoOrigin, throttle_pct: int = 0) -> list[tuple[int, tuple]]:
    """(msgid, values) of ATTITUDE, GLOBAL_POSITION_INT and VFR_HUD for a ground station from a state at ``t_s``.

    ``truth`` may be a TruthState or anything with the same ``p_ned_m``,
    ``v_ned_mps``, ``euler_rad``, ``omega_b_rps``, ``airspeed_mps`` (an
    EstimateState); ``agl_m`` falls back to height above the origin.
    """
    t_ms = int(t_s * 1000.0) & 0xFFFFFFFF
    e, w, v = truth.euler_rad, truth.omega_b_rps, truth.v_ned_mps
    lat, lon, alt = _ned_to_geodetic(origin, truth.p_ned_m)
    agl = float(getattr(truth, "agl_m", -float(truth.p_ned_m[2])))
    hdg_deg = math.degrees(float(e[2])) % 360.0
    return [
        (MSG_ID_ATTITUDE, (t_ms, float(e[0]), float(e[1]), float(e[2]), float(w[0]), float(w[1]), float(w[2]))),
        (MSG_ID_GLOBAL_POSITION_INT, (
            t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)), int(round(agl * 1000.0)),
            _i16(v[0] * 100.0), _i16(v[1] * 100.0), _i16(v[2] * 100.0), int(round(hdg_deg * 100.0)) % 36000,
        )),
        (MSG_ID_VFR_HUD, (float(truth.airspeed_mps), math.hypot(float(v[0]), float(v[1])), int(round(hdg_deg)) % 360,
                          int(throttle_pct), float(alt), -float(v[2]))),
    ]


def encode_heartbeat(mav: mavlink2.MAVLink) -> mavlink2.MAVLink_heartbeat_message:
    """HEARTBEAT of a helicopter in HIL, armed and active."""
    return mav.heartbeat_encode(*heartbeat_args())


def encode_sys_status(mav: mavlink2.MAVLink) -> mavlink2.MAVLink_sys_status_message:
    """SYS_STATUS of a simulated aircraft (:func:`sys_status_args`)."""
    return mav.sys_status_encode(*sys_status_args())


def encode_gps_raw_int(mav: mavlink2.MAVLink, t_s: float, state: TruthState, origin: GeoOrigin) -> Any:
    """GPS_RAW_INT (3D fix) from a state at ``t_s`` [s] (:func:`gps_raw_int_args`)."""
    return mav.gps_raw_int_encode(*gps_raw_int_args(t_s, state, origin))


_ENCODERS = {MSG_ID_ATTITUDE: "attitude_encode", MSG_ID_GLOBAL_POSITION_INT: "global_position_int_encode",
             MSG_ID_VFR_HUD: "vfr_hud_encode"}


def encode_gcs_state(mav: mavlink2.MAVLink, t_s: float, truth: TruthState, origin: GeoOrigin, throttle_pct: int = 0) -> list[Any]:
    """ATTITUDE, GLOBAL_POSITION_INT and VFR_HUD for a ground station from a state at ``t_s`` [s]
    (:func:`gcs_state_args`), as pymavlink messages."""
    return [getattr(mav, _ENCODERS[msgid])(*args) for msgid, args in gcs_state_args(t_s, truth, origin, throttle_pct)]

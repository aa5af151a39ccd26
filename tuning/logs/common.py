"""Shared processing for every log reader: clean, unwrap, convert, resample, assemble.

Every reader turns its messages into :class:`Stream` objects (one time base each,
SI units, NED frame) and hands them to :func:`assemble_record`, which builds the
one :class:`~tuning.record.FlightRecord` shape all readers return.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np

from planner.geodesy import GeoOrigin
from tuning.record import FlightRecord, LogFormatError

MIN_SAMPLES = 10
MAX_DEFAULT_RATE_HZ = 50.0


@contextlib.contextmanager
def quiet():
    """Silence stdout/stderr, also at the file-descriptor level.

    pymavlink's DataFlash indexer (a C extension) prints one line per bad byte
    to fd 2; a corrupt log would otherwise flood the terminal.
    """
    sink = io.StringIO()
    saved = []
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
            except OSError:
                continue
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    stream.flush()
            for fd, _ in saved:
                os.dup2(devnull, fd)
        finally:
            os.close(devnull)
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


@dataclass
class Stream:
    """One message stream: ``t`` [s] and named columns of the same length.

    ``name`` says where it came from (``"ATT"``, ``"GLOBAL_POSITION_INT"``) and is
    used in error messages and in the record's notes.
    """

    name: str
    t: np.ndarray
    cols: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(np.asarray(self.t).size)


def clean_stream(source: str, stream: Stream, required: tuple[str, ...]) -> Stream:
    """Drop non-finite rows and duplicate / non-monotonic timestamps.

    A sample is kept only if ``t`` is finite, strictly later than every sample
    kept before it, and every ``required`` column is finite there.

    Raises
    ------
    LogFormatError
        When a required column is absent or has no finite value at all (NaN-filled).
    """
    t = np.asarray(stream.t, dtype=float)
    ok = np.isfinite(t)
    cols = {}
    for key, arr in stream.cols.items():
        arr = np.asarray(arr, dtype=float)
        if arr.shape != t.shape:
            raise LogFormatError(f"{source}: {stream.name}.{key} has {arr.size} values, time has {t.size}")
        cols[key] = arr
    for key in required:
        if key not in cols:
            raise LogFormatError(f"{source}: {stream.name} has no field {key}")
        finite = np.isfinite(cols[key])
        if t.size and not finite.any():
            raise LogFormatError(f"{source}: {stream.name}.{key} is NaN-filled (no finite value)")
        ok &= finite
    keep = np.zeros(t.shape, dtype=bool)
    last = -math.inf
    for i in np.flatnonzero(ok):
        if t[i] > last:
            keep[i] = True
            last = t[i]
    return Stream(stream.name, t[keep], {k: v[keep] for k, v in cols.items()})


def wrap_pi(angle_rad: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle_rad, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def unwrap_heading(psi_rad: np.ndarray) -> np.ndarray:
    """Continuous heading [rad]: no jump larger than pi between samples."""
    return np.unwrap(np.asarray(psi_rad, dtype=float))


def geodetic_to_ned(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray,
                    origin: tuple[float, float, float] | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[float, float, float]]:
    """Flat-earth NED [m] about ``origin`` (lat_deg, lon_deg, alt_m; default: first fix), with the
    WGS-84 radii of :class:`planner.geodesy.GeoOrigin` (the projection the simulator and its MAVLink
    adapter use, so a flown tlog reads back where it was flown).
    Returns ``(x_north, y_east, z_down, origin)``.
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    alt = np.asarray(alt_m, dtype=float)
    if origin is None:
        origin = (float(lat[0]), float(lon[0]), float(alt[0]))
    lat0, lon0, alt0 = origin
    x, y = GeoOrigin(lat0, lon0, alt0).geodetic_to_ne_arrays(lat, lon)
    z = -(alt - alt0)
    return x, y, z, origin


def quaternion_to_euler(qw: np.ndarray, qx: np.ndarray, qy: np.ndarray, qz: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles [rad] (phi, theta, psi) of a body-to-NED quaternion (w, x, y, z)."""
    qw, qx, qy, qz = (np.asarray(a, dtype=float) for a in (qw, qx, qy, qz))
    norm = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    norm = np.where(norm > 0, norm, np.nan)
    qw, qx, qy, qz = qw / norm, qx / norm, qy / norm, qz / norm
    phi = np.arctan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    theta = np.arcsin(np.clip(2.0 * (qw * qy - qz * qx), -1.0, 1.0))
    psi = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return phi, theta, psi


def derivative(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """dy/dt by second-order finite differences on a possibly uneven time base."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size < 2:
        return np.zeros_like(y)
    return np.gradient(y, t, edge_order=1)


def euler_rates_to_body(phi: np.ndarray, theta: np.ndarray, phi_dot: np.ndarray,
                        theta_dot: np.ndarray, psi_dot: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body rates p, q, r [rad/s] from ZYX Euler angle rates [rad/s] (inverse kinematics)."""
    sphi, cphi = np.sin(phi), np.cos(phi)
    sth, cth = np.sin(theta), np.cos(theta)
    p = phi_dot - psi_dot * sth
    q = theta_dot * cphi + psi_dot * sphi * cth
    r = -theta_dot * sphi + psi_dot * cphi * cth
    return p, q, r


def resample(t_src: np.ndarray, y_src: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``y_src(t_src)`` at ``t_new`` (inside the source span)."""
    return np.interp(np.asarray(t_new, dtype=float), np.asarray(t_src, dtype=float),
                     np.asarray(y_src, dtype=float))


def resample_mean(t_src: np.ndarray, y_src: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Mean of ``y_src`` over a window of one target interval around each ``t_new``.

    Used for dense streams (IMU gyros at hundreds of Hz) so that resampling
    onto a slower base averages instead of aliasing.
    """
    t_src = np.asarray(t_src, dtype=float)
    y_src = np.asarray(y_src, dtype=float)
    t_new = np.asarray(t_new, dtype=float)
    if t_new.size < 2:
        return resample(t_src, y_src, t_new)
    h = float(np.median(np.diff(t_new)))
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (y_src[1:] + y_src[:-1]) * np.diff(t_src))])
    lo = np.clip(t_new - h / 2, t_src[0], t_src[-1])
    hi = np.clip(t_new + h / 2, t_src[0], t_src[-1])
    width = hi - lo
    mean = (np.interp(hi, t_src, cum) - np.interp(lo, t_src, cum)) / np.where(width > 0, width, 1.0)
    return np.where(width > 0, mean, resample(t_src, y_src, t_new))


def _is_dense(t_src: np.ndarray, t_new: np.ndarray) -> bool:
    if t_src.size < 3 or t_new.size < 3:
        return False
    return float(np.median(np.diff(t_src))) < 0.5 * float(np.median(np.diff(t_new)))


def _time_base(t_att: np.ndarray, t0: float, t1: float, rate_hz: float | None,
               max_rate_hz: float | None) -> np.ndarray:
    if rate_hz is not None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        n = int(math.floor((t1 - t0) * rate_hz + 1e-9)) + 1
        return t0 + np.arange(n) / rate_hz
    base = t_att[(t_att >= t0) & (t_att <= t1)]
    if base.size > 2:
        dt = float(np.median(np.diff(base)))
        if max_rate_hz is not None and dt > 0 and 1.0 / dt > max_rate_hz * 1.001:
            step = int(math.ceil((1.0 / dt) / max_rate_hz - 1e-3))
            base = base[::step]
    return base


def assemble_record(source: str, fmt: str, *, attitude: Stream, position: Stream,
                    velocity: Stream | None = None, rates: Stream | None = None,
                    airspeed: Stream | None = None, notes: list[str] | None = None,
                    meta: dict | None = None, rate_hz: float | None = None,
                    max_rate_hz: float | None = MAX_DEFAULT_RATE_HZ) -> FlightRecord:
    """Put the streams of one flight on one time base and return a FlightRecord.

    Parameters
    ----------
    attitude : Stream with ``phi, theta, psi`` [rad] (psi may be wrapped).
    position : Stream with ``x, y, z`` [m] NED (already relative to the first fix).
    velocity : Stream with ``vn, ve, vd`` [m/s]; None -> derived from ``position``.
    rates : Stream with ``p, q, r`` [rad/s]; None -> derived from the attitude.
    airspeed : Stream with ``airspeed`` [m/s], optional.
    rate_hz : None -> the attitude stream's own samples (decimated to <= ``max_rate_hz``,
        None: not decimated); a number -> a uniform grid at that rate.

    Notes
    -----
    The heading is unwrapped and shifted by whole turns so that ``psi[0]`` is in
    [0, 2 pi) whatever the log's convention ((-pi, pi] or [0, 360) deg). Gaps
    longer than 1 s (and 5 median intervals) in attitude or position are noted.

    Raises
    ------
    LogFormatError
        NaN-filled fields, streams that do not overlap in time, or fewer than
        ``MIN_SAMPLES`` samples on the common time base.
    """
    notes = list(notes or [])
    attitude = clean_stream(source, attitude, ("phi", "theta", "psi"))
    position = clean_stream(source, position, ("x", "y", "z"))
    for stream, what in ((attitude, "attitude"), (position, "position")):
        if len(stream) < 2:
            raise LogFormatError(f"{source}: too few {what} samples in {stream.name} "
                                 f"({len(stream)}, need >= {MIN_SAMPLES})")
    if velocity is not None:
        velocity = clean_stream(source, velocity, ("vn", "ve", "vd"))
        if len(velocity) < 2:
            notes.append(f"velocity from {velocity.name} had < 2 samples; derived from positions")
            velocity = None
    if velocity is None:
        velocity = Stream(position.name + " (differentiated)", position.t, {
            "vn": derivative(position.t, position.cols["x"]),
            "ve": derivative(position.t, position.cols["y"]),
            "vd": derivative(position.t, position.cols["z"])})
        notes.append(f"velocity derived from {position.name} positions")
    streams = [attitude, position, velocity]
    if rates is not None:
        rates = clean_stream(source, rates, ("p", "q", "r"))
        if len(rates) < 2:
            rates = None
        else:
            streams.append(rates)
    if airspeed is not None:
        airspeed = clean_stream(source, airspeed, ("airspeed",))
        if len(airspeed) < 2:
            notes.append(f"airspeed from {airspeed.name} had < 2 samples; dropped")
            airspeed = None
        else:
            streams.append(airspeed)

    # The span is where attitude and position overlap; the other streams hold
    # their end values over small gaps at the edges (np.interp).
    t0 = max(float(attitude.t[0]), float(position.t[0]))
    t1 = min(float(attitude.t[-1]), float(position.t[-1]))
    if not t1 > t0:
        names = ", ".join(f"{s.name} [{s.t[0]:.3f}, {s.t[-1]:.3f}] s" for s in (attitude, position))
        raise LogFormatError(f"{source}: attitude and position do not overlap in time ({names})")
    for s in (attitude, position):
        dt = np.diff(s.t)
        if dt.size > 2:
            k = int(np.argmax(dt))
            if dt[k] > max(1.0, 5.0 * float(np.median(dt))):
                notes.append(f"gap of {dt[k]:.1f} s in {s.name} at t={s.t[k] - t0:.1f} s "
                             "(interpolated across)")
    for s in streams[2:]:
        cover = (min(t1, float(s.t[-1])) - max(t0, float(s.t[0]))) / (t1 - t0)
        if cover < 0.9:
            notes.append(f"{s.name} covers only {100 * max(cover, 0.0):.0f}% of the flight; "
                         "end values held")
    t = _time_base(attitude.t, t0, t1, rate_hz, max_rate_hz)
    if t.size < MIN_SAMPLES:
        raise LogFormatError(f"{source}: too few samples ({t.size} on the common time base, "
                             f"need >= {MIN_SAMPLES})")

    def at(stream: Stream, key: str) -> np.ndarray:
        return resample(stream.t, stream.cols[key], t)

    # Interpolate angles continuously, then wrap the ones that are not headings.
    phi = wrap_pi(resample(attitude.t, np.unwrap(attitude.cols["phi"]), t))
    theta = wrap_pi(resample(attitude.t, np.unwrap(attitude.cols["theta"]), t))
    psi = resample(attitude.t, unwrap_heading(attitude.cols["psi"]), t)
    # One convention for every format: the first heading lies in [0, 2 pi).
    psi = psi - 2.0 * math.pi * math.floor(psi[0] / (2.0 * math.pi))
    if rates is not None:
        interp = resample_mean if _is_dense(rates.t, t) else resample
        p, q, r = (interp(rates.t, rates.cols[k], t) for k in ("p", "q", "r"))
    else:
        uphi = resample(attitude.t, np.unwrap(attitude.cols["phi"]), t)
        utheta = resample(attitude.t, np.unwrap(attitude.cols["theta"]), t)
        p, q, r = euler_rates_to_body(phi, theta, derivative(t, uphi), derivative(t, utheta),
                                      derivative(t, psi))
        notes.append(f"body rates derived from {attitude.name} attitude (Euler kinematics)")
    meta = dict(meta or {})
    meta["t0_log_s"] = float(t[0])
    return FlightRecord(
        t=t - t[0], x=at(position, "x"), y=at(position, "y"), z=at(position, "z"),
        vn=at(velocity, "vn"), ve=at(velocity, "ve"), vd=at(velocity, "vd"),
        phi=phi, theta=theta, psi=psi, p=p, q=q, r=r, source=source, format=fmt,
        airspeed=None if airspeed is None else at(airspeed, "airspeed"),
        notes=notes, meta=meta)


def geodetic_stream(name: str, t: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray,
                    alt_m: np.ndarray, meta: dict) -> Stream:
    """Position stream in NED [m] about the first finite, non-zero fix; records the origin in ``meta``."""
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    alt = np.asarray(alt_m, dtype=float)
    valid = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) & ~((lat == 0) & (lon == 0))
    x = np.full(lat.shape, np.nan)
    y = np.full(lat.shape, np.nan)
    z = np.full(lat.shape, np.nan)
    if valid.any():
        x[valid], y[valid], z[valid], origin = geodetic_to_ned(lat[valid], lon[valid], alt[valid])
        meta["origin_lat_deg"], meta["origin_lon_deg"], meta["origin_alt_m"] = origin
    return Stream(name, np.asarray(t, dtype=float), {"x": x, "y": y, "z": z})


def local_stream(name: str, t: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> Stream:
    """Position stream from local NED [m], shifted so the first finite sample is the origin."""
    x, y, z = (np.asarray(a, dtype=float) for a in (x, y, z))
    finite = np.flatnonzero(np.isfinite(x) & np.isfinite(y) & np.isfinite(z))
    if finite.size:
        i = finite[0]
        x, y, z = x - x[i], y - y[i], z - z[i]
    return Stream(name, np.asarray(t, dtype=float), {"x": x, "y": y, "z": z})

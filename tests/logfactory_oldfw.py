"""Synthetic ArduCopter 3.0.x / 3.1 DataFlash *text* logs, with those firmwares' time quirks.

Test-side only. Each writer lays the known flight of :mod:`tests.logfactory`
out the way the old firmware's logs do (message formats as in their ``FMT``
lines, one line per message, in the order the firmware wrote them):

* ArduCopter 3.0.x (``variant="3.0"``): GPS has ``Time`` (GPS time of week,
  ms) and no ``Week``; ATT and IMU have no time field; no message has a boot
  clock.
* ArduCopter 3.1 (``variant="3.1"``): GPS has ``TimeMS`` (GPS time of week,
  ms; the first one stale, as in real logs), ``Week`` and ``T`` (boot time,
  ms); ATT has no time field. ``imu=True`` adds IMU with ``TimeMS`` (boot ms).
* ``variant="3.1-noT"``: as 3.1 but GPS without ``T``, and with IMU (boot
  ``TimeMS``): GPS's ``TimeMS`` can only be told apart from the boot clock by
  its values.

Every 0.2 s: IMU (if any), GPS, then twice (at 10 Hz) CTUN, ATT, MOT, with
one more IMU before the second ATT. CTUN and MOT are filler that heliturn does
not read, as in the real logs. The file starts and ends with the clocked
messages (GPS, and a boot-clocked IMU when written), so every ATT row, and
with a boot-clocked IMU every GPS row, lies between two clocked messages. ATT at truth time ``t``
is the ``t`` sample of the flight; :func:`count_rows` counts a type's rows.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from tests.logfactory import Flight

# GPS time of week [s] at the first sample: 10 s before the end of a week, so that the
# flight crosses the week rollover (3.0.x: times must stay increasing).
TOW0_S = 604790.0
WEEK = 1774
BOOT0_S = 66.937  # boot time [s] at the first sample
STALE_TOW_S = 7.4  # the first 3.1 GPS TimeMS lags the next one by this much (as in real logs)

_FMT = {
    "3.0": {
        "GPS": ("BIBcLLeeEe", "Status,Time,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs"),
        "IMU": ("ffffff", "GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    },
    "3.1": {
        "GPS": ("BIHBcLLeeEefI", "Status,TimeMS,Week,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs,VZ,T"),
        "IMU": ("Iffffff", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    },
    "3.1-noT": {
        "GPS": ("BIHBcLLeeEef", "Status,TimeMS,Week,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs,VZ"),
        "IMU": ("Iffffff", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    },
}
_COMMON = {
    "PARM": ("Nf", "Name,Value"),
    "ATT": ("cccccCC", "RollIn,Roll,PitchIn,Pitch,YawIn,Yaw,NavYaw"),
    "CTUN": ("hcefhhhhh", "ThrIn,SonAlt,BarAlt,WPAlt,NavThr,AngBst,CRate,ThrOut,DCRate"),
    "MOT": ("hhhh", "Mot1,Mot2,Mot3,Mot4"),
}


def _idx(flight: Flight, t_s: float) -> int:
    return int(round(t_s / (flight.t[1] - flight.t[0])))


def write_oldfw_log(path: str | os.PathLike, flight: Flight, variant: str = "3.1",
                    imu: bool | None = None) -> Path:
    """Write ``flight`` as an old-firmware text log (see the module docstring); returns the path.

    ``imu=None``: IMU rows for ``"3.0"`` and ``"3.1-noT"``, none for ``"3.1"`` (as in
    the real 3.1 log, whose IMU has a format line and no rows).
    """
    if variant not in _FMT:
        raise ValueError(f"variant must be one of {sorted(_FMT)}, got {variant!r}")
    imu = variant != "3.1" if imu is None else imu
    if variant == "3.1-noT" and not imu:
        raise ValueError("variant 3.1-noT needs imu=True (IMU carries the boot clock)")
    f = flight
    version = "ArduCopter V3.0.1" if variant == "3.0" else "ArduCopter V3.1 (5c6503e2)"
    lines = ["9", "", version, "Free RAM: 1044", "APM 2",
             "FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format"]
    formats = {**_COMMON, **_FMT[variant]}
    for k, (name, (fmt, cols)) in enumerate(formats.items()):
        lines.append(f"FMT, {129 + k}, 0, {name}, {fmt}, {cols}")
    lines += ["PARM, SYSID_SW_MREV, 120.0000", "PARM, RTL_ALT, 7000.000"]
    def imu_line(t_s):
        i = _idx(f, t_s)
        gyro = f"{f.p[i]:.6f}, {f.q[i]:.6f}, {f.r[i]:.6f}, 0.000000, 0.000000, -9.806650"
        stamp = "" if variant == "3.0" else f"{int(round((BOOT0_S + t_s) * 1000.0))}, "
        return f"IMU, {stamp}{gyro}"

    n_gps = int(math.floor((f.t[-1] - f.t[0]) / 0.2 + 1e-9))  # the last GPS at or before the end
    for j in range(n_gps + 1):
        t_gps = 0.2 * j
        i = _idx(f, t_gps)
        if imu:
            lines.append(imu_line(t_gps))
        spd = math.hypot(f.vn[i], f.ve[i])
        crs = math.degrees(math.atan2(f.ve[i], f.vn[i])) % 360.0
        pos = f"{f.lat_deg[i]:.7f}, {f.lon_deg[i]:.7f}, {-f.z[i]:.2f}, {f.alt_m[i]:.2f}"
        tow_ms = int(round((TOW0_S + t_gps) * 1000.0)) % int(7 * 86400 * 1000)
        if variant == "3.0":
            lines.append(f"GPS, 3, {tow_ms}, 9, 1.80, {pos}, {spd:.2f}, {crs:.2f}")
        else:
            if j == 0:
                tow_ms -= int(STALE_TOW_S * 1000)
            boot_ms = int(round((BOOT0_S + t_gps) * 1000.0))
            tail = f", {boot_ms}" if variant == "3.1" else ""
            lines.append(f"GPS, 3, {tow_ms}, {WEEK}, 9, 1.80, {pos}, {spd:.2f}, {crs:.2f}, "
                         f"{f.vd[i]:.6f}{tail}")
        if j == n_gps:
            if imu and variant != "3.0":
                lines.append(imu_line(t_gps + 0.02))  # closes the file, after the last GPS
            break
        for t_s in (t_gps, t_gps + 0.1):
            i = _idx(f, t_s)
            lines.append("CTUN, 0, 0.00, 12.50, 0.000000, 0, 0, -2, 512, 0")
            if imu and t_s > t_gps:
                lines.append(imu_line(t_s))
            roll, pitch = math.degrees(f.phi[i]), math.degrees(f.theta[i])
            yaw = math.degrees(f.psi[i]) % 360.0
            lines.append(f"ATT, 0.00, {roll:.2f}, 0.00, {pitch:.2f}, 0.00, {yaw:.2f}, {yaw:.2f}")
            lines.append("MOT, 1420, 1420, 1420, 1420")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def count_rows(path: str | os.PathLike, mtype: str) -> int:
    """Number of ``mtype`` message lines in a text log (what ``grep -c '^ATT,'`` says)."""
    prefix = f"{mtype},"
    with open(path, encoding="utf-8", errors="replace") as fh:
        return sum(1 for line in fh if line.startswith(prefix))


def gps_span_s(flight: Flight) -> float:
    """Time [s] from the first to the last GPS message :func:`write_oldfw_log` writes."""
    return 0.2 * math.floor((flight.t[-1] - flight.t[0]) / 0.2 + 1e-9)


"""The compiled arithmetic of :meth:`harness.sim.sensors.SensorModel.sample`: one numba kernel a sample.

:func:`sample` adds to the truth what the Python sample added (the bias random walks, the white noise,
the GPS, baro, magnetometer and pitot noise of the sensors due), in the same operations and order (no
fastmath: the same bits), from the standard normals ``z`` from index ``i`` on, which it consumes in the
order the Python code took them. The bookkeeping (schedules, the block of normals, the GPS delay line,
the frame) stays in Python.

Imported where a sensor model is made (a flight is set up), not at CLI start-up.
"""

from __future__ import annotations

import math

import numpy as np

from harness.sim.jit import kernel

# the array st: the biases (state, updated in place), then the sigmas and the earth field (constants)
BG, BA = 0, 3  # gyro bias [rad/s], accelerometer bias [m/s^2], 3 each
S_BG, S_BA, S_G, S_A, S_P, S_H, S_V, S_BARO, S_MAG, S_ASPD, MAG_FIELD = 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16
N_ST = 19

# flags: the sensors due this tick besides the IMU
GPS, BARO, MAG, PITOT = 1, 2, 4, 8

# the array a sample returns: gyro, accel, GPS position, GPS velocity, magnetometer (3 each)
O_GYRO, O_ACCEL, O_GPS_P, O_GPS_V, O_MAG = 0, 3, 6, 9, 12


@kernel
def sample(st, z, i, flags, w, f, p_old, v_old, euler, alt, airspeed):
    """(values, next i, baro, pitot): ``values`` as the O_* slices (those of sensors not due are left
    unset), baro and pitot NaN when not due."""
    out = np.empty(15)
    s_bg, s_ba, s_g, s_a = st[S_BG], st[S_BA], st[S_G], st[S_A]
    # bias random walks advance once per IMU sample
    for j in range(3):
        st[BG + j] = st[BG + j] + z[i + j] * s_bg
    for j in range(3):
        st[BA + j] = st[BA + j] + z[i + 3 + j] * s_ba
    for j in range(3):
        out[O_GYRO + j] = w[j] + st[BG + j] + z[i + 6 + j] * s_g
    for j in range(3):
        out[O_ACCEL + j] = f[j] + st[BA + j] + z[i + 9 + j] * s_a
    i += 12
    if flags & GPS:
        s_p, s_h, s_v = st[S_P], st[S_H], st[S_V]
        out[O_GPS_P] = p_old[0] + s_p * z[i]
        out[O_GPS_P + 1] = p_old[1] + s_p * z[i + 1]
        out[O_GPS_P + 2] = p_old[2] + s_h * z[i + 2]
        for j in range(3):
            out[O_GPS_V + j] = v_old[j] + (0.0 + s_v * z[i + 3 + j])
        i += 6
    baro = math.nan
    if flags & BARO:
        baro = alt + (0.0 + st[S_BARO] * z[i])
        i += 1
    if flags & MAG:
        phi, theta, psi = euler[0], euler[1], euler[2]
        if math.isinf(phi) or math.isinf(theta) or math.isinf(psi):
            raise ValueError("math domain error")  # what math.cos raised in Python
        x, y, zz = st[MAG_FIELD], st[MAG_FIELD + 1], st[MAG_FIELD + 2]
        cf, sf, ct, stt = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        # euler_to_R_nb(euler).T @ field (sensors._ned_to_body)
        m0 = ct * cp * x + ct * sp * y - stt * zz
        m1 = (sf * stt * cp - cf * sp) * x + (sf * stt * sp + cf * cp) * y + sf * ct * zz
        m2 = (cf * stt * cp + sf * sp) * x + (cf * stt * sp - sf * cp) * y + cf * ct * zz
        s_m = st[S_MAG]
        out[O_MAG] = m0 + (0.0 + s_m * z[i])
        out[O_MAG + 1] = m1 + (0.0 + s_m * z[i + 1])
        out[O_MAG + 2] = m2 + (0.0 + s_m * z[i + 2])
        i += 3
    aspd = math.nan
    if flags & PITOT:
        aspd = airspeed + (0.0 + st[S_ASPD] * z[i])
        i += 1
    return out, i, baro, aspd


# HIL_SENSOR's ISA and pitot constants (harness.sim.mavlink_adapter's, which does not import numba)
_P0_PA, _T0_K, _LAPSE_KPM, _ISA_EXP, _RHO0 = 101325.0, 288.15, 0.0065, 5.25588, 1.225
N_WIRE = 13  # HIL_SENSOR's float fields in wire order after time_usec: accel, gyro, mag, abs/diff pressure, alt, temp


@kernel
def sample_wire(st, z, i, flags, w, f, p_old, v_old, euler, alt, airspeed, t, rec, k):
    """:func:`sample`, and what the sim node sends and records of it: HIL_SENSOR's float fields (``wire``,
    :data:`N_WIRE`: ``mavlink_adapter.hil_sensor_fields`` of the frame, the same operations; ``ok`` False where
    that function would not give floats, the ISA pressure of a negative base, and the caller takes it) and row
    ``k`` of the loop's sensor record ``rec`` (``harness.sim.loop._SENSOR_COLUMNS`` raw: t, gyro, accel, GPS
    position or NaN, baro or NaN, pitot or NaN). Returns (values, next i, baro, pitot, wire, ok)."""
    out, i, baro, aspd = sample(st, z, i, flags, w, f, p_old, v_old, euler, alt, airspeed)
    wire = np.zeros(N_WIRE)
    for j in range(3):
        wire[j] = out[O_ACCEL + j]
        wire[3 + j] = out[O_GYRO + j]
    ok = True
    if flags & MAG:
        for j in range(3):
            wire[6 + j] = out[O_MAG + j]
    if flags & BARO:
        base = 1.0 - _LAPSE_KPM * baro / _T0_K
        if base < 0.0:
            ok = False  # (Python's ** gives a complex number there)
        wire[9] = _P0_PA * base ** _ISA_EXP / 100.0
        wire[11] = baro
        wire[12] = _T0_K - _LAPSE_KPM * baro - 273.15
    if flags & PITOT:
        wire[10] = math.copysign(0.5 * _RHO0 * aspd * aspd / 100.0, aspd)
    r = rec[k]
    r[0] = t
    for j in range(6):
        r[1 + j] = out[j]
    for j in range(3):
        r[7 + j] = out[O_GPS_P + j] if flags & GPS else math.nan
    r[10] = baro
    r[11] = aspd
    return out, i, baro, aspd, wire, ok


def warm() -> None:
    """Compile :func:`sample` (or load it from numba's disk cache) for the argument types a flight passes."""
    a = np.zeros(17)
    sample(np.zeros(N_ST), np.zeros(64), 0, GPS | BARO | MAG | PITOT, a[9:12], a[12:15], a[0:3], a[3:6], a[6:9],
           300.0, 36.0)
    sample_wire(np.zeros(N_ST), np.zeros(64), 0, GPS | BARO | MAG | PITOT, a[9:12], a[12:15], a[0:3], a[3:6], a[6:9],
                300.0, 36.0, 0.0, np.zeros((1, 12)), 0)

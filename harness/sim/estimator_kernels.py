"""The online filter's step (:class:`harness.sim.estimator.OnlineEstimator`) as one compiled kernel.

One call per :meth:`~harness.sim.estimator.OnlineEstimator.update` (:func:`update`: input check, strapdown, the
aiding sums, on fusion ticks the covariance prediction, the stacked measurement update with its NIS gate and the
injection, the health checks, and the estimate), one call per offline pass (:func:`run_pass`, over the whole
frame arrays). The arithmetic is the Python filter's, in its order: the scalar sums as written (numba without
fastmath neither reassociates nor fuses them), the 16x16 products through ``np.dot`` (numba calls BLAS ``dgemm``
as numpy does: the same bits, tested against filterpy's own ``KalmanFilter``), and the SPD solves through
LAPACK's ``dposv`` (scipy's, the one ``scipy.linalg.lapack.dposv`` calls), on Fortran-order copies as scipy's
wrapper passes them. ``math.fsum`` is CPython's algorithm (exactly rounded), written out.

What stays in Python (:mod:`.estimator`): the first frame's alignment, the heading alignment on the first
magnetometer sample, the SVD re-orthonormalisation every 50 injections (numpy's LAPACK), and the error
messages. The kernel stops and returns a code at those points; the caller does its part and resumes the kernel
at the same place (``phase``).
"""

from __future__ import annotations

import math

import llvmlite.binding as _llvm
import numpy as np
from numba import types
from numba.extending import get_cython_function_address

from .jit import kernel

# LAPACK dposv, by symbol name (resolved when a cached kernel is loaded, so the cache stays valid across processes)
_llvm.add_symbol("heliturn_estimator_dposv", get_cython_function_address("scipy.linalg.cython_lapack", "dposv"))
_vp = types.voidptr
_dposv = types.ExternalFunction("heliturn_estimator_dposv", types.void(_vp, _vp, _vp, _vp, _vp, _vp, _vp, _vp))

# -- layout of the float state ``fs`` ---------------------------------------------------------------------------
P_, V_, R_, BG_, BA_, BB_ = 0, 3, 6, 15, 18, 21
PG_, PA_, FN_, RS_, MS_ = 22, 25, 28, 31, 40  # previous gyro, accel; sums of f_n, R_nb, magnetometer innovations
BS_, ASPD_, AY_, BREF_, T_ = 43, 44, 45, 46, 47  # baro sum, filtered airspeed, ay, baro reference (NaN: none), t
NIS_ = 48  # last NIS of mag, baro, gps (NaN: none yet)
ERR_ = 51  # a value for an error message (NIS, 1-sigma)
NF = 52
# -- layout of the int state ``is_`` ------------------------------------------------------------------------------
STARTED, HDG_AL, GPS_AL, NPRED, NINJ, SSF, MAGN, BARON = 0, 1, 2, 3, 4, 5, 6, 7
REJ = 8  # rejections of mag, baro, gps
HCNT, HHEAD, NFRAMES, MS, ERRI = 11, 12, 13, 14, 15  # hist count, next write row; frames; rows of S; error index
NI = 16
# -- constants ``cs`` -----------------------------------------------------------------------------------------------
C_DT, C_AGAIN, C_YGAIN, C_GATE, C_MAXREJ, C_FSTEPS, C_RBARO, C_RMAG, C_RGPS, C_MAGN, C_LAT = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 14, 17)
NC = 18
# -- input flags ------------------------------------------------------------------------------------------------------
HAS_MAG, HAS_BARO, HAS_ASPD, HAS_GPSP, HAS_GPSV = 1, 2, 4, 8, 16
# -- codes ------------------------------------------------------------------------------------------------------------
OK, NON_FINITE, ALIGN_HEADING, REORTHO, REJECTED, COV_BAD, SIGMA, STATE_BAD = 0, 1, 2, 3, 4, 5, 6, 7
G = 9.80665


@kernel
def fsum(a, lo, hi):
    """``math.fsum(a[lo:hi])``: CPython's msum (Shewchuk) with its final correction; NaN for the cases CPython
    raises on (intermediate overflow, inf - inf)."""
    partials = np.empty(hi - lo + 1)
    n = 0
    special = 0.0
    inf_sum = 0.0
    for idx in range(lo, hi):
        x = a[idx]
        xsave = x
        i = 0
        for j in range(n):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi_ = x + y
            yr = hi_ - x
            lo_ = y - yr
            if lo_ != 0.0:
                partials[i] = lo_
                i += 1
            x = hi_
        n = i
        if x != 0.0:
            if not math.isfinite(x):
                if math.isfinite(xsave):
                    return math.nan  # intermediate overflow (CPython: OverflowError)
                if math.isinf(xsave):
                    inf_sum += xsave
                special += xsave
                n = 0
            else:
                partials[n] = x
                n += 1
    if special != 0.0:
        if math.isnan(inf_sum):
            return math.nan  # -inf + inf (CPython: ValueError)
        return special
    hi_ = 0.0
    lo_ = 0.0
    if n > 0:
        n -= 1
        hi_ = partials[n]
        while n > 0:
            x = hi_
            n -= 1
            y = partials[n]
            hi_ = x + y
            yr = hi_ - x
            lo_ = y - yr
            if lo_ != 0.0:
                break
        if n > 0 and ((lo_ < 0.0 and partials[n - 1] < 0.0) or (lo_ > 0.0 and partials[n - 1] > 0.0)):
            y = lo_ * 2.0
            x = hi_ + y
            yr = x - hi_
            if y == yr:
                hi_ = x
    return hi_


@kernel
def spd_solve(S, b):
    """``scipy.linalg.lapack.dposv(S, b)[1]`` (``b`` (m, k)): Fortran-order copies, upper triangle, as scipy's
    wrapper passes them; numpy's general solve where S is not positive definite (as the Python filter)."""
    m = S.shape[0]
    a = np.ascontiguousarray(S.T)
    x = np.ascontiguousarray(b.T)
    ints = np.empty(5, np.int32)
    ints[0] = m
    ints[1] = b.shape[1]
    ints[2] = m
    ints[3] = m
    ints[4] = 0
    uplo = np.empty(1, np.uint8)
    uplo[0] = 85  # 'U'
    _dposv(uplo.ctypes, ints[0:].ctypes, ints[1:].ctypes, a.ctypes, ints[2:].ctypes, x.ctypes, ints[3:].ctypes,
           ints[4:].ctypes)
    if ints[4] != 0:
        return np.asfortranarray(np.linalg.solve(S, b))
    return x.T


@kernel
def _kf_update(P, z, Rm, H, eye16):
    """filterpy's ``KalmanFilter.update(z, R, H)`` from the zero error state: returns x, P, S."""
    m = H.shape[0]
    HT = H.T
    PHT = np.dot(P, HT)
    S = np.dot(H, PHT) + Rm
    K = np.dot(PHT, spd_solve(S, np.eye(m)))
    x = np.zeros((16, 1)) + np.dot(K, z)
    I_KH = eye16 - np.dot(K, H)
    Pn = np.dot(np.dot(I_KH, P), I_KH.T) + np.dot(np.dot(K, Rm), K.T)
    return x, Pn, S


@kernel(inline="always")
def _predict(fs, is_, cs, P, F, F_idx, Q):
    n = is_[NPRED]
    T = n * cs[C_DT]
    h = 0.5 * T * T
    inv_n = 1.0 / n
    r0, r1, r2 = fs[RS_] * inv_n, fs[RS_ + 1] * inv_n, fs[RS_ + 2] * inv_n
    r3, r4, r5 = fs[RS_ + 3] * inv_n, fs[RS_ + 4] * inv_n, fs[RS_ + 5] * inv_n
    r6, r7, r8 = fs[RS_ + 6] * inv_n, fs[RS_ + 7] * inv_n, fs[RS_ + 8] * inv_n
    fx, fy, fz = fs[FN_] * inv_n, fs[FN_ + 1] * inv_n, fs[FN_ + 2] * inv_n
    nfx, nfy, nfz = -fx, -fy, -fz
    mT, mh = -T, -h
    zT, zh = mT * 0.0, mh * 0.0
    vals = np.empty(57)
    vals[0] = T
    vals[1] = T
    vals[2] = T
    b = np.array([zT, mT * nfz, mT * fy, mT * fz, zT, mT * nfx, mT * nfy, mT * fx, zT])
    vals[3:12] = b
    TR = np.array([mT * r0, mT * r1, mT * r2, mT * r3, mT * r4, mT * r5, mT * r6, mT * r7, mT * r8])
    vals[12:21] = TR
    vals[21:30] = TR
    b = np.array([zh, mh * nfz, mh * fy, mh * fz, zh, mh * nfx, mh * nfy, mh * fx, zh])
    vals[30:39] = b
    b = np.array([mh * r0, mh * r1, mh * r2, mh * r3, mh * r4, mh * r5, mh * r6, mh * r7, mh * r8])
    vals[39:48] = b
    b = np.array([h * (nfz * r3 + fy * r6), h * (nfz * r4 + fy * r7), h * (nfz * r5 + fy * r8),
                  h * (fz * r0 - fx * r6), h * (fz * r1 - fx * r7), h * (fz * r2 - fx * r8),
                  h * (nfy * r0 + fx * r3), h * (nfy * r1 + fx * r4), h * (nfy * r2 + fx * r5)])
    vals[48:57] = b
    Ff = F.reshape(256)
    for i in range(57):
        Ff[F_idx[i]] = vals[i]
    Pn = np.dot(np.dot(F, P), F.T) + Q * n
    P[:, :] = Pn
    for i in range(3):
        fs[FN_ + i] = 0.0
    for i in range(9):
        fs[RS_ + i] = 0.0
    is_[NPRED] = 0


@kernel(inline="always")
def _expm_so3(x, y, z):
    """exp([x, y, z]x) by Rodrigues, row-major: :func:`harness.sim.estimator._expm_so3_list`'s operations, for
    the injection (R <- exp(dtheta) R) and the strapdown (R <- R exp(w dt)); inlined, so the same bits."""
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return (1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z,
            a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z,
            -a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y))


@kernel(inline="always")
def _mul33(a, b):
    """The 3x3 product a b of two row-major 9-tuples, each entry summed left to right (as :func:`harness.sim.
    estimator._mul33`)."""
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8], a[3] * b[0] + a[4] * b[3] + a[5] * b[6],
            a[3] * b[1] + a[4] * b[4] + a[5] * b[7], a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


@kernel(inline="always")
def _set_R(fs, m):
    """The attitude R_nb (row-major) in the state array from a 9-tuple."""
    for i in range(9):
        fs[R_ + i] = m[i]


@kernel(inline="always")
def _inject(fs, is_, hist, dx):
    for i in range(3):
        fs[P_ + i] = fs[P_ + i] + dx[i]
    for i in range(3):
        fs[V_ + i] = fs[V_ + i] + dx[3 + i]
    L = hist.shape[0]
    for c in range(is_[HCNT]):
        row = (is_[HHEAD] - is_[HCNT] + c) % L
        for i in range(6):
            hist[row, i] += dx[i]
    _set_R(fs, _mul33(_expm_so3(dx[6], dx[7], dx[8]), (fs[R_], fs[R_ + 1], fs[R_ + 2], fs[R_ + 3], fs[R_ + 4],
                                                       fs[R_ + 5], fs[R_ + 6], fs[R_ + 7], fs[R_ + 8])))
    is_[NINJ] += 1
    for i in range(3):
        fs[BG_ + i] = fs[BG_ + i] + dx[9 + i]
    for i in range(3):
        fs[BA_ + i] = fs[BA_ + i] + dx[12 + i]
    fs[BB_] += dx[15]
    if is_[NINJ] % 50 == 0:
        return REORTHO  # the caller re-orthonormalises R (numpy's SVD), then resumes at the health checks
    return OK


@kernel
def _update(fs, is_, cs, P, S_out, hist, Hall, eye16, ys, rs, rows, ngroups, groups, gstart):
    """The stacked update of ``ngroups`` groups (``groups``: 0 mag, 1 baro, 2 gps; rows ``gstart[g]:gstart[g+1]``
    of the ``m`` measurements ``ys``, variances ``rs``, rows of ``Hall``), gated; the error injected."""
    m = gstart[ngroups]
    H = np.empty((m, 16))
    Rm = np.zeros((m, m))
    z = np.empty((m, 1))
    for i in range(m):
        H[i, :] = Hall[rows[i]]
        Rm[i, i] = rs[i]
        z[i, 0] = ys[i]
    mask = np.zeros((m, m))
    for g in range(ngroups):
        for i in range(gstart[g], gstart[g + 1]):
            for j in range(gstart[g], gstart[g + 1]):
                mask[i, j] = 1.0
    P0 = P.copy()
    x, Pn, S = _kf_update(P0, z, Rm, H, eye16)
    sol = spd_solve(S * mask, z)
    yw = np.empty(m)
    for i in range(m):
        yw[i] = z[i, 0] * sol[i, 0]
    accepted = np.zeros(3, np.bool_)
    n_acc = 0
    gate = cs[C_GATE]
    for g in range(ngroups):
        grp = groups[g]
        nis = fsum(yw, gstart[g], gstart[g + 1])
        fs[NIS_ + grp] = nis
        mg = gstart[g + 1] - gstart[g]
        if not math.isfinite(nis) or nis > gate * mg / 3.0 + 10.0:
            is_[REJ + grp] += 1
            if is_[REJ + grp] >= cs[C_MAXREJ]:
                fs[ERR_] = nis
                is_[ERRI] = grp
                S_out[:m, :m] = S
                is_[MS] = m
                return REJECTED
        else:
            is_[REJ + grp] = 0
            accepted[g] = True
            n_acc += 1
    if n_acc < ngroups:
        if n_acc == 0:
            S_out[:m, :m] = S
            is_[MS] = m
            return OK
        ma = 0
        for g in range(ngroups):
            if accepted[g]:
                ma += gstart[g + 1] - gstart[g]
        idx = np.empty(ma, np.int64)
        k = 0
        for g in range(ngroups):
            if accepted[g]:
                for i in range(gstart[g], gstart[g + 1]):
                    idx[k] = i
                    k += 1
        H2 = np.empty((ma, 16))
        R2 = np.empty((ma, ma))
        z2 = np.empty((ma, 1))
        for i in range(ma):
            H2[i, :] = H[idx[i]]
            z2[i, 0] = z[idx[i], 0]
            for j in range(ma):
                R2[i, j] = Rm[idx[i], idx[j]]
        x, Pn, S = _kf_update(P0, z2, R2, H2, eye16)
        m = ma
    P[:, :] = Pn
    S_out[:m, :m] = S
    is_[MS] = m
    return _inject(fs, is_, hist, x[:, 0])


@kernel(inline="always")
def _health(fs, is_, P, sig_limits):
    total = 0.0
    for i in range(16):
        for j in range(16):
            total += P[i, j]
    if not math.isfinite(total):
        return COV_BAD
    dmin = P[0, 0]
    for i in range(16):
        dmin = min(dmin, P[i, i])
    if dmin < 0:
        return COV_BAD
    for blk in range(3):  # position, velocity, attitude
        if is_[GPS_AL] or blk == 2:
            d = P[3 * blk, 3 * blk]
            for i in range(1, 3):
                d = max(d, P[3 * blk + i, 3 * blk + i])
            s = math.sqrt(d)
            if s > sig_limits[blk]:
                fs[ERR_] = s
                is_[ERRI] = blk
                return SIGMA
    for i in range(15):
        if not math.isfinite(fs[i]):
            return STATE_BAD
    return OK


@kernel(inline="always")
def _step(fs, is_, cs, P, S_out, hist, Hall, eye16, F, F_idx, Q, sig_limits, t, gyro, accel, mag, baro, aspd,
          gps_p, gps_v, has, phase):
    """One frame through the filter (``_ReferenceEstimator._advance``), from ``phase`` (0 the start, 1 after the
    heading alignment, 2 the health checks after a re-orthonormalisation). Returns a code (OK when the frame is
    done)."""
    if phase == 0:
        fs[T_] = t
        total = gyro[0] + gyro[1] + gyro[2] + accel[0] + accel[1] + accel[2]
        if has & HAS_MAG:
            total += mag[0] + mag[1] + mag[2]
        if has & HAS_GPSP:
            total += gps_p[0] + gps_p[1] + gps_p[2]
        if has & HAS_GPSV:
            total += gps_v[0] + gps_v[1] + gps_v[2]
        if has & HAS_BARO:
            total += baro
        if has & HAS_ASPD:
            total += aspd
        if not math.isfinite(total):
            return NON_FINITE
        if not is_[STARTED]:
            return NON_FINITE + 100  # not reached: the first frame runs in Python (OnlineEstimator.update)
        dt = cs[C_DT]
        h = 0.5 * dt
        wx = 0.5 * (fs[PG_] + gyro[0]) - fs[BG_]
        wy = 0.5 * (fs[PG_ + 1] + gyro[1]) - fs[BG_ + 1]
        wz = 0.5 * (fs[PG_ + 2] + gyro[2]) - fs[BG_ + 2]
        fx = 0.5 * (fs[PA_] + accel[0]) - fs[BA_]
        fy = 0.5 * (fs[PA_ + 1] + accel[1]) - fs[BA_ + 1]
        fz = 0.5 * (fs[PA_ + 2] + accel[2]) - fs[BA_ + 2]
        for i in range(3):
            fs[PG_ + i] = gyro[i]
            fs[PA_ + i] = accel[i]
        mx, my, mz = fx + h * (wy * fz - wz * fy), fy + h * (wz * fx - wx * fz), fz + h * (wx * fy - wy * fx)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = (fs[R_], fs[R_ + 1], fs[R_ + 2], fs[R_ + 3], fs[R_ + 4], fs[R_ + 5],
                                              fs[R_ + 6], fs[R_ + 7], fs[R_ + 8])
        fn0 = r0 * mx + r1 * my + r2 * mz
        fn1 = r3 * mx + r4 * my + r5 * mz
        fn2 = r6 * mx + r7 * my + r8 * mz
        a2 = fn2 + G
        p0, p1, p2, v0, v1, v2 = fs[P_], fs[P_ + 1], fs[P_ + 2], fs[V_], fs[V_ + 1], fs[V_ + 2]
        fs[P_] = p0 + (v0 + h * fn0) * dt
        fs[P_ + 1] = p1 + (v1 + h * fn1) * dt
        fs[P_ + 2] = p2 + (v2 + h * a2) * dt
        fs[V_] = v0 + fn0 * dt
        fs[V_ + 1] = v1 + fn1 * dt
        fs[V_ + 2] = v2 + a2 * dt
        _set_R(fs, _mul33((r0, r1, r2, r3, r4, r5, r6, r7, r8), _expm_so3(wx * dt, wy * dt, wz * dt)))
        fs[FN_] += fn0
        fs[FN_ + 1] += fn1
        fs[FN_ + 2] += fn2
        fs[RS_] = fs[RS_] + r0
        fs[RS_ + 1] = fs[RS_ + 1] + r1
        fs[RS_ + 2] = fs[RS_ + 2] + r2
        fs[RS_ + 3] = fs[RS_ + 3] + r3
        fs[RS_ + 4] = fs[RS_ + 4] + r4
        fs[RS_ + 5] = fs[RS_ + 5] + r5
        fs[RS_ + 6] = fs[RS_ + 6] + r6
        fs[RS_ + 7] = fs[RS_ + 7] + r7
        fs[RS_ + 8] = fs[RS_ + 8] + r8
        is_[NPRED] += 1
        return after_strapdown(fs, is_, cs, P, S_out, hist, Hall, eye16, F, F_idx, Q, sig_limits, mag, baro,
                               gps_p, gps_v, has, 0)
    return after_strapdown(fs, is_, cs, P, S_out, hist, Hall, eye16, F, F_idx, Q, sig_limits, mag, baro,
                           gps_p, gps_v, has, phase)


@kernel(inline="always")
def after_strapdown(fs, is_, cs, P, S_out, hist, Hall, eye16, F, F_idx, Q, sig_limits, mag, baro, gps_p, gps_v,
                    has, phase):
    """The rest of a frame after the strapdown (or the first frame's alignment): the delayed-fix history, the
    aiding sums, the fusion tick. ``phase`` as :func:`step`'s."""
    if phase == 0:
        L = hist.shape[0]
        row = is_[HHEAD]
        for i in range(3):
            hist[row, i] = fs[P_ + i]
            hist[row, 3 + i] = fs[V_ + i]
        is_[HHEAD] = (row + 1) % L
        if is_[HCNT] < L:
            is_[HCNT] += 1
        if has & HAS_MAG and not is_[HDG_AL]:
            return ALIGN_HEADING
    if phase <= 1:
        if has & HAS_MAG:  # heading aligned here (phase 1 comes after the alignment)
            if phase == 0:
                bx, by, bz = mag[0], mag[1], mag[2]
                fs[MS_] += fs[R_] * bx + fs[R_ + 1] * by + fs[R_ + 2] * bz - cs[C_MAGN]
                fs[MS_ + 1] += fs[R_ + 3] * bx + fs[R_ + 4] * by + fs[R_ + 5] * bz - cs[C_MAGN + 1]
                fs[MS_ + 2] += fs[R_ + 6] * bx + fs[R_ + 7] * by + fs[R_ + 8] * bz - cs[C_MAGN + 2]
                is_[MAGN] += 1
        if has & HAS_BARO and is_[GPS_AL]:
            if math.isnan(fs[BREF_]):
                fs[BREF_] = baro + fs[P_ + 2]
            else:
                fs[BS_] += baro - fs[BREF_] - (-fs[P_ + 2] + fs[BB_])
                is_[BARON] += 1
        is_[SSF] += 1
        if has & HAS_GPSP or is_[SSF] >= cs[C_FSTEPS]:
            code = _fuse(fs, is_, cs, P, S_out, hist, Hall, eye16, F, F_idx, Q, gps_p, gps_v, has)
            if code != OK:
                return code
        else:
            is_[NFRAMES] += 1
            return OK
    code = _health(fs, is_, P, sig_limits)
    if code != OK:
        return code
    is_[NFRAMES] += 1
    return OK


@kernel(inline="always")
def _fuse(fs, is_, cs, P, S_out, hist, Hall, eye16, F, F_idx, Q, gps_p, gps_v, has):
    if is_[NPRED]:
        _predict(fs, is_, cs, P, F, F_idx, Q)
    is_[SSF] = 0
    ys = np.empty(10)
    rs = np.empty(10)
    rows = np.empty(10, np.int64)
    groups = np.empty(3, np.int64)
    gstart = np.zeros(4, np.int64)
    ng = 0
    m = 0
    if is_[MAGN]:
        n = is_[MAGN]
        for i in range(3):
            ys[m + i] = fs[MS_ + i] / n
            rs[m + i] = cs[C_RMAG] / n
            rows[m + i] = i
            fs[MS_ + i] = 0.0
        m += 3
        groups[ng] = 0
        ng += 1
        gstart[ng] = m
        is_[MAGN] = 0
    if is_[BARON]:
        n = is_[BARON]
        ys[m] = fs[BS_] / n
        rs[m] = cs[C_RBARO] / n
        rows[m] = 3
        m += 1
        groups[ng] = 1
        ng += 1
        gstart[ng] = m
        fs[BS_] = 0.0
        is_[BARON] = 0
    if has & HAS_GPSP and has & HAS_GPSV:
        if not is_[GPS_AL]:
            lat = cs[C_LAT]
            for i in range(3):
                fs[P_ + i] = gps_p[i] + gps_v[i] * lat
                fs[V_ + i] = gps_v[i]
            L = hist.shape[0]
            for i in range(3):
                hist[0, i] = fs[P_ + i]
                hist[0, 3 + i] = fs[V_ + i]
            is_[HCNT] = 1
            is_[HHEAD] = 1 % L
            for i in range(6):
                for j in range(16):
                    P[i, j] = 0.0
                    P[j, i] = 0.0
            for i in range(3):
                P[i, i] = cs[C_RGPS + i] + 1.0
                P[3 + i, 3 + i] = cs[C_RGPS + 3 + i] + 0.1
            is_[GPS_AL] = 1
        else:
            L = hist.shape[0]
            ref = (is_[HHEAD] - is_[HCNT]) % L  # the oldest row kept
            for i in range(3):
                ys[m + i] = gps_p[i] - hist[ref, i]
                ys[m + 3 + i] = gps_v[i] - hist[ref, 3 + i]
            for i in range(6):
                rs[m + i] = cs[C_RGPS + i]
                rows[m + i] = 4 + i
            m += 6
            groups[ng] = 2
            ng += 1
            gstart[ng] = m
    if ng:
        return _update(fs, is_, cs, P, S_out, hist, Hall, eye16, ys, rs, rows, ng, groups, gstart)
    return OK


@kernel(inline="always")
def estimate(fs, cs, t, gyro, accel, aspd, has):
    """The estimate after a frame: (p, v, euler, omega, phi_dot, airspeed (NaN: none yet), ay), 15 floats."""
    out = np.empty(15)
    phi = math.atan2(fs[R_ + 7], fs[R_ + 8])
    theta = -math.asin(max(-1.0, min(1.0, fs[R_ + 6])))
    psi = math.atan2(fs[R_ + 3], fs[R_])
    p, q, r = gyro[0] - fs[BG_], gyro[1] - fs[BG_ + 1], gyro[2] - fs[BG_ + 2]
    out[12] = p + math.tan(theta) * (q * math.sin(phi) + r * math.cos(phi))
    if has & HAS_ASPD:
        if math.isnan(fs[ASPD_]):
            fs[ASPD_] = aspd
        else:
            fs[ASPD_] += (aspd - fs[ASPD_]) * cs[C_AGAIN]
    fs[AY_] += (accel[1] - fs[BA_ + 1] - fs[AY_]) * cs[C_YGAIN]
    for i in range(6):
        out[i] = fs[i]
    out[6], out[7], out[8] = phi, theta, psi
    out[9], out[10], out[11] = p, q, r
    out[13] = fs[ASPD_]
    out[14] = fs[AY_]
    return out


@kernel(inline="always")
def step(fs, is_, M, K, hist, t, gyro, accel, mag, baro, aspd, gps_p, gps_v, has, phase):
    """One frame through the filter (:func:`_step`) on the state as :class:`~harness.sim.estimator.OnlineEstimator`
    keeps it, in few arrays (each argument costs the call ~0.1 us): ``fs`` the float state, then the constants
    (``NC``) and the three 1-sigma limits; ``is_`` the int state, then the 57 indices of F's blocks; ``M`` (3, 16,
    16) P, F and S (top-left block); ``K`` (3, 16, 16) Q, the identity and the stacked H of all groups (10 rows)."""
    return _step(fs, is_, fs[NF:NF + NC], M[0], M[2], hist, K[2], K[1], M[1], is_[NI:NI + 57], K[0],
                 fs[NF + NC:NF + NC + 3], t, gyro, accel, mag, baro, aspd, gps_p, gps_v, has, phase)


@kernel
def update(fs, is_, M, K, hist, t, gyro, accel, mag, baro, aspd, gps_p, gps_v, has, phase):
    """:func:`step`, then (when the frame is done) :func:`estimate`. Returns (code, estimate or an empty array)."""
    code = step(fs, is_, M, K, hist, t, gyro, accel, mag, baro, aspd, gps_p, gps_v, has, phase)
    if code != OK:
        return code, np.empty(0)
    return code, estimate(fs, fs[NF:NF + NC], t, gyro, accel, aspd, has)


@kernel
def run_pass(fs, is_, M, K, hist, t, gyro, accel, mag, baro, aspd, gps_p, gps_v, has, k0, phase, rec):
    """Frames ``k0`` on (arrays over all frames) through :func:`step`, from ``phase`` at frame ``k0``; after each
    frame ``rec[k]`` = (R_nb (9), gyro bias, accel bias, baro bias). Returns (code, frame it stopped at)."""
    n = t.shape[0]
    for k in range(k0, n):
        code = step(fs, is_, M, K, hist, t[k], gyro[k], accel[k], mag[k], baro[k], aspd[k], gps_p[k], gps_v[k], has[k],
                    phase if k == k0 else 0)
        if code != OK:
            return code, k
        for i in range(16):
            rec[k, i] = fs[R_ + i]
    return OK, n

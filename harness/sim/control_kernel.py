"""The compiled step of :class:`harness.sim.control.TurnController`: its four control laws in one numba kernel.

:func:`command` is :meth:`TurnController.command` as it was written in plain floats (issue 16), the same
operations in the same order (no fastmath: the same bits, apart from ``math.hypot``, which is the C
library's here and CPython's own algorithm in Python: at most an ulp apart). One call per control step
on preallocated arrays: the controller's state ``s`` (updated in place), its parameters ``prm`` (gains
and references, :data:`PRM_NAMES`) and the plan's columns ``plan`` (t, x, y, psi, phi, phi_dot).

Imported where a controller is made (a flight is set up), not at CLI start-up: numba stays out of the
commands that do not fly.
"""

from __future__ import annotations

import math

from harness.sim.jit import kernel
from planner.units import G_MPS2

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_D2R = math.pi / 180.0  # math.radians, as CPython and numba write it
_R2D = 180.0 / math.pi  # math.degrees
_G = float(G_MPS2)

# the state s: a flag (0 until the first command), then what the Python controller kept as attributes
S_STARTED, S_T_PREV, S_I_ROLL, S_I_PEDAL, S_I_COLL, S_I_LONG, S_CORR_F, S_CORR_RL, S_PHI_B, S_PSI_B, \
    S_WN, S_WE, S_DRIFT_N, S_DRIFT_E = range(14)
N_STATE = 14

# the parameters prm: the gains used per step, then the controller's references
PRM_NAMES = ("roll_kp_per_deg", "roll_ki_per_deg_s", "roll_rate_ff_per_deg_s", "roll_rate_kd_per_deg_s",
             "pedal_kr_per_deg_s", "pedal_kbeta_per_deg", "pedal_ki_per_deg_s", "pedal_kay_per_mps2",
             "coll_kh_per_m", "coll_kv_per_mps", "coll_ki_per_m_s", "coll_ff_per_g",
             "long_kv_per_mps", "long_ki_per_m", "long_q_ff_per_rad_s",
             "course_gain_per_s", "cross_track_gain_deg_per_m", "cross_track_max_deg", "bank_correction_max_deg",
             "bank_correction_tau_s", "bank_correction_rate_max_deg_s", "roll_envelope_margin_s",
             "roll_envelope_clip_correction", "roll_envelope_clip_total", "roll_envelope_error_deg",
             "integrator_limit", "bank_blend_tau_s", "heading_blend_tau_s", "wind_filter_s", "wind_track_s",
             # the controller's own
             "trim_bank_rad", "turn_start_s", "duration_s", "altitude_ref_m", "airspeed_ref_mps", "trim_ay_mps2",
             "v_end_mps", "env_lo_rps", "env_hi_rps", "has_epoch", "air_mass_epoch_s")
(P_ROLL_KP, P_ROLL_KI, P_ROLL_FF, P_ROLL_KD, P_PED_KR, P_PED_KBETA, P_PED_KI, P_PED_KAY, P_COLL_KH, P_COLL_KV,
 P_COLL_KI, P_COLL_FF, P_LONG_KV, P_LONG_KI, P_LONG_QFF, P_COURSE, P_CT_GAIN, P_CT_MAX, P_CORR_MAX, P_CORR_TAU,
 P_CORR_RATE, P_ENV_MARGIN_S, P_CLIP_CORR, P_CLIP_TOTAL, P_ENV_ERR, P_I_LIM, P_BANK_BLEND, P_HEAD_BLEND,
 P_WIND_FILTER, P_WIND_TRACK, P_TRIM_BANK, P_TURN_START, P_DURATION, P_ALT_REF, P_V_REF, P_TRIM_AY, P_V_END,
 P_ENV_LO, P_ENV_HI, P_HAS_EPOCH, P_EPOCH) = range(len(PRM_NAMES))

# the plan's rows
T, X, Y, PSI, PHI, PHI_DOT = range(6)

# the result tuple: the command, then TurnDiagnostics' fields in their order
R_TAU, R_IN_TURN, R_PHI_CMD, R_PLAN_PHI, R_PLAN_PSI = 4, 5, 6, 7, 8
R_REF_N, R_REF_E = 18, 19


_SPLIT = 134217729.0  # 2**27 + 1 (Dekker's split)


@kernel
def _dl_mul(x, y):
    """x * y as an exact (hi, lo) pair (Dekker), as CPython 3.11's mathmodule.c writes it."""
    t = x * _SPLIT
    xh = t - (t - x)
    xl = x - xh
    t = y * _SPLIT
    yh = t - (t - y)
    yl = y - yh
    z = x * y
    return z, (((xh * yh - z) + xh * yl) + xl * yh) + xl * yl


@kernel
def _hypot(a, b):
    """``math.hypot(a, b)`` of CPython 3.11 (its ``vector_norm``: scaled, compensated, with a differential
    correction), bit for bit (tested on 300 000 pairs over 20 decades); the C library's ``hypot``, which
    numba's ``math.hypot`` is, differs from it in the last bit for ~0.5 % of arguments."""
    a, b = abs(a), abs(b)
    if math.isinf(a) or math.isinf(b):
        return math.inf
    if math.isnan(a) or math.isnan(b):
        return math.nan
    mx = a if a >= b else b
    if mx == 0.0:
        return mx
    e = math.frexp(mx)[1]
    if e < -1023:  # both subnormal: never in a flight (CPython rescales; the C library's is as good here)
        return math.hypot(a, b)
    scale = math.ldexp(1.0, -e)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for x in (a * scale, b * scale):
        hi, lo = _dl_mul(x, x)
        sm = csum + hi
        frac2 += hi - (sm - csum)
        csum = sm
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _dl_mul(-h, h)
    sm = csum + hi
    frac2 += hi - (sm - csum)
    csum = sm
    frac1 += lo
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)
    return h / scale


@kernel
def _wrap(a):
    return (a + _PI) % _TWO_PI - _PI


@kernel
def _clip(v, lim):
    return -lim if v < -lim else (lim if v > lim else v)


@kernel
def reference(plan, tau, v_ref, v_end):
    """(x, y, psi, phi, phi_dot) of the air-mass reference at plan time ``tau`` (TurnController.reference)."""
    t = plan[T]
    n = t.shape[0]
    if tau <= 0.0:
        return (plan[X, 0] + v_ref * tau * math.cos(plan[PSI, 0]), plan[Y, 0] + v_ref * tau * math.sin(plan[PSI, 0]),
                plan[PSI, 0], 0.0, 0.0)
    if tau >= t[n - 1]:
        dt = tau - t[n - 1]
        return (plan[X, n - 1] + v_end * dt * math.cos(plan[PSI, n - 1]),
                plan[Y, n - 1] + v_end * dt * math.sin(plan[PSI, n - 1]), plan[PSI, n - 1], 0.0, 0.0)
    lo, hi = 0, n  # bisect.bisect_right(t, tau)
    while lo < hi:
        mid = (lo + hi) // 2
        if tau < t[mid]:
            hi = mid
        else:
            lo = mid + 1
    i = lo - 1
    if i + 1 >= n:  # tau is NaN: the Python list lookup raised here
        raise IndexError("list index out of range")
    f = (tau - t[i]) / (t[i + 1] - t[i])
    return (plan[X, i] + f * (plan[X, i + 1] - plan[X, i]), plan[Y, i] + f * (plan[Y, i + 1] - plan[Y, i]),
            plan[PSI, i] + f * (plan[PSI, i + 1] - plan[PSI, i]), plan[PHI, i] + f * (plan[PHI, i + 1] - plan[PHI, i]),
            plan[PHI_DOT, i] + f * (plan[PHI_DOT, i + 1] - plan[PHI_DOT, i]))


@kernel
def command(s, prm, plan, t_s, euler, v_ned, p_ned, omega, est_phi_dot, airspeed, ay):
    """One control step: (collective, lateral, longitudinal, pedal, *TurnDiagnostics fields); updates ``s``."""
    started = s[S_STARTED] != 0.0
    dt = 0.0 if not started else max(0.0, t_s - s[S_T_PREV])
    s[S_T_PREV] = t_s
    tau = t_s - prm[P_TURN_START]
    x_r, y_r, psi_r, phi_ff, phi_dot_ff = reference(plan, tau, prm[P_V_REF], prm[P_V_END])
    phi, theta, psi = euler[0], euler[1], euler[2]
    if math.isinf(phi) or math.isinf(theta) or math.isinf(psi):
        raise ValueError("math domain error")  # what math.sin raised in Python
    vn, ve, vd = v_ned[0], v_ned[1], v_ned[2]
    pn, pe, pd = p_ned[0], p_ned[1], p_ned[2]
    w_q, w_r = omega[1], omega[2]
    v_air = max(airspeed, 10.0)
    sf, cf, st, ct, sp, cp = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta), math.sin(psi), math.cos(psi)
    a, b, c = sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct  # body y axis in NED

    # wind: ground velocity minus the coordinated air velocity (TurnController._update_wind)
    n_ab = _hypot(a, b)
    h_perp = -vd * c / n_ab
    h_par = math.sqrt(max(airspeed * airspeed - vd * vd - h_perp * h_perp, 0.0))
    sn = vn - (h_par * b + h_perp * a) / n_ab
    se = ve - (-h_par * a + h_perp * b) / n_ab
    if not started:
        wn, we = sn, se
    else:
        tc = prm[P_WIND_FILTER] if tau < 0.0 else prm[P_WIND_TRACK]
        wn, we = s[S_WN], s[S_WE]
        if tc > 0.0 and dt > 0.0:
            k = dt / (tc + dt)
            wn, we = wn + k * (sn - wn), we + k * (se - we)
    s[S_WN], s[S_WE] = wn, we
    if not started and prm[P_HAS_EPOCH] != 0.0:  # drift before the first command, at the first estimate
        s[S_DRIFT_N] = wn * (t_s - prm[P_EPOCH])
        s[S_DRIFT_E] = we * (t_s - prm[P_EPOCH])
    s[S_DRIFT_N] += wn * dt
    s[S_DRIFT_E] += we * dt
    x_r += s[S_DRIFT_N]
    y_r += s[S_DRIFT_E]
    phi_rel = phi - prm[P_TRIM_BANK]

    # bank and heading fed back: complementary filters of the estimate
    if not started:
        phi_fb, psi_fb = phi, psi
    else:
        tau_b = prm[P_BANK_BLEND]
        if tau_b <= 0.0:
            phi_fb = phi
        else:
            pred = s[S_PHI_B] + est_phi_dot * dt
            phi_fb = pred + dt / (tau_b + dt) * (phi - pred)
        tau_h = prm[P_HEAD_BLEND]
        if tau_h <= 0.0:
            psi_fb = psi
        else:
            pred = s[S_PSI_B] + (w_q * sf + w_r * cf) / max(ct, 0.1) * dt
            d = _wrap(psi - pred)
            psi_fb = _wrap(pred + dt / (tau_h + dt) * d)
    s[S_PHI_B], s[S_PSI_B] = phi_fb, psi_fb
    m_env = prm[P_ENV_MARGIN_S]
    near_turn = -m_env <= tau <= prm[P_DURATION] + m_env

    # guidance: cross-track (positive = right of the reference path), heading loop on psi
    dx, dy = pn - x_r, pe - y_r
    e_ct = -dx * math.sin(psi_r) + dy * math.cos(psi_r)
    ct_corr = _clip(-prm[P_CT_GAIN] * e_ct, prm[P_CT_MAX])
    e_psi = _wrap(psi - psi_r)
    d = _wrap(psi_fb - psi_r)
    chi_err = _wrap(ct_corr * _D2R - d)
    lim = prm[P_CORR_MAX] * _D2R
    raw = _clip(math.atan(v_air / _G * prm[P_COURSE] * chi_err), lim)
    # the correction low-passed then rate-limited (TurnController._smooth_correction)
    if not started:
        corr_f = corr_rl = raw
    else:
        corr_f = s[S_CORR_F]
        if prm[P_CORR_TAU] > 0.0:
            corr_f += dt / (prm[P_CORR_TAU] + dt) * (raw - corr_f)
        else:
            corr_f = raw
        lo, hi = -math.inf, math.inf
        if prm[P_CORR_RATE] > 0.0:
            hi = prm[P_CORR_RATE] * _D2R
            lo = -hi
        if prm[P_CLIP_CORR] != 0.0 and near_turn:
            lo = max(lo, prm[P_ENV_LO] - phi_dot_ff)
            hi = min(hi, prm[P_ENV_HI] - phi_dot_ff)
        step = corr_f - s[S_CORR_RL]
        corr_rl = s[S_CORR_RL] + min(max(step, lo * dt), hi * dt)
    s[S_CORR_F], s[S_CORR_RL] = corr_f, corr_rl
    bank_corr = corr_rl
    phi_cmd = prm[P_TRIM_BANK] + phi_ff + bank_corr

    # lateral cyclic: roll-rate command
    i_lim = prm[P_I_LIM]
    e_phi = (phi_cmd - phi_fb) * _R2D
    e_p = (phi_dot_ff - est_phi_dot) * _R2D
    i_roll = _clip(s[S_I_ROLL] + prm[P_ROLL_KI] * e_phi * dt, i_lim)
    held = 0.0
    lateral = (prm[P_ROLL_KP] * e_phi + i_roll + prm[P_ROLL_FF] * (phi_dot_ff * _R2D)
               + prm[P_ROLL_KD] * e_p)
    if prm[P_CLIP_TOTAL] != 0.0 and near_turn:
        k = prm[P_ROLL_FF] * 180.0 / math.pi
        lo, hi = k * prm[P_ENV_LO], k * prm[P_ENV_HI]
        x = prm[P_ROLL_KP] * max(0.0, abs(e_phi) - prm[P_ENV_ERR])
        if e_phi < 0.0:
            lo = lo - x
        else:
            hi = hi + x
        if lateral > hi or lateral < lo:
            lateral = hi if lateral > hi else lo
            i_roll = s[S_I_ROLL]
            held = 1.0
    s[S_I_ROLL] = i_roll

    # pedal: coordination (positive pedal yaws the nose left); sideslip of the AIR-relative velocity
    r_ref = _G * math.sin(phi_rel) * ct / v_air
    van, vae = vn - wn, ve - we
    va = math.sqrt(van * van + vae * vae + vd * vd)
    beta = math.asin(max(-1.0, min(1.0, (a * van + b * vae + c * vd) / va))) if va > 1.0 else 0.0
    e_ay = ay - prm[P_TRIM_AY]
    i_pedal = _clip(s[S_I_PEDAL] - prm[P_PED_KI] * (beta * _R2D) * dt, i_lim)
    s[S_I_PEDAL] = i_pedal
    pedal = (prm[P_PED_KR] * ((w_r - r_ref) * _R2D) - prm[P_PED_KBETA] * (beta * _R2D)
             + prm[P_PED_KAY] * e_ay + i_pedal)

    # collective: altitude
    e_h = prm[P_ALT_REF] + pd  # reference - altitude
    i_coll = _clip(s[S_I_COLL] + prm[P_COLL_KI] * e_h * dt, i_lim)
    s[S_I_COLL] = i_coll
    cphi = max(math.cos(phi_rel), 0.5)
    collective = prm[P_COLL_KH] * e_h + prm[P_COLL_KV] * vd + i_coll + prm[P_COLL_FF] * (1.0 / cphi - 1.0)

    # longitudinal cyclic: airspeed; cancels the AFCS pitch-rate damper's reaction to a banked turn's pitch rate
    e_v = prm[P_V_REF] - airspeed
    i_long = _clip(s[S_I_LONG] + prm[P_LONG_KI] * e_v * dt, i_lim)
    s[S_I_LONG] = i_long
    q_turn = _G * math.tan(phi_rel) / v_air * math.sin(phi_rel) * ct
    longitudinal = prm[P_LONG_KV] * e_v + i_long - prm[P_LONG_QFF] * q_turn
    s[S_STARTED] = 1.0
    in_turn = 1.0 if 0.0 <= tau <= prm[P_DURATION] else 0.0
    return (_clip(collective, 1.0), _clip(lateral, 1.0), _clip(longitudinal, 1.0), _clip(pedal, 1.0),
            tau, in_turn, phi_cmd, phi_ff, psi_r, phi_rel - phi_ff, e_psi, e_ct, -e_h, -e_v, chi_err, beta, wn, we,
            x_r, y_r, bank_corr, held)


# the columns of the flight computer's records that command_array writes (harness.sim.loop._EST_COLUMNS and
# _REF_COLUMNS, raw values)
N_EST_REC, N_REF_REC = 13, 6


@kernel
def command_array(s, prm, plan, t, a, est_rec, ref_rec, k):
    """:func:`command` on the estimator kernel's array ``a`` (``OnlineEstimator.update_array``: p, v, euler, omega,
    phi_dot, filtered airspeed or NaN, ay) at estimate time ``t``, as ``TurnController.command`` flies the
    :class:`EstimateState` that ``OnlineEstimator.update`` makes of it (airspeed: the filtered one, else the
    horizontal speed, CPython's ``math.hypot``); also writes row ``k`` of the flight computer's records: the
    estimate (``est_rec``, :data:`harness.sim.loop._EST_COLUMNS` raw) and the reference flown (``ref_rec``,
    ``_REF_COLUMNS`` raw, as ``TurnController.reference_at`` gives it when engaged). Returns :func:`command`'s
    tuple."""
    speed = a[13]
    if speed != speed:  # no airspeed sample yet
        speed = _hypot(a[3], a[4])
    r = command(s, prm, plan, t, a[6:9], a[3:6], a[0:3], a[9:12], a[12], speed, a[14])
    e = est_rec[k]
    e[0] = t
    e[1], e[2], e[3] = a[0], a[1], a[2]
    e[4], e[5], e[6] = a[6], a[7], a[8]
    e[7], e[8], e[9] = a[12], speed, a[14]
    e[10], e[11], e[12] = a[3], a[4], a[5]
    f = ref_rec[k]
    f[0], f[1], f[2], f[3], f[4], f[5] = r[R_TAU], r[R_PLAN_PHI], r[R_PLAN_PSI], r[R_REF_N], r[R_REF_E], r[R_PHI_CMD]
    return r


def warm() -> None:
    """Compile :func:`command` (or load it from numba's disk cache) for the argument types a flight passes."""
    import numpy as np

    plan = np.array([[0.0, 1.0], [0.0, 36.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    a = np.zeros(12)
    command(np.zeros(N_STATE), np.zeros(len(PRM_NAMES)), plan, 0.0, a[6:9], a[3:6], a[0:3], a[9:12], 0.0, 36.0, 0.0)
    command_array(np.zeros(N_STATE), np.zeros(len(PRM_NAMES)), plan, 0.0, np.zeros(15), np.zeros((1, N_EST_REC)),
                  np.zeros((1, N_REF_REC)), 0)

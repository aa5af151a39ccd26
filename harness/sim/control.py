"""Guidance and control that fly a planned turn on the AH-1S, from the estimate only.

The plan is flown in the AIR MASS, the way a helicopter pilot flies a turn in
wind: bank and heading follow the plan, and the ground track drifts downwind.

Wind: the controller estimates the steady wind from what it is given (an
:class:`EstimateState`, never truth). While coordinated, the air velocity is
the one with zero sideslip: in the body x-z plane, of magnitude
``airspeed_mps``, with vertical speed ``v_d`` (no vertical wind); in straight
flight that is ``sqrt(V^2 - v_d^2) * (cos psi, sin psi)``. So
``wind_ned = v_ned(ground) - air velocity``. The first sample initialises the
estimate; during the straight lead-in (plan time tau < 0) it is averaged with
a first-order filter (``wind_filter_s``), afterwards it is held
(``wind_track_s = 0``) or tracked with the slower ``wind_track_s``. Tracking
also absorbs the slow part of turbulence, which keeps a lead-in gust from
biasing the sideslip for the rest of the run; it hides only sideslip that
persists longer than ``wind_track_s``, which the yaw-rate loop prevents.

Guidance: bank feed-forward from the plan (interpolated at tau = ``est.t_s -
turn_start_s``) plus a heading correction ``atan(V/g * k_course * (psi_ref +
xt_corr - psi))``. The heading loop is on heading psi, not ground track, so the
turn ends on the requested heading whatever the wind. The reference position
drifts with the air mass: ``x_ref(t) = x_plan(tau) + integral of wind dt``
since the air-mass epoch (when the air-mass frame and the NED frame
coincide: the first command, or ``air_mass_epoch_s``), i.e. ``x_plan(tau) + wind * (t - t_epoch)`` for a held wind;
``xt_corr`` bends the heading towards that drifting path by its cross-track
error. Before the plan (lead-in) the air-mass reference is a straight line on
the initial heading, after it (lead-out) one on the final heading; closing the
heading loop is what makes the turn end on the requested heading (an
open-loop bank profile ends 2-4 deg short, shared/DESIGN.md).

Bank and heading fed back: the roll loop's bank and the heading loop's
heading are complementary filters of the estimate (``bank_blend_tau_s``,
``heading_blend_tau_s``): its gyro-based Euler rate integrated, pulled to
the estimate with that time constant. The filter's 10 Hz fusion update moves
the estimated bank and heading in steps, and the loops turned each step into
a roll-rate spike: that was the calm-air flight floor (measured, 90 deg at
70 kt, a 0.17 deg/s plan: 0.17 deg/s flown on truth feedback, 3.0 deg/s of
true upsilon on the estimate; 1.4 with the profile's 1 s / 0.3 s, 0.8 with
1 s / 1 s). Motion passes without lag, since it is in the rate; estimate
errors slower than the time constant pass as before. Wind, sideslip, coordination and the diagnostics
use the estimate itself.

Inner loops (AH-1S with AFCS pitch/yaw engaged and the roll-attitude hold
off, see :mod:`harness.sim.jsbsim_vehicle`):

* lateral cyclic: a roll-rate command (measured: ~15.1 deg/s per unit at
  60-70 kt, 15.5 at 90 kt, 63 % of a step in 0.08 s with 10 % overshoot, i.e.
  no lag worth compensating at 50 Hz); roll-rate feed-forward from the plan
  + PI on bank error + roll-rate error damping. The bank command is the plan
  plus the outer-loop correction, low-passed (``bank_correction_tau_s``) and
  rate-limited (``bank_correction_rate_max_deg_s``). Near the turn (from
  ``roll_envelope_margin_s`` before entry to as long after the exit) the
  roll-rate ENVELOPE holds both the bank command's rate and the whole
  roll-rate command (stick / ``roll_rate_ff_per_deg_s``) within the plan's
  roll-rate range, widened by ``roll_envelope_margin_frac`` of the plan's
  upsilon plus ``roll_envelope_margin_deg_s``: corrections still act, but
  never by rolling faster than the plan does at its peaks, so the flown
  roll-rate spread (upsilon) stays the planned one (the roll integrator does
  not integrate while the command is held). Without it the heading /
  cross-track corrections and the bank P term on estimate noise added
  +20..+48 % to the raw flown upsilon of 27 deg-of-bank turns;
* pedal (positive yaws the nose LEFT): coordination -- yaw rate to the
  coordinated-turn value ``g sin(phi) cos(theta) / V`` and PI on the sideslip
  of the AIR-relative velocity ``v_ned - wind`` in body axes, plus an
  optional term on the lateral specific force ``ay`` (the ball);
* collective: PID on altitude with a ``1/cos(phi) - 1`` load-factor feed-forward;
* longitudinal cyclic: PI on airspeed (positive = forward stick = nose down),
  plus a feed-forward that cancels the AFCS pitch-rate damper's reaction to
  the steady pitch rate of a banked turn.

Angles are relative to the trim bank: straight flight needs ~-1.5 deg.
:meth:`TurnController.command` is plain-float arithmetic (no numpy per
step): 7-9 us of CPU on one core here (``benchmarks/vehicle_parts.py``).

Size (~500 lines): the gains, the diagnostics and the controller; the four
control laws stay in one :meth:`TurnController.command` (per-step cost, and
they share the wind estimate and reference of the same tick).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aircraft import DEFAULT_AIRCRAFT, ProfileError, profile_table
from harness.sim.types import ActuatorCommand, ControlReference, EstimateState, SimulationDiverged, as_floats
from planner.types import Trajectory
from planner.units import G_MPS2



GainsError = ProfileError  # the one profile error (the name kept for callers that catch it)


@dataclass(frozen=True)
class ControlGains:
    """Controller gains (``[control]`` in ``aircraft/<name>.toml``). Stick units are JSBSim's *-cmd-norm."""

    # lateral cyclic (roll-rate command)
    roll_kp_per_deg: float
    roll_ki_per_deg_s: float
    roll_rate_ff_per_deg_s: float
    roll_rate_kd_per_deg_s: float
    # pedal (coordination)
    pedal_kr_per_deg_s: float
    pedal_kbeta_per_deg: float
    pedal_ki_per_deg_s: float
    pedal_kay_per_mps2: float
    # collective (altitude)
    coll_kh_per_m: float
    coll_kv_per_mps: float
    coll_ki_per_m_s: float
    coll_ff_per_g: float
    # longitudinal cyclic (airspeed)
    long_kv_per_mps: float
    long_ki_per_m: float
    long_q_ff_per_rad_s: float
    # guidance
    course_gain_per_s: float
    cross_track_gain_deg_per_m: float
    cross_track_max_deg: float
    bank_correction_max_deg: float
    # smoothing of the outer-loop bank correction: a first-order lag (0 = off), then a rate limit
    # (0 = off) and, from roll_envelope_margin_s before turn entry to as long after the exit, the
    # roll-rate envelope: the bank command's rate stays within the plan's roll-rate range widened
    # by roll_envelope_margin_frac of the plan's upsilon plus roll_envelope_margin_deg_s
    bank_correction_tau_s: float
    bank_correction_rate_max_deg_s: float
    roll_envelope_margin_s: float
    roll_envelope_margin_frac: float
    roll_envelope_margin_deg_s: float
    roll_envelope_clip_correction: float  # 1 = hold the correction's rate to the envelope, 0 = off
    roll_envelope_clip_total: float  # 1 = hold the roll-rate command to the envelope, 0 = off
    roll_envelope_error_deg: float  # bank error beyond which the P term is not held by the envelope
    integrator_limit: float
    # complementary filters of the estimate fed back (0 = off): the estimate's own rate integrated, pulled to
    # the estimate with this time constant. Real motion passes without lag (it is in the rate); the steps a
    # 10 Hz fusion update injects into the bank (roll loop) and heading (heading loop) are spread over it
    bank_blend_tau_s: float
    heading_blend_tau_s: float
    # wind estimate: lead-in filter time constant, then tracking time constant (0 = hold)
    wind_filter_s: float
    wind_track_s: float


OPTIONAL_GAINS = {"bank_blend_tau_s": 0.0, "heading_blend_tau_s": 0.0}
"""``[control]`` keys a profile may leave out, with their defaults: 0 = the filters off (profiles written
before the keys existed fly as they did)."""


def load_gains(aircraft: str | Path = DEFAULT_AIRCRAFT) -> ControlGains:
    """Read ``[control]`` from an aircraft profile (bundled name or TOML path)."""
    path, table = profile_table(aircraft, "control")
    return gains_from_table(table, path)


def gains_from_table(table: Any, path: Path | str = "<table>") -> ControlGains:
    """Validate a ``[control]`` mapping; errors name ``path`` and the key."""
    if not isinstance(table, dict):
        raise GainsError(f"{path}: missing [control] table")
    names = [f.name for f in dataclasses.fields(ControlGains)]
    table = {**OPTIONAL_GAINS, **table}
    missing = [n for n in names if n not in table]
    if missing:
        raise GainsError(f"{path}: [control] is missing key(s) {', '.join(missing)}")
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise GainsError(f"{path}: [control] has unknown key(s) {', '.join(unknown)}")
    for n in names:
        v = table[n]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise GainsError(f"{path}: [control].{n} must be a finite number >= 0, got {v!r}")
    return ControlGains(**{n: float(table[n]) for n in names})


@dataclass(slots=True)
class TurnDiagnostics:
    """What one :meth:`TurnController.command` computed (SI units, radians; errors are estimate - reference)."""

    tau_s: float  # plan time
    in_turn: bool  # 0 <= tau <= plan duration
    bank_cmd_rad: float
    plan_phi_rad: float
    plan_psi_rad: float
    bank_error_rad: float  # phi - trim bank - plan phi
    heading_error_rad: float  # psi - plan psi, wrapped
    cross_track_m: float  # from the drifting reference, + right
    altitude_error_m: float
    airspeed_error_mps: float
    course_err_rad: float
    beta_est_rad: float  # air-relative sideslip
    wind_n_mps: float  # the wind estimate
    wind_e_mps: float
    ref_n_m: float  # the drifting reference
    ref_e_m: float
    bank_corr_rad: float  # the smoothed outer-loop bank correction
    roll_held: float  # 1.0 when the roll-rate command was held at the envelope, else 0.0


_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    """An angle [rad] wrapped to [-pi, pi)."""
    return (a + math.pi) % _TWO_PI - math.pi


class TurnController:
    """Flies ``plan`` (a planner Trajectory, t = 0 at turn entry) from estimates only.

    Parameters
    ----------
    plan : planner.Trajectory; its x, y are placed so that plan sample 0 sits
        at ``origin_ned_m`` in the air-mass frame (which coincides with the NED
        frame at the first :meth:`command`), its z is ignored (the altitude
        reference is ``altitude_ref_m`` above the origin).
    gains : ControlGains.
    trim_bank_rad : the bank of trimmed straight flight.
    turn_start_s : estimate time at which plan time 0 is flown.
    origin_ned_m : (2,) or (3,) NED position of plan sample 0 [m], as if in calm air.
    altitude_ref_m : altitude to hold, ``-z`` in the NED frame [m].
    airspeed_ref_mps : airspeed to hold [m/s]; default the plan's first v.
    trim_ay_mps2 : lateral specific force in trimmed straight flight [m/s^2].
    air_mass_epoch_s : estimate time at which the air-mass frame coincides with
        the NED frame, i.e. when ``origin_ned_m`` was computed as for calm
        air [s]; default: the time of the first :meth:`command`. Pass it when
        the controller engages later than that (e.g. after a trim hold), so
        the wind drift in between is accounted for.

    After each :meth:`command`, :attr:`diagnostics` is a :class:`TurnDiagnostics`.
    """

    def __init__(self, plan: Trajectory, gains: ControlGains, trim_bank_rad: float, turn_start_s: float,
                 origin_ned_m: np.ndarray, altitude_ref_m: float, airspeed_ref_mps: float | None = None,
                 trim_ay_mps2: float = 0.0, air_mass_epoch_s: float | None = None) -> None:
        self.plan = plan
        self.g = gains
        self.trim_bank_rad = float(trim_bank_rad)
        self.turn_start_s = float(turn_start_s)
        o = np.asarray(origin_ned_m, dtype=float)
        t = np.asarray(plan.t, dtype=float) - float(plan.t[0])
        # plain lists + bisect: np.interp on five arrays costs ~5x more per step
        self._t = t.tolist()
        self._cols = [(np.asarray(plan.x, dtype=float) - plan.x[0] + o[0]).tolist(),
                      (np.asarray(plan.y, dtype=float) - plan.y[0] + o[1]).tolist(),
                      as_floats(plan.psi), as_floats(plan.phi), as_floats(plan.phi_dot)]
        self._v_end = float(plan.v[-1])
        pd = np.asarray(plan.phi_dot, dtype=float)
        pd_max, pd_min = max(float(pd.max()), 0.0), min(float(pd.min()), 0.0)
        m = gains.roll_envelope_margin_frac * (pd_max - pd_min) + math.radians(gains.roll_envelope_margin_deg_s)
        self._env_rps = (pd_min - m, pd_max + m)  # allowed bank-command rate [rad/s] near the turn
        self.duration_s = float(t[-1])
        self.altitude_ref_m = float(altitude_ref_m)
        self.airspeed_ref_mps = float(plan.v[0] if airspeed_ref_mps is None else airspeed_ref_mps)
        self.trim_ay_mps2 = float(trim_ay_mps2)
        self._i_roll = 0.0
        self._i_pedal = 0.0
        self._i_coll = 0.0
        self._i_long = 0.0
        self._t_prev: float | None = None
        self._corr_f = 0.0  # low-passed bank correction [rad]
        self._corr_rl: float | None = None  # ... then rate-limited [rad]; None until the first command
        self._phi_b: float | None = None  # blended bank and heading fed back [rad]; None until the first command
        self._psi_b = 0.0
        self.wind_ned_mps: tuple[float, float] | None = None  # None until the first command
        self._drift_n_m = 0.0
        self._drift_e_m = 0.0
        self.air_mass_epoch_s = None if air_mass_epoch_s is None else float(air_mass_epoch_s)
        self.diagnostics: TurnDiagnostics | None = None  # set by each command()

    # -- reference ------------------------------------------------------------
    def reference(self, tau_s: float) -> tuple[float, float, float, float, float]:
        """(x, y, psi, phi, phi_dot) of the air-mass reference at plan time ``tau_s`` (lead-in/out extended).

        x, y are in the air-mass frame; :meth:`command` adds the wind drift.
        """
        t, (xs, ys, psis, phis, pds) = self._t, self._cols
        if tau_s <= 0.0:
            v = self.airspeed_ref_mps
            return (xs[0] + v * tau_s * math.cos(psis[0]), ys[0] + v * tau_s * math.sin(psis[0]), psis[0], 0.0, 0.0)
        if tau_s >= t[-1]:
            v, dt = self._v_end, tau_s - t[-1]
            return (xs[-1] + v * dt * math.cos(psis[-1]), ys[-1] + v * dt * math.sin(psis[-1]), psis[-1], 0.0, 0.0)
        i = bisect.bisect_right(t, tau_s) - 1
        f = (tau_s - t[i]) / (t[i + 1] - t[i])
        return (xs[i] + f * (xs[i + 1] - xs[i]), ys[i] + f * (ys[i + 1] - ys[i]), psis[i] + f * (psis[i + 1] - psis[i]),
                phis[i] + f * (phis[i + 1] - phis[i]), pds[i] + f * (pds[i + 1] - pds[i]))

    # -- wind -----------------------------------------------------------------
    def _update_wind(self, tau: float, dt: float, vn: float, ve: float, vd: float, v_air: float,
                     y_b: tuple[float, float, float]) -> tuple[float, float]:
        """Wind estimate [m/s NED]: ground velocity minus the coordinated air velocity.

        The coordinated air velocity is the one with zero sideslip: normal to
        the body y axis ``y_b`` (in NED), of magnitude ``v_air``, with vertical
        speed ``vd`` (no vertical wind); wings level it is
        ``sqrt(v_air^2 - vd^2) (cos psi, sin psi)``. Filtered with
        ``wind_filter_s`` during the lead-in (tau < 0), then held
        (``wind_track_s`` = 0) or tracked with that (slower) time constant.
        """
        a, b, c = y_b
        n_ab = math.hypot(a, b)
        h_perp = -vd * c / n_ab
        h_par = math.sqrt(max(v_air * v_air - vd * vd - h_perp * h_perp, 0.0))
        sn = vn - (h_par * b + h_perp * a) / n_ab
        se = ve - (-h_par * a + h_perp * b) / n_ab
        if self.wind_ned_mps is None:
            self.wind_ned_mps = (sn, se)
            return sn, se
        tc = self.g.wind_filter_s if tau < 0.0 else self.g.wind_track_s
        wn, we = self.wind_ned_mps
        if tc > 0.0 and dt > 0.0:
            k = dt / (tc + dt)
            wn, we = wn + k * (sn - wn), we + k * (se - we)
            self.wind_ned_mps = (wn, we)
        return wn, we

    # -- control ---------------------------------------------------------------
    def command(self, est: EstimateState) -> ActuatorCommand:
        """Stick commands for the estimate ``est``; also fills :attr:`diagnostics` (see the class docstring).

        Plain-float arithmetic in one frame: the two complementary filters and the envelope test are
        written out here with the same operations in the same order (the same bits), which with
        positional dataclasses made the call ~20 % cheaper (benchmarks/vehicle_parts.py).
        """
        g = self.g
        t_s = float(est.t_s)
        t_prev = self._t_prev
        dt = 0.0 if t_prev is None else max(0.0, t_s - t_prev)
        self._t_prev = t_s
        tau = t_s - self.turn_start_s
        x_r, y_r, psi_r, phi_ff, phi_dot_ff = self.reference(tau)
        phi, theta, psi = as_floats(est.euler_rad)
        vn, ve, vd = as_floats(est.v_ned_mps)
        pn, pe, pd = as_floats(est.p_ned_m)
        _, w_q, w_r = as_floats(est.omega_b_rps)
        est_phi_dot = float(est.phi_dot_rps)
        airspeed = float(est.airspeed_mps)
        v_air = max(airspeed, 10.0)
        sf, cf, st, ct, sp, cp = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta), math.sin(psi), math.cos(psi)
        y_b = (sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct)  # body y axis in NED
        first = self.wind_ned_mps is None
        wn, we = self._update_wind(tau, dt, vn, ve, vd, airspeed, y_b)
        if first and self.air_mass_epoch_s is not None:  # drift before the first command, at the first estimate
            self._drift_n_m = wn * (t_s - self.air_mass_epoch_s)
            self._drift_e_m = we * (t_s - self.air_mass_epoch_s)
        # the reference drifts with the air mass (integral of the wind estimate since the first command)
        self._drift_n_m += wn * dt
        self._drift_e_m += we * dt
        x_r += self._drift_n_m
        y_r += self._drift_e_m
        phi_rel = phi - self.trim_bank_rad
        # bank and heading fed back: complementary filters of the estimate (bank_blend_tau_s,
        # heading_blend_tau_s; 0 = the estimate itself). The rate (gyro-based, no fusion steps) carries the
        # previous value over dt and the result is pulled to the estimate with the time constant, so a step
        # the filter's update injects is spread over it while the motion the rate carries passes unlagged.
        if self._phi_b is None:
            phi_fb, psi_fb = phi, psi
        else:
            tau_b = g.bank_blend_tau_s
            if tau_b <= 0.0:
                phi_fb = phi
            else:
                pred = self._phi_b + est_phi_dot * dt
                phi_fb = pred + dt / (tau_b + dt) * (phi - pred)
            tau_h = g.heading_blend_tau_s
            if tau_h <= 0.0:
                psi_fb = psi
            else:
                pred = self._psi_b + (w_q * sf + w_r * cf) / max(ct, 0.1) * dt
                d = _wrap(psi - pred)
                psi_fb = _wrap(pred + dt / (tau_h + dt) * d)
        self._phi_b, self._psi_b = phi_fb, psi_fb
        m_env = g.roll_envelope_margin_s
        near_turn = -m_env <= tau <= self.duration_s + m_env

        # guidance: cross-track (positive = right of the reference path), heading loop on psi
        dx, dy = pn - x_r, pe - y_r
        e_ct = -dx * math.sin(psi_r) + dy * math.cos(psi_r)
        ct_corr = _clip(-g.cross_track_gain_deg_per_m * e_ct, g.cross_track_max_deg)
        e_psi = _wrap(psi - psi_r)
        d = _wrap(psi_fb - psi_r)
        chi_err = _wrap(math.radians(ct_corr) - d)
        lim = math.radians(g.bank_correction_max_deg)
        raw = _clip(math.atan(v_air / G_MPS2 * g.course_gain_per_s * chi_err), lim)
        bank_corr = self._smooth_correction(raw, dt, near_turn, phi_dot_ff)
        phi_cmd = self.trim_bank_rad + phi_ff + bank_corr

        # lateral cyclic: roll-rate command
        i_lim = g.integrator_limit
        e_phi = math.degrees(phi_cmd - phi_fb)
        e_p = math.degrees(phi_dot_ff - est_phi_dot)
        i_roll = _clip(self._i_roll + g.roll_ki_per_deg_s * e_phi * dt, i_lim)
        held = 0.0
        lateral = (g.roll_kp_per_deg * e_phi + i_roll + g.roll_rate_ff_per_deg_s * math.degrees(phi_dot_ff)
                   + g.roll_rate_kd_per_deg_s * e_p)
        if g.roll_envelope_clip_total and near_turn:
            # the roll-rate command (stick / roll_rate_ff) stays inside the envelope; no integration while held
            k = g.roll_rate_ff_per_deg_s * 180.0 / math.pi
            lo, hi = k * self._env_rps[0], k * self._env_rps[1]
            # a bank error beyond roll_envelope_error_deg (a gust, not tracking noise) is fought unheld
            x = g.roll_kp_per_deg * max(0.0, abs(e_phi) - g.roll_envelope_error_deg)
            lo, hi = (lo - x, hi) if e_phi < 0.0 else (lo, hi + x)
            if lateral > hi or lateral < lo:
                lateral = hi if lateral > hi else lo
                i_roll = self._i_roll
                held = 1.0
        self._i_roll = i_roll

        # pedal: coordination (positive pedal yaws the nose left); sideslip of the AIR-relative velocity
        r_ref = G_MPS2 * math.sin(phi_rel) * ct / v_air
        van, vae = vn - wn, ve - we
        va = math.sqrt(van * van + vae * vae + vd * vd)
        beta = math.asin(max(-1.0, min(1.0, (y_b[0] * van + y_b[1] * vae + y_b[2] * vd) / va))) if va > 1.0 else 0.0
        e_ay = float(est.ay_mps2) - self.trim_ay_mps2
        i_pedal = self._i_pedal - g.pedal_ki_per_deg_s * math.degrees(beta) * dt
        i_pedal = self._i_pedal = _clip(i_pedal, i_lim)
        pedal = (g.pedal_kr_per_deg_s * math.degrees(w_r - r_ref) - g.pedal_kbeta_per_deg * math.degrees(beta)
                 + g.pedal_kay_per_mps2 * e_ay + i_pedal)

        # collective: altitude
        e_h = self.altitude_ref_m + pd  # reference - altitude
        i_coll = self._i_coll + g.coll_ki_per_m_s * e_h * dt
        i_coll = self._i_coll = _clip(i_coll, i_lim)
        cphi = max(math.cos(phi_rel), 0.5)
        collective = g.coll_kh_per_m * e_h + g.coll_kv_per_mps * vd + i_coll + g.coll_ff_per_g * (1.0 / cphi - 1.0)

        # longitudinal cyclic: airspeed
        e_v = self.airspeed_ref_mps - airspeed
        i_long = self._i_long + g.long_ki_per_m * e_v * dt
        i_long = self._i_long = _clip(i_long, i_lim)
        # The AFCS pitch-rate damper opposes the pitch rate of a banked turn,
        # q = psi_dot sin(phi) cos(theta), and would push the nose down: cancel that part.
        q_turn = G_MPS2 * math.tan(phi_rel) / v_air * math.sin(phi_rel) * ct
        longitudinal = g.long_kv_per_mps * e_v + i_long - g.long_q_ff_per_rad_s * q_turn

        cmd = ActuatorCommand(_clip(collective, 1.0), _clip(lateral, 1.0), _clip(longitudinal, 1.0), _clip(pedal, 1.0))
        self.diagnostics = TurnDiagnostics(  # positional, in the field order (keywords cost ~0.4 us a call)
            tau, 0.0 <= tau <= self.duration_s, phi_cmd, phi_ff, psi_r, phi_rel - phi_ff, e_psi, e_ct, -e_h, -e_v,
            chi_err, beta, wn, we, x_r, y_r, bank_corr, held)
        return cmd

    def reference_at(self, t_s: float, engaged: bool) -> ControlReference:
        """What the controller flew to at ``t_s``: its last command's reference when ``engaged``, else
        (holding trim before it engages) the plan's reference at that time."""
        d = self.diagnostics
        if engaged and d is not None:
            return ControlReference(d.tau_s, d.plan_phi_rad, d.plan_psi_rad, d.ref_n_m, d.ref_e_m, d.bank_cmd_rad)
        tau = t_s - self.turn_start_s
        x, y, psi, phi, _ = self.reference(tau)
        return ControlReference(tau, phi, psi, x, y, math.nan)

    @property
    def finished(self) -> bool:
        """A turn controller flies until the loop's duration ends."""
        return False

    def _smooth_correction(self, raw: float, dt: float, near_turn: bool, phi_dot_ff: float) -> float:
        """The bank correction ``raw`` [rad], low-passed then rate-limited (initialised to ``raw``).

        The roll loop is fast (the roll rate follows the lateral cyclic within
        ~0.06 s), so the flown roll rate is the bank command's: the plan's plus
        the derivative of the correction. Estimate noise through the heading
        and cross-track gains makes a jittery correction (roll-rate ripple),
        and heading-timing errors in roll-in/out make corrections that add to
        the plan's peak roll rates. Near the turn the correction's rate is
        therefore held so that ``phi_dot_ff + d(correction)/dt`` stays inside
        the plan's roll-rate range plus a margin (the roll-rate envelope).
        """
        g = self.g
        if self._corr_rl is None:
            self._corr_rl = self._corr_f = raw
            return raw
        if g.bank_correction_tau_s > 0.0:
            self._corr_f += dt / (g.bank_correction_tau_s + dt) * (raw - self._corr_f)
        else:
            self._corr_f = raw
        lo, hi = -math.inf, math.inf
        if g.bank_correction_rate_max_deg_s > 0.0:
            hi = math.radians(g.bank_correction_rate_max_deg_s)
            lo = -hi
        if g.roll_envelope_clip_correction and near_turn:
            lo = max(lo, self._env_rps[0] - phi_dot_ff)
            hi = min(hi, self._env_rps[1] - phi_dot_ff)
        step = self._corr_f - self._corr_rl
        self._corr_rl += min(max(step, lo * dt), hi * dt)
        return self._corr_rl

    @staticmethod
    def sideslip_estimate(est: EstimateState, wind_ned_mps: tuple[float, float] = (0.0, 0.0)) -> float:
        """Sideslip [rad] from the air-relative velocity ``v_ned - wind`` in body axes (no vertical wind)."""
        phi, theta, psi = (float(a) for a in est.euler_rad)
        vn, ve, vd = (float(a) for a in est.v_ned_mps)
        return _sideslip(phi, theta, psi, vn - wind_ned_mps[0], ve - wind_ned_mps[1], vd)


def _clip(v: float, lim: float) -> float:
    return -lim if v < -lim else (lim if v > lim else float(v))


def _sideslip(phi: float, theta: float, psi: float, vn: float, ve: float, vd: float) -> float:
    """asin(v_body_y / |v|) of the NED velocity (vn, ve, vd) [rad]; 0 below 1 m/s."""
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    vy = (sf * st * cp - cf * sp) * vn + (sf * st * sp + cf * cp) * ve + sf * ct * vd
    vt = math.sqrt(vn * vn + ve * ve + vd * vd)
    return math.asin(max(-1.0, min(1.0, vy / vt))) if vt > 1.0 else 0.0


__all__ = ["ControlGains", "GainsError", "TurnController", "TurnDiagnostics", "gains_from_table", "load_gains",
           "SimulationDiverged"]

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
:meth:`TurnController.command` is one call of a compiled kernel
(:mod:`harness.sim.control_kernel`, numba) on the controller's state array:
the same float operations, in the same order, as the plain-float Python it
replaced: 2.2 instead of 8.2 us of CPU a step (``benchmarks/vehicle_parts.py``).

The gains, the diagnostics and the controller are here; the four control laws
stay in one step (the kernel's ``command``: per-step cost, and they share the
wind estimate and reference of the same tick).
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
        self.air_mass_epoch_s = None if air_mass_epoch_s is None else float(air_mass_epoch_s)
        _load_kernel()
        k = _k
        # the compiled step's arrays (harness.sim.control_kernel): its state, the gains and references, the plan
        self._s = np.zeros(k.N_STATE)
        own = {"trim_bank_rad": self.trim_bank_rad, "turn_start_s": self.turn_start_s, "duration_s": self.duration_s,
               "altitude_ref_m": self.altitude_ref_m, "airspeed_ref_mps": self.airspeed_ref_mps,
               "trim_ay_mps2": self.trim_ay_mps2, "v_end_mps": self._v_end, "env_lo_rps": self._env_rps[0],
               "env_hi_rps": self._env_rps[1], "has_epoch": 0.0 if air_mass_epoch_s is None else 1.0,
               "air_mass_epoch_s": 0.0 if air_mass_epoch_s is None else self.air_mass_epoch_s}
        self._prm = np.array([own[n] if n in own else getattr(gains, n) for n in k.PRM_NAMES], dtype=float)
        self._plan = np.array([self._t, *self._cols], dtype=float)
        self._r: tuple[float, ...] | None = None  # the last command's result (the command, then the diagnostics)

    @property
    def wind_ned_mps(self) -> tuple[float, float] | None:
        """The wind estimate [m/s NED]; None until the first command."""
        s = self._s
        return None if s[_k.S_STARTED] == 0.0 else (float(s[_k.S_WN]), float(s[_k.S_WE]))

    @property
    def diagnostics(self) -> TurnDiagnostics | None:
        """What the last :meth:`command` computed (None before the first)."""
        r = self._r
        if r is None:
            return None
        return TurnDiagnostics(r[4], bool(r[5]), *r[6:])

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

    # -- control ---------------------------------------------------------------
    def command(self, est: EstimateState) -> ActuatorCommand:
        """Stick commands for the estimate ``est``; also sets :attr:`diagnostics` (see the class docstring).

        One call of the compiled step (:func:`harness.sim.control_kernel.command`: the four control laws,
        the wind estimate, the complementary filters, the smoothing and the envelope, in plain floats in
        one frame) on the controller's state array.
        """
        e, v, p, w = est.euler_rad, est.v_ned_mps, est.p_ned_m, est.omega_b_rps
        if not (type(e) is _ND and type(v) is _ND and type(p) is _ND and type(w) is _ND):
            e, v, p, w = (np.asarray(x, dtype=float) for x in (e, v, p, w))
        r = self._r = _k.command(self._s, self._prm, self._plan, float(est.t_s), e, v, p, w,
                                 float(est.phi_dot_rps), float(est.airspeed_mps), float(est.ay_mps2))
        return ActuatorCommand(r[0], r[1], r[2], r[3])

    def command_array(self, t_s: float, a: np.ndarray, est_rec: np.ndarray, ref_rec: np.ndarray, k: int) -> tuple:
        """:meth:`command` of the estimate that :meth:`OnlineEstimator.update` would make of ``a`` (its kernel's
        array, ``update_array``) at ``t_s``, and row ``k`` of the flight computer's records of the estimate and of
        :meth:`reference_at` (``engaged``) written, in one kernel call (:func:`control_kernel.command_array`:
        the flight computer's one-path tick). Returns the kernel's tuple: the command (4), then the diagnostics."""
        r = self._r = _k.command_array(self._s, self._prm, self._plan, t_s, a, est_rec, ref_rec, k)
        return r

    def reference_at(self, t_s: float, engaged: bool) -> ControlReference:
        """What the controller flew to at ``t_s``: its last command's reference when ``engaged``, else
        (holding trim before it engages) the plan's reference at that time."""
        r = self._r
        if engaged and r is not None:
            return ControlReference(r[4], r[7], r[8], r[18], r[19], r[6])
        tau = t_s - self.turn_start_s
        x, y, psi, phi, _ = self.reference(tau)
        return ControlReference(tau, phi, psi, x, y, math.nan)

    @property
    def finished(self) -> bool:
        """A turn controller flies until the loop's duration ends."""
        return False

    @staticmethod
    def sideslip_estimate(est: EstimateState, wind_ned_mps: tuple[float, float] = (0.0, 0.0)) -> float:
        """Sideslip [rad] from the air-relative velocity ``v_ned - wind`` in body axes (no vertical wind)."""
        phi, theta, psi = (float(a) for a in est.euler_rad)
        vn, ve, vd = (float(a) for a in est.v_ned_mps)
        return _sideslip(phi, theta, psi, vn - wind_ned_mps[0], ve - wind_ned_mps[1], vd)


_ND = np.ndarray
_k: Any = None  # harness.sim.control_kernel, imported when the first controller is made (numba is not
# imported at CLI start-up)


def _load_kernel() -> None:
    global _k
    if _k is None:
        from harness.sim import control_kernel

        _k = control_kernel


def _sideslip(phi: float, theta: float, psi: float, vn: float, ve: float, vd: float) -> float:
    """asin(v_body_y / |v|) of the NED velocity (vn, ve, vd) [rad]; 0 below 1 m/s."""
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    vy = (sf * st * cp - cf * sp) * vn + (sf * st * sp + cf * cp) * ve + sf * ct * vd
    vt = math.sqrt(vn * vn + ve * ve + vd * vd)
    return math.asin(max(-1.0, min(1.0, vy / vt))) if vt > 1.0 else 0.0


__all__ = ["ControlGains", "GainsError", "TurnController", "TurnDiagnostics", "gains_from_table", "load_gains",
           "SimulationDiverged"]

"""Guidance and control that fly a planned turn on the AH-1S, from the estimate only.

Guidance: bank feed-forward from the plan (interpolated at ``est.t_s -
turn_start_s``) plus a course correction ``atan(V/g * k_course * (chi_ref -
chi))`` where ``chi_ref`` is the plan's heading bent towards the path by the
cross-track error. Before the plan (lead-in) the reference is a straight line
on the initial heading, after it (lead-out) a straight line on the final
heading; closing the course loop is what makes the turn end on the requested
heading (an open-loop bank profile ends 2-4 deg short, shared/DESIGN.md).

Inner loops (AH-1S with AFCS pitch/yaw engaged and the roll-attitude hold
off, see :mod:`harness.jsbsim_vehicle`):

* lateral cyclic: a roll-rate command; PI on bank error + roll-rate
  feed-forward from the plan + roll-rate error damping;
* pedal (positive yaws the nose LEFT): coordination -- yaw rate to the
  coordinated-turn value ``g sin(phi) cos(theta) / V`` and PI on the sideslip
  estimated from the velocity estimate (ground-relative; no wind estimate yet)
  plus an optional term on the lateral specific force ``ay`` (the ball);
* collective: PID on altitude with a ``1/cos(phi) - 1`` load-factor feed-forward;
* longitudinal cyclic: PI on airspeed (positive = forward stick = nose down),
  plus a feed-forward that cancels the AFCS pitch-rate damper's reaction to
  the steady pitch rate of a banked turn.

Angles are relative to the trim bank: straight flight needs ~-1.5 deg.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.types import ActuatorCommand, EstimateState, SimulationDiverged, TruthState

G_MPS2 = 9.80665
KT_TO_MPS = 0.514444
FT_TO_M = 0.3048


class GainsError(ValueError):
    """A ``[control]`` table that is missing, incomplete or invalid; the message names file and key."""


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
    integrator_limit: float


def load_gains(aircraft: str = "ah1s") -> ControlGains:
    """Read ``[control]`` from an aircraft profile (bundled name or TOML path)."""
    from aircraft import load_profile

    path, data = load_profile(aircraft)
    return gains_from_table(data.get("control"), path)


def gains_from_table(table: Any, path: Path | str = "<table>") -> ControlGains:
    """Validate a ``[control]`` mapping; errors name ``path`` and the key."""
    if not isinstance(table, dict):
        raise GainsError(f"{path}: no [control] table")
    names = [f.name for f in dataclasses.fields(ControlGains)]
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


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class TurnController:
    """Flies ``plan`` (a planner Trajectory, t = 0 at turn entry) from estimates only.

    Parameters
    ----------
    plan : planner.Trajectory; its x, y are placed so that plan sample 0 sits
        at ``origin_ned_m`` in the vehicle's NED frame, its z is ignored (the
        altitude reference is ``altitude_ref_m`` above the origin).
    gains : ControlGains.
    trim_bank_rad : the bank of trimmed straight flight.
    turn_start_s : estimate time at which plan time 0 is flown.
    origin_ned_m : (2,) or (3,) NED position of plan sample 0 [m].
    altitude_ref_m : altitude to hold, ``-z`` in the NED frame [m].
    airspeed_ref_mps : airspeed to hold [m/s]; default the plan's first v.
    trim_ay_mps2 : lateral specific force in trimmed straight flight [m/s^2].
    """

    def __init__(self, plan: Any, gains: ControlGains, trim_bank_rad: float, turn_start_s: float,
                 origin_ned_m: np.ndarray, altitude_ref_m: float, airspeed_ref_mps: float | None = None,
                 trim_ay_mps2: float = 0.0) -> None:
        self.plan = plan
        self.g = gains
        self.trim_bank_rad = float(trim_bank_rad)
        self.turn_start_s = float(turn_start_s)
        o = np.asarray(origin_ned_m, dtype=float)
        self._t = np.asarray(plan.t, dtype=float) - float(plan.t[0])
        self._x = np.asarray(plan.x, dtype=float) - plan.x[0] + o[0]
        self._y = np.asarray(plan.y, dtype=float) - plan.y[0] + o[1]
        self._psi = np.asarray(plan.psi, dtype=float)
        self._phi = np.asarray(plan.phi, dtype=float)
        self._phi_dot = np.asarray(plan.phi_dot, dtype=float)
        self.altitude_ref_m = float(altitude_ref_m)
        self.airspeed_ref_mps = float(plan.v[0] if airspeed_ref_mps is None else airspeed_ref_mps)
        self.trim_ay_mps2 = float(trim_ay_mps2)
        self._i_roll = 0.0
        self._i_pedal = 0.0
        self._i_coll = 0.0
        self._i_long = 0.0
        self._t_prev: float | None = None
        self.last: dict[str, float] = {}

    # -- reference ------------------------------------------------------------
    def reference(self, tau_s: float) -> tuple[float, float, float, float, float]:
        """(x, y, psi, phi, phi_dot) of the reference at plan time ``tau_s`` (lead-in/out extended)."""
        t_end = self._t[-1]
        if tau_s <= 0.0:
            v = self.airspeed_ref_mps
            return (self._x[0] + v * tau_s * math.cos(self._psi[0]), self._y[0] + v * tau_s * math.sin(self._psi[0]),
                    self._psi[0], 0.0, 0.0)
        if tau_s >= t_end:
            v = float(self.plan.v[-1])
            dt = tau_s - t_end
            return (self._x[-1] + v * dt * math.cos(self._psi[-1]), self._y[-1] + v * dt * math.sin(self._psi[-1]),
                    self._psi[-1], 0.0, 0.0)
        return tuple(float(np.interp(tau_s, self._t, a)) for a in (self._x, self._y, self._psi, self._phi,
                                                                     self._phi_dot))  # type: ignore[return-value]

    # -- control ---------------------------------------------------------------
    def command(self, est: EstimateState) -> ActuatorCommand:
        g = self.g
        dt = 0.0 if self._t_prev is None else max(0.0, est.t_s - self._t_prev)
        self._t_prev = est.t_s
        tau = est.t_s - self.turn_start_s
        x_r, y_r, psi_r, phi_ff, phi_dot_ff = self.reference(tau)
        phi, theta, psi = (float(a) for a in est.euler_rad)
        vn, ve, vd = (float(a) for a in est.v_ned_mps)
        v_ground = math.hypot(vn, ve)
        v_air = max(float(est.airspeed_mps), 10.0)
        chi = math.atan2(ve, vn) if v_ground > 5.0 else psi

        # guidance: cross-track (positive = right of the reference path)
        dx, dy = est.p_ned_m[0] - x_r, est.p_ned_m[1] - y_r
        e_ct = -dx * math.sin(psi_r) + dy * math.cos(psi_r)
        ct_corr = float(np.clip(-g.cross_track_gain_deg_per_m * e_ct, -g.cross_track_max_deg, g.cross_track_max_deg))
        chi_err = _wrap(psi_r + math.radians(ct_corr) - chi)
        bank_corr = math.atan(v_air / G_MPS2 * g.course_gain_per_s * chi_err)
        lim = math.radians(g.bank_correction_max_deg)
        bank_corr = float(np.clip(bank_corr, -lim, lim))
        phi_cmd = self.trim_bank_rad + phi_ff + bank_corr

        # lateral cyclic: roll-rate command
        e_phi = math.degrees(phi_cmd - phi)
        e_p = math.degrees(phi_dot_ff - float(est.phi_dot_rps))
        self._i_roll = self._clip_i(self._i_roll + g.roll_ki_per_deg_s * e_phi * dt)
        lateral = (g.roll_kp_per_deg * e_phi + self._i_roll + g.roll_rate_ff_per_deg_s * math.degrees(phi_dot_ff)
                   + g.roll_rate_kd_per_deg_s * e_p)

        # pedal: coordination (positive pedal yaws the nose left)
        r = float(est.omega_b_rps[2])
        r_ref = G_MPS2 * math.sin(phi - self.trim_bank_rad) * math.cos(theta) / v_air
        beta = self.sideslip_estimate(est)
        e_ay = float(est.ay_mps2) - self.trim_ay_mps2
        self._i_pedal = self._clip_i(self._i_pedal - g.pedal_ki_per_deg_s * math.degrees(beta) * dt)
        pedal = (g.pedal_kr_per_deg_s * math.degrees(r - r_ref) - g.pedal_kbeta_per_deg * math.degrees(beta)
                 + g.pedal_kay_per_mps2 * e_ay + self._i_pedal)

        # collective: altitude
        e_h = self.altitude_ref_m - (-float(est.p_ned_m[2]))
        hdot = -vd
        self._i_coll = self._clip_i(self._i_coll + g.coll_ki_per_m_s * e_h * dt)
        cphi = max(math.cos(phi - self.trim_bank_rad), 0.5)
        collective = g.coll_kh_per_m * e_h - g.coll_kv_per_mps * hdot + self._i_coll + g.coll_ff_per_g * (1.0 / cphi - 1.0)

        # longitudinal cyclic: airspeed
        e_v = self.airspeed_ref_mps - float(est.airspeed_mps)
        self._i_long = self._clip_i(self._i_long + g.long_ki_per_m * e_v * dt)
        # The AFCS pitch-rate damper opposes the pitch rate of a banked turn,
        # q = psi_dot sin(phi) cos(theta), and would push the nose down: cancel that part.
        phi_rel = phi - self.trim_bank_rad
        q_turn = G_MPS2 * math.tan(phi_rel) / v_air * math.sin(phi_rel) * math.cos(theta)
        longitudinal = g.long_kv_per_mps * e_v + self._i_long - g.long_q_ff_per_rad_s * q_turn

        cmd = ActuatorCommand(
            collective=float(np.clip(collective, -1.0, 1.0)), lateral=float(np.clip(lateral, -1.0, 1.0)),
            longitudinal=float(np.clip(longitudinal, -1.0, 1.0)), pedal=float(np.clip(pedal, -1.0, 1.0)),
        )
        self.last = {"tau_s": tau, "bank_cmd_rad": phi_cmd, "plan_phi_rad": phi_ff, "plan_psi_rad": psi_r,
                     "cross_track_m": e_ct, "course_err_rad": chi_err, "beta_est_rad": beta}
        return cmd

    def _clip_i(self, v: float) -> float:
        return float(np.clip(v, -self.g.integrator_limit, self.g.integrator_limit))

    @staticmethod
    def sideslip_estimate(est: EstimateState) -> float:
        """Sideslip from the velocity estimate in body axes [rad] (ground-relative: wind not removed)."""
        phi, theta, psi = (float(a) for a in est.euler_rad)
        v_b = _r_bn(phi, theta, psi) @ np.asarray(est.v_ned_mps, dtype=float)
        vt = float(np.linalg.norm(v_b))
        return math.asin(max(-1.0, min(1.0, v_b[1] / vt))) if vt > 1.0 else 0.0


def _r_bn(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation NED -> body (3-2-1 Euler)."""
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([
        [ct * cp, ct * sp, -st],
        [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
        [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct],
    ])


def perfect_estimate(truth: TruthState, prev: EstimateState | None = None) -> EstimateState:
    """Truth mapped onto an estimate (no noise): phi_dot from Euler kinematics, ay from ``f_b[1]``."""
    phi, theta, _ = (float(a) for a in truth.euler_rad)
    p, q, r = (float(a) for a in truth.omega_b_rps)
    phi_dot = p + math.tan(theta) * (q * math.sin(phi) + r * math.cos(phi))
    return EstimateState(t_s=truth.t_s, p_ned_m=np.array(truth.p_ned_m, dtype=float),
                         v_ned_mps=np.array(truth.v_ned_mps, dtype=float), euler_rad=np.array(truth.euler_rad, dtype=float),
                         omega_b_rps=np.array(truth.omega_b_rps, dtype=float), phi_dot_rps=phi_dot,
                         airspeed_mps=float(truth.airspeed_mps), ay_mps2=float(truth.f_b_mps2[1]))


def fly_direct(plan: Any, vehicle: Any, controller: TurnController | None = None, control_hz: float = 50.0,
               lead_in_s: float = 5.0, lead_out_s: float = 8.0, airspeed_kt: float | None = None,
               altitude_ft: float = 1000.0, gains: ControlGains | None = None) -> dict[str, np.ndarray]:
    """Air-start ``vehicle``, fly ``plan`` on perfect (truth) estimates, return truth series.

    The vehicle is reset at the plan's initial speed (or ``airspeed_kt``),
    ``altitude_ft`` and initial heading; the turn starts ``lead_in_s`` later,
    on the straight line ahead. When ``controller`` is None one is built from
    ``gains`` (default: :func:`load_gains`). Returns arrays keyed t_s, x_m,
    y_m, z_m, phi_deg, theta_deg, psi_deg (unwrapped), phi_dot_deg_s,
    beta_deg, alt_ft, airspeed_kt, rotor_rpm, bank_cmd_deg, plan_phi_deg,
    plan_psi_deg (unwrapped), cross_track_m, tau_s, trim_bank_deg (scalar
    repeated) and the four commands; on divergence, ``status``/``message`` keys
    are absent and :class:`SimulationDiverged` propagates.
    """
    v0_kt = float(plan.v[0] / KT_TO_MPS) if airspeed_kt is None else float(airspeed_kt)
    psi0_deg = math.degrees(float(plan.psi[0]))
    truth = vehicle.reset(v0_kt, altitude_ft, psi0_deg)
    if controller is None:
        v = v0_kt * KT_TO_MPS
        origin = truth.p_ned_m[:2] + v * lead_in_s * np.array([math.cos(plan.psi[0]), math.sin(plan.psi[0])])
        controller = TurnController(plan, gains or load_gains(), vehicle.trim_bank_rad, truth.t_s + lead_in_s, origin,
                                    altitude_ref_m=-truth.p_ned_m[2], airspeed_ref_mps=v,
                                    trim_ay_mps2=getattr(vehicle, "trim_ay_mps2", 0.0))
    dt = 1.0 / control_hz
    n = int(round((lead_in_s + float(plan.t[-1] - plan.t[0]) + lead_out_s) * control_hz))
    keys = ("t_s", "x_m", "y_m", "z_m", "phi_deg", "theta_deg", "psi_deg", "phi_dot_deg_s", "beta_deg", "alt_ft",
            "airspeed_kt", "rotor_rpm", "bank_cmd_deg", "plan_phi_deg", "plan_psi_deg", "cross_track_m", "tau_s",
            "collective", "lateral", "longitudinal", "pedal")
    out: dict[str, list[float]] = {k: [] for k in keys}
    est = perfect_estimate(truth)
    for _ in range(n):
        cmd = controller.command(est)
        info = controller.last
        s = truth
        for k, val in (("t_s", s.t_s), ("x_m", s.p_ned_m[0]), ("y_m", s.p_ned_m[1]), ("z_m", s.p_ned_m[2]),
                       ("phi_deg", math.degrees(s.euler_rad[0])), ("theta_deg", math.degrees(s.euler_rad[1])),
                       ("psi_deg", math.degrees(s.euler_rad[2])), ("phi_dot_deg_s", math.degrees(est.phi_dot_rps)),
                       ("beta_deg", math.degrees(s.beta_rad)), ("alt_ft", s.alt_msl_m / FT_TO_M),
                       ("airspeed_kt", s.airspeed_mps / KT_TO_MPS), ("rotor_rpm", s.rotor_rpm),
                       ("bank_cmd_deg", math.degrees(info["bank_cmd_rad"])),
                       ("plan_phi_deg", math.degrees(info["plan_phi_rad"])),
                       ("plan_psi_deg", math.degrees(info["plan_psi_rad"])), ("cross_track_m", info["cross_track_m"]),
                       ("tau_s", info["tau_s"]), ("collective", cmd.collective), ("lateral", cmd.lateral),
                       ("longitudinal", cmd.longitudinal), ("pedal", cmd.pedal)):
            out[k].append(float(val))
        truth = vehicle.step(cmd, dt)
        est = perfect_estimate(truth, est)
    res = {k: np.asarray(v) for k, v in out.items()}
    res["psi_deg"] = np.degrees(np.unwrap(np.radians(res["psi_deg"])))
    res["trim_bank_deg"] = np.full(n, math.degrees(vehicle.trim_bank_rad))
    return res


def turn_metrics(series: dict[str, np.ndarray], altitude_ft: float, airspeed_kt: float,
                 heading_change_deg: float) -> dict[str, float]:
    """Acceptance metrics of a :func:`fly_direct` run (bank judged relative to the trim bank).

    Bank error = (phi - trim_bank) - plan phi over the turn and lead-out; the
    heading change is the final heading minus the heading at turn entry.
    """
    m = series["tau_s"] >= 0.0
    trim = series["trim_bank_deg"][0]
    e_bank = (series["phi_deg"] - trim - series["plan_phi_deg"])[m]
    beta = series["beta_deg"][m]
    i0 = int(np.argmax(m))
    dpsi = series["psi_deg"][-1] - series["psi_deg"][i0]
    return {
        "bank_err_rms_deg": float(np.sqrt(np.mean(e_bank ** 2))),
        "bank_err_max_deg": float(np.max(np.abs(e_bank))),
        "beta_rms_deg": float(np.sqrt(np.mean(beta ** 2))),
        "beta_max_deg": float(np.max(np.abs(beta))),
        "alt_err_max_ft": float(np.max(np.abs(series["alt_ft"] - altitude_ft))),
        "airspeed_err_max_kt": float(np.max(np.abs(series["airspeed_kt"] - airspeed_kt))),
        "heading_change_deg": float(dpsi),
        "heading_err_deg": float(dpsi - heading_change_deg),
        "cross_track_max_m": float(np.max(np.abs(series["cross_track_m"][m]))),
    }


__all__ = ["ControlGains", "GainsError", "TurnController", "fly_direct", "gains_from_table", "load_gains",
           "perfect_estimate", "turn_metrics", "SimulationDiverged"]

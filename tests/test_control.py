"""TurnController: gains loading, estimate mapping, reference, and flown turns (acceptance)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from harness.sim.control import ControlGains, GainsError, TurnController, gains_from_table, load_gains
from harness.sim.evaluation import turn_metrics
from harness.sim.truth_feedback import fly_on_truth, perfect_estimate
from harness.sim.jsbsim_vehicle import JsbsimVehicle
from harness.sim.types import EstimateState, TruthState
from planner import TurnPlanner, TurnRequest, Weights, load_envelope

# log10(w_t/w_s) = 1 plans 27.6 deg of bank for a 90 deg turn at 70 kt (Weights(970, 30) plans 33 deg).
W_ACCEPT = Weights.from_log10_ratio(1.0)


@pytest.fixture(scope="module")
def planner() -> TurnPlanner:
    return TurnPlanner(load_envelope("ah1s"), 100)


def _fly(planner: TurnPlanner, kt: float, dpsi: float, weights: Weights = W_ACCEPT, gains: ControlGains | None = None,
         **vehicle: object) -> tuple[dict, dict]:
    plan = planner.plan(TurnRequest(airspeed_kt=kt, heading_change_deg=dpsi), weights).trajectory
    s = fly_on_truth(plan, JsbsimVehicle(**vehicle), control_hz=50, lead_in_s=5, lead_out_s=8, gains=gains).truth
    return s, turn_metrics(s, 1000.0, kt, dpsi)


def _check_acceptance(m: dict) -> None:
    assert m["bank_err_rms_deg"] <= 1.0 and m["bank_err_max_deg"] <= 3.0, m
    assert m["beta_rms_deg"] <= 1.0 and m["beta_max_deg"] <= 2.5, m
    assert m["alt_err_max_ft"] <= 10.0, m
    assert m["airspeed_err_max_kt"] <= 5.0, m
    assert abs(m["heading_err_deg"]) <= 2.0, m


def test_load_gains_from_bundled_profile():
    g = load_gains("ah1s")
    assert isinstance(g, ControlGains)
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.roll_kp_per_deg = 1.0  # type: ignore[misc]


def test_gains_errors_name_file_and_key():
    table = dataclasses.asdict(load_gains())
    del table["pedal_kbeta_per_deg"]
    with pytest.raises(GainsError, match=r"x\.toml: \[control\] is missing key\(s\) pedal_kbeta_per_deg"):
        gains_from_table(table, "x.toml")
    table = dataclasses.asdict(load_gains()) | {"coll_kh_per_m": -1.0}
    with pytest.raises(GainsError, match=r"x\.toml: \[control\]\.coll_kh_per_m must be a finite number >= 0"):
        gains_from_table(table, "x.toml")
    with pytest.raises(GainsError, match=r"x\.toml: missing \[control\] table"):
        gains_from_table(None, "x.toml")
    with pytest.raises(GainsError, match="unknown key"):
        gains_from_table(dataclasses.asdict(load_gains()) | {"roll_kp": 1.0}, "x.toml")


def _truth(phi: float, theta: float, pqr: tuple[float, float, float]) -> TruthState:
    return TruthState(t_s=1.0, p_ned_m=np.zeros(3), v_ned_mps=np.array([36.0, 0, 0]),
                      euler_rad=np.array([phi, theta, 0.0]), omega_b_rps=np.array(pqr),
                      f_b_mps2=np.array([0.0, 0.3, -9.8]), airspeed_mps=36.0, beta_rad=0.0, alt_msl_m=300.0,
                      agl_m=300.0, lat_deg=0.0, lon_deg=0.0, rotor_rpm=323.0)


def test_perfect_estimate_euler_kinematics():
    e = perfect_estimate(_truth(0.3, 0.0, (0.1, 0.2, 0.3)))
    assert e.phi_dot_rps == pytest.approx(0.1)  # theta = 0: phi_dot = p
    phi, th = 0.3, 0.2
    e = perfect_estimate(_truth(phi, th, (0.1, 0.2, 0.3)))
    assert e.phi_dot_rps == pytest.approx(0.1 + math.tan(th) * (0.2 * math.sin(phi) + 0.3 * math.cos(phi)))
    assert e.ay_mps2 == pytest.approx(0.3)
    assert e.airspeed_mps == 36.0


def test_reference_lead_in_and_lead_out(planner):
    plan = planner.plan(TurnRequest(70, 90), W_ACCEPT).trajectory
    ctl = TurnController(plan, load_gains(), -0.026, turn_start_s=5.0, origin_ned_m=np.array([180.0, 0.0]),
                         altitude_ref_m=304.8)
    x, y, psi, phi, phid = ctl.reference(-5.0)
    assert (phi, phid, psi) == (0.0, 0.0, pytest.approx(0.0))
    assert x == pytest.approx(180.0 - 5.0 * plan.v[0]) and y == pytest.approx(0.0)
    x, y, psi, phi, _ = ctl.reference(plan.duration + 2.0)
    assert psi == pytest.approx(math.pi / 2, abs=1e-6) and phi == 0.0
    assert y == pytest.approx(plan.y[-1] + 2.0 * plan.v[-1], abs=1e-6)


def test_command_is_deterministic_and_straight_at_trim(planner):
    plan = planner.plan(TurnRequest(70, 90), W_ACCEPT).trajectory

    def run() -> list:
        ctl = TurnController(plan, load_gains(), -0.026, turn_start_s=5.0, origin_ned_m=np.array([180.0, 0.0]),
                             altitude_ref_m=304.8, airspeed_ref_mps=36.0)
        est = EstimateState(t_s=0.0, p_ned_m=np.array([0, 0, -304.8]), v_ned_mps=np.array([36.0, 0, 0]),
                            euler_rad=np.array([-0.026, 0, 0]), omega_b_rps=np.zeros(3), phi_dot_rps=0.0,
                            airspeed_mps=36.0, ay_mps2=0.0)
        return [ctl.command(dataclasses.replace(est, t_s=0.02 * i)).as_array() for i in range(5)]

    a, b = run(), run()
    np.testing.assert_array_equal(np.array(a), np.array(b))
    np.testing.assert_allclose(a[-1], 0.0, atol=1e-9)  # on trim, on the path: nothing to correct


@pytest.mark.slow
@pytest.mark.parametrize("dpsi", [90.0, -90.0])
def test_acceptance_turn_70kt_both_directions(planner, dpsi):
    s, m = _fly(planner, 70.0, dpsi)
    assert 25.0 <= np.max(np.abs(s["plan_phi_deg"])) <= 30.0
    _check_acceptance(m)
    # measured here: bank RMS 0.2-0.3 deg, sideslip RMS 0.1-0.2 deg; keep margin for noisy sensors
    assert m["bank_err_rms_deg"] < 0.6 and m["beta_rms_deg"] < 0.5
    assert not s["in_turn"][0] and s["in_turn"].any()


@pytest.mark.slow
@pytest.mark.parametrize("kt,dpsi,weights", [(70.0, 45.0, W_ACCEPT), (70.0, 180.0, W_ACCEPT), (60.0, 90.0, W_ACCEPT),
                                             (90.0, -90.0, W_ACCEPT), (70.0, -90.0, Weights(970, 30))])
def test_same_gains_fly_other_turns(planner, kt, dpsi, weights):
    s, m = _fly(planner, kt, dpsi, weights)
    _check_acceptance(m)
    if weights != W_ACCEPT:
        assert 32.0 < np.max(np.abs(s["plan_phi_deg"])) < 34.0


@pytest.mark.slow
def test_sustained_45deg_bank_needs_the_halved_pitch_damper(planner):
    """Weights(970, 30) plans 45 deg (the envelope limit) for a 180 deg turn at 70 kt.

    With the AH-1S's own AFCS pitch-rate damper the longitudinal cyclic saturates
    holding the turn's pitch rate and the airspeed runs ~6 kt high (measured 5.8 kt);
    half the damper (and half the feed-forward that cancels it) flies the turn.
    """
    s, m = _fly(planner, 70.0, 180.0, Weights(970, 30))
    assert np.max(np.abs(s["plan_phi_deg"])) == pytest.approx(45.0, abs=0.1)
    assert np.min(s["longitudinal"]) == -1.0 and m["airspeed_err_max_kt"] > 5.0
    gains = dataclasses.replace(load_gains(), long_q_ff_per_rad_s=load_gains().long_q_ff_per_rad_s / 2)
    s, m = _fly(planner, 70.0, 180.0, Weights(970, 30), gains, pitch_rate_gain=0.727 / 2)
    _check_acceptance(m)
    assert np.min(s["longitudinal"]) > -0.8


def _coordinated_estimate(t_s: float, euler: tuple[float, float, float], v_air_b: tuple[float, float, float],
                          wind_ned: tuple[float, float], p_ned: tuple[float, float, float] = (0.0, 0.0, -304.8)
                          ) -> EstimateState:
    """An estimate whose air velocity is ``v_air_b`` in body axes (3-2-1 Euler), plus a horizontal wind."""
    phi, th, psi = euler
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
    r_bn = np.array([[ct * cp, ct * sp, -st], [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
                     [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct]])
    v_air_ned = r_bn.T @ np.asarray(v_air_b, dtype=float)
    return EstimateState(t_s=t_s, p_ned_m=np.array(p_ned, dtype=float), v_ned_mps=v_air_ned + [*wind_ned, 0.0],
                         euler_rad=np.array(euler), omega_b_rps=np.zeros(3), phi_dot_rps=0.0,
                         airspeed_mps=float(np.linalg.norm(v_air_b)), ay_mps2=0.0)


def _controller(plan, **gains: float) -> TurnController:
    return TurnController(plan, dataclasses.replace(load_gains(), **gains), -0.026, turn_start_s=5.0,
                          origin_ned_m=np.array([180.0, 0.0]), altitude_ref_m=304.8, airspeed_ref_mps=36.0)


def test_wind_estimate_and_air_relative_sideslip(planner):
    """Known answer: zero sideslip in a banked, pitched, climbing attitude in a 5 m/s wind gives that wind back."""
    plan = planner.plan(TurnRequest(70, 90), W_ACCEPT).trajectory
    ctl = _controller(plan, wind_track_s=0.0)
    wind = (3.0, -4.0)
    euler = (0.5, 0.1, 1.0)
    for i in range(3):  # lead-in (tau < 0): the estimate is initialised and filtered
        ctl.command(_coordinated_estimate(0.02 * i, euler, (36.0, 0.0, 1.0), wind))
    assert (ctl.diagnostics.wind_n_mps, ctl.diagnostics.wind_e_mps) == (pytest.approx(3.0, abs=1e-9), pytest.approx(-4.0, abs=1e-9))
    assert ctl.diagnostics.beta_est_rad == pytest.approx(0.0, abs=1e-12)
    # held after turn entry (wind_track_s = 0): a real sideslip of 3 deg is seen as 3 deg, air-relative
    v_b = (36.0 * math.cos(math.radians(3.0)), 36.0 * math.sin(math.radians(3.0)), 0.0)
    ctl.command(_coordinated_estimate(6.0, euler, v_b, wind))
    assert math.degrees(ctl.diagnostics.beta_est_rad) == pytest.approx(3.0, abs=1e-9)
    assert ctl.diagnostics.wind_n_mps == pytest.approx(3.0, abs=1e-9)
    # the ground-relative sideslip (wind ignored) would be far off
    beta_ground = math.degrees(TurnController.sideslip_estimate(_coordinated_estimate(0, euler, v_b, wind)))
    assert abs(beta_ground - 3.0) > 5.0
    assert TurnController.sideslip_estimate(_coordinated_estimate(0, euler, v_b, wind), wind) == pytest.approx(
        math.radians(3.0), abs=1e-9)


def test_reference_drifts_with_the_wind_and_errors_are_exposed(planner):
    plan = planner.plan(TurnRequest(70, 90), W_ACCEPT).trajectory
    ctl = _controller(plan, wind_track_s=0.0)
    wind = (2.0, 5.0)
    dt = 0.02
    for i in range(501):  # t = 0 .. 10 s: lead-in, then 5 s into the turn
        t = dt * i
        x_ref, y_ref, psi_ref, phi_ref, _ = ctl.reference(t - 5.0)
        p = (x_ref + wind[0] * t, y_ref + wind[1] * t + 1.0, -304.8 - 2.0)  # 1 m right of the drifting path, 2 m high
        ctl.command(_coordinated_estimate(t, (-0.026 + phi_ref + 0.01, 0.0, psi_ref + 0.02), (37.0, 0.0, 0.0), wind, p))
    last = ctl.diagnostics
    assert last.tau_s == pytest.approx(5.0) and last.in_turn is True
    x_ref, y_ref, psi_ref, _, _ = ctl.reference(5.0)
    assert last.ref_n_m == pytest.approx(x_ref + wind[0] * 10.0, abs=1e-6)
    assert last.ref_e_m == pytest.approx(y_ref + wind[1] * 10.0, abs=1e-6)
    assert last.cross_track_m == pytest.approx(math.cos(psi_ref), abs=1e-6)
    assert last.bank_error_rad == pytest.approx(0.01, abs=1e-9)
    assert last.heading_error_rad == pytest.approx(0.02, abs=1e-9)
    assert last.altitude_error_m == pytest.approx(2.0, abs=1e-9)
    assert last.airspeed_error_mps == pytest.approx(1.0, abs=1e-9)
    ctl.command(_coordinated_estimate(5.0 + plan.duration + 0.1, (-0.026, 0.0, plan.psi[-1] + 2 * math.pi - 0.01),
                                      (36.0, 0.0, 0.0), wind))
    assert ctl.diagnostics.in_turn is False
    assert ctl.diagnostics.heading_error_rad == pytest.approx(-0.01, abs=1e-9)  # wrapped


def test_air_mass_epoch_accounts_for_drift_before_the_first_command(planner):
    plan = planner.plan(TurnRequest(70, 90), W_ACCEPT).trajectory
    ctl = TurnController(plan, dataclasses.replace(load_gains(), wind_track_s=0.0), -0.026, turn_start_s=5.0,
                         origin_ned_m=np.array([180.0, 0.0]), altitude_ref_m=304.8, airspeed_ref_mps=36.0,
                         air_mass_epoch_s=0.0)
    wind = (0.0, 7.7)
    ctl.command(_coordinated_estimate(2.0, (-0.026, 0.0, 0.0), (36.0, 0.0, 0.0), wind, (72.0, 15.4, -304.8)))
    x_ref, y_ref, _, _, _ = ctl.reference(-3.0)
    assert (ctl.diagnostics.ref_n_m, ctl.diagnostics.ref_e_m) == (pytest.approx(x_ref), pytest.approx(y_ref + 15.4))
    assert ctl.diagnostics.cross_track_m == pytest.approx(0.0, abs=1e-9)  # engaged 2 s late, on the drifted path


@pytest.mark.slow
@pytest.mark.parametrize("dpsi,wind_kt,wind_from_deg,weights", [
    (90.0, 15.0, 270.0, W_ACCEPT), (-90.0, 15.0, 270.0, W_ACCEPT), (90.0, 10.0, 180.0, Weights(970, 30))])
def test_acceptance_turn_in_steady_wind(planner, dpsi, wind_kt, wind_from_deg, weights):
    """Flown in the air mass: coordinated, on the planned bank, ends on the requested heading."""
    s, m = _fly(planner, 70.0, dpsi, weights, wind_speed_kt=wind_kt, wind_from_deg=wind_from_deg)
    _check_acceptance(m)
    frm = math.radians(wind_from_deg)
    wind = -wind_kt * 0.514444 * np.array([math.cos(frm), math.sin(frm)])
    np.testing.assert_allclose([s["wind_n_mps"][-1], s["wind_e_mps"][-1]], wind, atol=0.3)  # estimated, not truth
    # measured here (15 kt from 270): bank RMS 0.28/0.31 deg, sideslip RMS 0.13/0.14 deg; was 3.3 / 7.4 deg
    assert m["bank_err_rms_deg"] < 0.7 and m["beta_rms_deg"] < 0.5
    assert m["cross_track_max_m"] < 5.0  # from the drifting (air-mass) reference


@pytest.mark.slow
def test_turn_in_light_turbulence(planner):
    s, m = _fly(planner, 70.0, 90.0, turbulence="light", seed=1)
    # measured here: bank RMS 1.17 deg, sideslip RMS 1.22 deg, heading error +1.04 deg (8-run worst 1.17/1.35/1.04)
    assert m["bank_err_rms_deg"] <= 1.5 and m["beta_rms_deg"] <= 1.5, m
    assert abs(m["heading_err_deg"]) <= 2.0, m
    assert m["alt_err_max_ft"] <= 15.0 and m["airspeed_err_max_kt"] <= 6.0, m


def test_roll_rate_command_stays_in_the_plan_envelope(planner):
    """Known answer: a 5 deg bank error at the plan's peak roll rate commands no more than the envelope edge.

    The envelope is the plan's roll-rate range widened by roll_envelope_margin_frac of its upsilon plus
    roll_envelope_margin_deg_s; in stick units it is that rate times roll_rate_ff_per_deg_s.
    """
    plan = planner.plan(TurnRequest(70, 90), W_ACCEPT).trajectory
    g = load_gains()
    pd = np.degrees(plan.phi_dot)
    i_pk = int(np.argmax(pd))
    tau_pk = float(plan.t[i_pk] - plan.t[0])
    margin = g.roll_envelope_margin_frac * (pd.max() - min(pd.min(), 0.0)) + g.roll_envelope_margin_deg_s
    hi = g.roll_rate_ff_per_deg_s * (pd.max() + margin)

    def lateral(tau: float, clip: float) -> float:
        ctl = _controller(plan, roll_envelope_clip_total=clip, roll_envelope_error_deg=5.0)  # 2 deg: held
        x, y, psi, phi, _ = ctl.reference(tau)  # on the reference path and heading, in calm air
        est = EstimateState(t_s=5.0 + tau, p_ned_m=np.array([x, y, -304.8]),
                            v_ned_mps=np.array([36.0 * math.cos(psi), 36.0 * math.sin(psi), 0.0]),
                            euler_rad=np.array([-0.026 + phi - math.radians(2.0), 0, psi]),  # 2 deg short
                            omega_b_rps=np.zeros(3), phi_dot_rps=0.0, airspeed_mps=36.0, ay_mps2=0.0)
        return ctl.command(est).lateral

    assert lateral(tau_pk, 1.0) == pytest.approx(hi, rel=1e-9)
    assert lateral(tau_pk, 0.0) == pytest.approx(g.roll_rate_ff_per_deg_s * pd.max() + 2.0 * g.roll_kp_per_deg, rel=1e-6)
    # far from the turn (beyond roll_envelope_margin_s) nothing is clipped
    far = -(g.roll_envelope_margin_s + 1.0)
    assert lateral(far, 1.0) == pytest.approx(2.0 * g.roll_kp_per_deg, rel=1e-6) == lateral(far, 0.0)


def test_bank_correction_rate_is_limited(planner):
    """A 10 deg heading step in the lead-in moves the bank command by at most bank_correction_rate_max per second."""
    plan = planner.plan(TurnRequest(70, 90), W_ACCEPT).trajectory
    on = {"bank_correction_tau_s": 0.3, "bank_correction_rate_max_deg_s": 3.0}
    g = dataclasses.replace(load_gains(), **on)
    ctl = _controller(plan, **on)
    est = EstimateState(t_s=0.0, p_ned_m=np.array([0, 0, -304.8]), v_ned_mps=np.array([36.0, 0, 0]),
                        euler_rad=np.array([-0.026, 0, 0]), omega_b_rps=np.zeros(3), phi_dot_rps=0.0,
                        airspeed_mps=36.0, ay_mps2=0.0)
    ctl.command(est)
    assert ctl.diagnostics.bank_cmd_rad == pytest.approx(-0.026, abs=1e-9)
    turned = dataclasses.replace(est, euler_rad=np.array([-0.026, 0, math.radians(-10.0)]))
    cmds = []
    for i in range(1, 26):  # 0.5 s at 50 Hz, tau = -5 .. -4.5 s: outside the roll-rate envelope
        ctl.command(dataclasses.replace(turned, t_s=0.02 * i))
        cmds.append(ctl.diagnostics.bank_cmd_rad)
    steps = np.degrees(np.diff([-0.026] + cmds))
    assert np.all(steps >= 0.0) and np.max(steps) <= g.bank_correction_rate_max_deg_s * 0.02 + 1e-9
    assert math.degrees(cmds[-1] + 0.026) == pytest.approx(0.5 * g.bank_correction_rate_max_deg_s, rel=0.05)


def _straight_estimate(t_s: float, phi: float, phi_dot: float = 0.0, psi: float = 0.0, r: float = 0.0) -> EstimateState:
    """On the lead-in path (north at 36 m/s from the origin), bank ``phi``, heading ``psi`` [rad]."""
    return EstimateState(t_s=t_s, p_ned_m=np.array([36.0 * t_s, 0, -304.8]), v_ned_mps=np.array([36.0, 0, 0]),
                         euler_rad=np.array([phi, 0, psi]), omega_b_rps=np.array([phi_dot, 0.0, r]),
                         phi_dot_rps=phi_dot, airspeed_mps=36.0, ay_mps2=0.0)


@pytest.mark.parametrize("tau_s", [0.5, 1.0])
def test_bank_blend_spreads_a_fusion_step_and_passes_motion(planner, tau_s):
    """Known answers for the complementary filter of the bank fed back (bank_blend_tau_s).

    A bank step with no roll rate behind it (what a filter update injects) reaches the roll loop as
    dt / (tau + dt) of itself per step; a bank that moves as the roll rate says passes unlagged, i.e.
    commands exactly what the unfiltered loop commands.
    """
    plan = planner.plan(TurnRequest(70, 90), W_ACCEPT).trajectory
    dt, g = 0.02, load_gains()
    k = g.roll_kp_per_deg + g.roll_ki_per_deg_s * dt  # P and one step of I per deg of bank error
    trim = -0.026
    # a 1 deg step at the second command, zero rate: only the blended share of it is fought
    lat = {}
    for tau in (0.0, tau_s):
        ctl = _controller(plan, bank_blend_tau_s=tau)
        ctl.command(_straight_estimate(0.0, trim))
        lat[tau] = ctl.command(_straight_estimate(dt, trim + math.radians(1.0))).lateral
    assert lat[0.0] == pytest.approx(-k * 1.0, rel=1e-9)
    assert lat[tau_s] == pytest.approx(-k * dt / (tau_s + dt), rel=1e-9)
    # a roll at 5 deg/s, bank and rate consistent: the same commands with and without the filter
    p = math.radians(5.0)
    seq = {}
    for tau in (0.0, tau_s):
        ctl = _controller(plan, bank_blend_tau_s=tau)
        seq[tau] = [ctl.command(_straight_estimate(i * dt, trim + p * i * dt, p)).lateral for i in range(50)]
    np.testing.assert_allclose(seq[tau_s], seq[0.0], rtol=1e-9, atol=1e-12)


def test_heading_blend_spreads_a_heading_step(planner):
    """heading_blend_tau_s: a 1 deg heading step with no yaw rate moves the heading loop's input by
    dt / (tau + dt) of it per step (known answer through the bank correction's atan)."""
    plan = planner.plan(TurnRequest(70, 90), W_ACCEPT).trajectory
    dt, tau = 0.02, 1.0
    g = load_gains()
    corr = {}
    for t in (0.0, tau):
        ctl = _controller(plan, heading_blend_tau_s=t, cross_track_gain_deg_per_m=0.0)  # the heading loop alone
        ctl.command(_straight_estimate(0.0, -0.026))
        ctl.command(_straight_estimate(dt, -0.026, psi=math.radians(1.0)))
        corr[t] = ctl.diagnostics.bank_corr_rad
    k = 36.0 / 9.80665 * g.course_gain_per_s
    assert corr[0.0] == pytest.approx(math.atan(k * math.radians(-1.0)), rel=1e-6)
    assert corr[tau] == pytest.approx(math.atan(k * math.radians(-1.0) * dt / (tau + dt)), rel=1e-6)


def test_a_profile_without_the_blend_keys_flies_without_the_filters():
    from harness.sim.control import gains_from_table, load_gains

    table = {k: v for k, v in dataclasses.asdict(load_gains()).items()
             if k not in ("bank_blend_tau_s", "heading_blend_tau_s")}
    g = gains_from_table(table, "old.toml")
    assert g.bank_blend_tau_s == 0.0 and g.heading_blend_tau_s == 0.0

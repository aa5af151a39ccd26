"""TurnController: gains loading, estimate mapping, reference, and flown turns (acceptance)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from harness.control import (ControlGains, GainsError, TurnController, fly_direct, gains_from_table, load_gains,
                             perfect_estimate, turn_metrics)
from harness.jsbsim_vehicle import JsbsimVehicle
from harness.types import EstimateState, TruthState
from planner import TurnPlanner, TurnRequest, Weights, load_envelope

# log10(w_t/w_s) = 1 plans 27.6 deg of bank for a 90 deg turn at 70 kt (Weights(970, 30) plans 33 deg).
W_ACCEPT = Weights.from_log10_ratio(1.0)


@pytest.fixture(scope="module")
def planner() -> TurnPlanner:
    return TurnPlanner(load_envelope("ah1s"), 100)


def _fly(planner: TurnPlanner, kt: float, dpsi: float) -> tuple[dict, dict]:
    plan = planner.plan(TurnRequest(airspeed_kt=kt, heading_change_deg=dpsi), W_ACCEPT).trajectory
    s = fly_direct(plan, JsbsimVehicle(), control_hz=50, lead_in_s=5, lead_out_s=8)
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
    with pytest.raises(GainsError, match=r"x\.toml: no \[control\] table"):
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
    # measured here: bank RMS 0.23/0.33 deg, sideslip RMS 0.19/0.17 deg; keep margin for noisy sensors
    assert m["bank_err_rms_deg"] < 0.6 and m["beta_rms_deg"] < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("kt,dpsi", [(70.0, 45.0), (70.0, 180.0), (60.0, 90.0), (90.0, -90.0)])
def test_same_gains_fly_other_turns(planner, kt, dpsi):
    _, m = _fly(planner, kt, dpsi)
    _check_acceptance(m)

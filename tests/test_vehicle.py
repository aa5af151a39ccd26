"""JsbsimVehicle: air start, wind/turbulence properties, divergence detection, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.sim.jsbsim_vehicle import DivergenceLimits, JsbsimVehicle
from harness.sim.types import ActuatorCommand, ExitStatus, SimulationDiverged
from planner.units import FT_TO_M

KT = 0.514444
FT = 0.3048


def _series(v: JsbsimVehicle, cmd: ActuatorCommand, seconds: float, dt: float = 0.02) -> np.ndarray:
    rows = []
    for _ in range(int(round(seconds / dt))):
        s = v.step(cmd, dt)
        rows.append(np.concatenate([s.p_ned_m, s.v_ned_mps, s.euler_rad, s.omega_b_rps, s.f_b_mps2,
                                    [s.airspeed_mps, s.rotor_rpm]]))
    return np.array(rows)


def test_airstart_state_and_frames():
    v = JsbsimVehicle()
    s = v.reset(70.0, 1000.0, 90.0)
    assert s.t_s == pytest.approx(0.0)
    assert s.airspeed_mps / KT == pytest.approx(70.0, abs=0.05)
    assert s.alt_msl_m == pytest.approx(1000 * FT, abs=0.01)
    assert s.p_ned_m[2] == pytest.approx(-s.alt_msl_m)  # origin at MSL 0 below the start point
    assert s.agl_m == pytest.approx(s.alt_msl_m, abs=0.01)  # terrain at 0 ft
    assert np.hypot(*s.p_ned_m[:2]) < 0.01
    assert math.degrees(s.euler_rad[2]) == pytest.approx(90.0, abs=0.01)
    assert s.v_ned_mps[1] == pytest.approx(70 * KT, abs=0.1)  # flying east
    assert s.f_b_mps2[2] == pytest.approx(-9.8, abs=0.3)  # accelerometer reads -g in level flight
    assert 315 < s.rotor_rpm < 330
    assert -2.5 < math.degrees(v.trim_bank_rad) < -0.5  # DESIGN.md: ~-1.5 deg of bank in straight flight
    assert v.trim_command().as_array().tolist() == [0.0, 0.0, 0.0, 0.0]


def test_open_loop_trim_holds_for_20s():
    v = JsbsimVehicle()
    v.reset(70.0, 1000.0, 0.0)
    x = _series(v, v.trim_command(), 20.0)
    alt_ft = -x[:, 2] / FT
    assert np.max(np.abs(alt_ft - 1000.0)) < 3.0
    assert np.max(np.abs(x[:, 15] / KT - 70.0)) < 0.5


@pytest.mark.slow
def test_airstart_holds_60s_with_controller_straight():
    """Air start + the controller in its lead-in (straight-and-level) mode: 60 s within 5 ft and 1 kt."""
    from harness.sim.control import TurnController, load_gains
    from harness.sim.truth_feedback import perfect_estimate
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope

    plan = TurnPlanner(load_envelope("ah1s"), 40).plan(TurnRequest(70, 90), Weights(909, 91)).trajectory
    v = JsbsimVehicle()
    s = v.reset(70.0, 1000.0, 0.0)
    ctl = TurnController(plan, load_gains(), v.trim_bank_rad, turn_start_s=1e6, origin_ned_m=s.p_ned_m + [1e6 * 36.0, 0, 0],
                         altitude_ref_m=s.alt_msl_m, airspeed_ref_mps=70 * KT)
    alt, spd = [], []
    est = perfect_estimate(s)
    for _ in range(3000):
        s = v.step(ctl.command(est), 0.02)
        est = perfect_estimate(s)
        alt.append(s.alt_msl_m / FT)
        spd.append(s.airspeed_mps / KT)
    assert np.max(np.abs(np.array(alt) - 1000.0)) < 5.0
    assert np.max(np.abs(np.array(spd) - 70.0)) < 1.0


def test_steady_wind_changes_ground_speed_not_airspeed():
    v = JsbsimVehicle(wind_speed_kt=20.0, wind_from_deg=270.0)  # from the west: blows towards east
    s0 = v.reset(70.0, 1000.0, 0.0)
    assert s0.v_ned_mps[1] == pytest.approx(20 * KT, abs=0.05)
    assert v.property("atmosphere/wind-east-fps") == pytest.approx(20 * 1.6878, abs=0.01)
    x = _series(v, v.trim_command(), 3.0)
    assert x[-1, 15] / KT == pytest.approx(70.0, abs=1.0)  # airspeed unchanged
    assert x[-1, 4] == pytest.approx(20 * KT, abs=1.0)  # east ground speed = wind
    assert x[-1, 3] == pytest.approx(70 * KT, abs=1.0)


@pytest.mark.parametrize("wind_from_deg", [0.0, 180.0, 270.0])
def test_air_data_at_reset_include_the_wind(wind_from_deg):
    """run_ic() does not run FGWinds; the air start must not hand out the ground speed as airspeed."""
    v = JsbsimVehicle(wind_speed_kt=15.0, wind_from_deg=wind_from_deg)
    s = v.reset(70.0, 1000.0, 0.0)
    assert s.airspeed_mps / KT == pytest.approx(70.0, abs=0.05)
    assert abs(math.degrees(s.beta_rad)) < 0.2
    assert np.hypot(*s.p_ned_m[:2]) < 0.01  # the body did not move


def test_pitch_rate_damper_gain_is_applied_and_validated():
    v = JsbsimVehicle(pitch_rate_gain=0.3635)
    v.reset(70, 1000, 0)
    assert v.property("ap/afcs/adj/pitch-rate-ctrl-gain") == pytest.approx(0.3635)
    assert JsbsimVehicle.from_profile("ah1s").pitch_rate_gain == pytest.approx(0.727)  # the model's own
    with pytest.raises(ValueError, match="pitch_rate_gain must be a finite number >= 0"):
        JsbsimVehicle(pitch_rate_gain=float("nan"))


def test_turbulence_is_seeded_and_takes_effect():
    def run(turb: str, seed: int) -> np.ndarray:
        v = JsbsimVehicle(turbulence=turb, seed=seed)
        v.reset(70.0, 1000.0, 0.0)
        assert v.property("atmosphere/turb-type") == (3 if turb != "none" else 0)
        return _series(v, v.trim_command(), 4.0)

    calm, a, b, c = run("none", 1), run("moderate", 1), run("moderate", 1), run("moderate", 2)
    np.testing.assert_array_equal(a, b)  # same seed, same gusts
    assert np.max(np.abs(a[:, 9:12] - calm[:, 9:12])) > np.radians(0.5)  # body rates disturbed
    assert np.max(np.abs(a - c)) > 1e-3  # the seed matters


def test_unknown_turbulence_level_is_rejected():
    with pytest.raises(ValueError, match="turbulence 'stormy' is not one of none, light, moderate, severe"):
        JsbsimVehicle(turbulence="stormy")


def test_dt_must_be_integer_multiple_of_rate():
    v = JsbsimVehicle(rate_hz=150)
    v.reset(70, 1000, 0)
    with pytest.raises(ValueError, match="not a positive integer multiple of 1/150"):
        v.step(v.trim_command(), 0.015)


def test_nan_command_diverges():
    v = JsbsimVehicle()
    v.reset(70, 1000, 0)
    with pytest.raises(SimulationDiverged, match="not finite") as info:
        v.step(ActuatorCommand(float("nan"), 0, 0, 0), 0.02)
    assert info.value.status == ExitStatus.DIVERGED


def test_full_lateral_stick_rolls_past_the_bank_limit():
    v = JsbsimVehicle()
    v.reset(70, 1000, 0)
    with pytest.raises(SimulationDiverged, match="bank") as info:
        _series(v, ActuatorCommand(0, 1.0, 0, 0), 15.0)
    assert info.value.status == ExitStatus.DIVERGED


def test_low_air_start_with_collective_down_hits_the_ground():
    v = JsbsimVehicle()
    v.reset(70, 60, 0)
    with pytest.raises(SimulationDiverged, match="ground contact") as info:
        _series(v, ActuatorCommand(-0.25, 0, 0.0, 0), 30.0)
    assert info.value.status == ExitStatus.GROUND_CONTACT


def test_rotor_rpm_out_of_range():
    v = JsbsimVehicle(limits=DivergenceLimits(rotor_rpm_min=100.0, rotor_rpm_max=300.0))
    v.reset(70, 1000, 0)
    with pytest.raises(SimulationDiverged, match="rotor rpm") as info:
        v.step(v.trim_command(), 0.02)
    assert info.value.status == ExitStatus.ROTOR_RPM


def test_step_checks_each_limit_exactly_at_its_edge():
    """step's fast pre-check lets through only states inside every limit; at a limit's edge _check decides,
    with its own <= (a state exactly at the limit passes, one a hair beyond it fails)."""
    v = JsbsimVehicle()
    v.reset(70, 1000, 0)
    s = v.step(ActuatorCommand(0, 0.3, 0, 0), 0.02)
    phi, theta = (abs(math.degrees(a)) for a in s.euler_rad[:2])
    rate = math.degrees(max(abs(float(w)) for w in s.omega_b_rps))
    edges = {"bank": dict(bank_max_deg=phi), "pitch": dict(pitch_max_deg=theta), "body rate": dict(rate_max_deg_s=rate),
             "ground contact": dict(agl_min_ft=s.agl_m / FT_TO_M), "rotor rpm": dict(rotor_rpm_min=s.rotor_rpm)}
    for what, edge in edges.items():
        lim = DivergenceLimits(**edge)
        v.limits = lim
        v._check(s)  # at the edge: passes
        beyond = {k: x * (1 - 1e-12) if k.endswith("_max_deg") or k.endswith("_deg_s") else x * (1 + 1e-12)
                  for k, x in edge.items()}
        v.limits = DivergenceLimits(**beyond)
        with pytest.raises(SimulationDiverged, match=what):
            v._check(s)
        # and step takes the limits it is given (its pre-check bounds follow a new limits object)
        v.limits = DivergenceLimits(**{k: x * 0.5 if k.endswith("_max_deg") or k.endswith("_deg_s") else x * 2.0
                                       for k, x in edge.items()})
        with pytest.raises(SimulationDiverged, match=what):
            v.step(ActuatorCommand(0, 0.3, 0, 0), 0.02)
        v.limits = DivergenceLimits()


def test_same_inputs_give_identical_truth():
    cmds = [ActuatorCommand(0.02 * math.sin(0.1 * i), 0.05 * math.sin(0.05 * i), 0.0, 0.01) for i in range(150)]

    def run() -> np.ndarray:
        v = JsbsimVehicle(turbulence="light", seed=7)
        v.reset(70, 1000, 45)
        return np.array([np.concatenate([s.p_ned_m, s.euler_rad, s.omega_b_rps])
                         for s in (v.step(c, 0.02) for c in cmds)])

    np.testing.assert_array_equal(run(), run())


def test_from_profile_reads_airstart_table():
    v = JsbsimVehicle.from_profile("ah1s", seed=3)
    assert v.rate_hz == 150.0 and v.spinup_s == 5.0 and v.seed == 3


def test_flight_floor_from_the_profile_and_the_note(tmp_path):
    from aircraft import ProfileError
    from harness.sim.airframe import flight_floor_note, load_flight_floor

    floors = load_flight_floor("ah1s")
    assert floors["calm"] > 0 and floors["light"] > floors["calm"]
    assert flight_floor_note("ah1s", "none", 100.0) is None
    note = flight_floor_note("ah1s", "none", 0.5 * floors["calm"])
    assert note and "below the flight floor of ah1s in calm air" in note
    assert "not measured" in flight_floor_note("ah1s", "severe", 50.0)
    bad = tmp_path / "bad.toml"
    bad.write_text("[flight_floor]\nwindy = 3.0\n")
    with pytest.raises(ProfileError, match="unknown key flight_floor.windy"):
        load_flight_floor(bad)
    bad.write_text("[flight_floor]\ncalm_deg_s = -1.0\n")
    with pytest.raises(ProfileError, match="flight_floor.calm_deg_s must be a positive number"):
        load_flight_floor(bad)
    assert load_flight_floor(_no_floor(tmp_path)) == {}


def _no_floor(tmp_path):
    p = tmp_path / "nofloor.toml"
    p.write_text("[envelope]\n")
    return p

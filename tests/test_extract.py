"""Segmentation and turn extraction on synthetic flights with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import G_MPS2, TurnPlanner, TurnRequest, Weights, load_envelope
from tuning.extract import (
    SegmentConfig,
    count_peaks,
    extract_turns,
    label_samples,
    record_from_trajectory,
    segment,
)
from tuning.record import FlightRecord

DT_S = 0.1
V_MPS = 70 * 0.514444


@pytest.fixture(scope="module")
def planned_turn():
    planner = TurnPlanner(load_envelope("ah1s"), 100)
    return planner.plan(TurnRequest(airspeed_kt=70, heading_change_deg=90), Weights(970, 30)).trajectory


class Flight:
    """Builds a FlightRecord chunk by chunk at 10 Hz, integrating position and heading."""

    def __init__(self, altitude_m: float = 300.0):
        self.cols: dict[str, list[np.ndarray]] = {k: [] for k in
                                                  ("phi", "theta", "v", "psi_rate", "vd", "phi_dot", "track_off")}
        self.altitude_m = altitude_m

    def add(self, phi, v, psi_rate=None, theta=None, vd=None, phi_dot=None, track_off=None):
        phi = np.asarray(phi, float)
        n = phi.size
        v = np.broadcast_to(np.asarray(v, float), (n,)).copy()
        if psi_rate is None:  # coordinated
            psi_rate = G_MPS2 * np.tan(phi) / np.maximum(v, 0.1)
        psi_rate = np.broadcast_to(np.asarray(psi_rate, float), (n,))
        if phi_dot is None:
            phi_dot = np.gradient(phi, DT_S) if n > 1 else np.zeros(n)
        for key, val in (("phi", phi), ("v", v), ("psi_rate", psi_rate), ("phi_dot", phi_dot),
                         ("theta", 0.0 if theta is None else theta), ("vd", 0.0 if vd is None else vd),
                         ("track_off", 0.0 if track_off is None else track_off)):
            self.cols[key].append(np.broadcast_to(np.asarray(val, float), (n,)).copy())
        return self

    def straight(self, duration_s: float, v: float = V_MPS):
        return self.add(np.zeros(int(round(duration_s / DT_S))), v)

    def turn(self, traj, mirrored: bool = False):
        t = np.arange(0.0, traj.duration, DT_S)
        s = -1.0 if mirrored else 1.0
        return self.add(s * np.interp(t, traj.t, traj.phi), np.interp(t, traj.t, traj.v),
                        phi_dot=s * np.interp(t, traj.t, traj.phi_dot))

    def record(self, source: str = "synthetic.csv") -> FlightRecord:
        c = {k: np.concatenate(v) for k, v in self.cols.items()}
        n = c["phi"].size
        t = np.arange(n) * DT_S
        psi = np.concatenate([[0.0], np.cumsum(c["psi_rate"][:-1] * DT_S)])
        track = psi + c["track_off"]
        vn, ve = c["v"] * np.cos(track), c["v"] * np.sin(track)
        x = np.concatenate([[0.0], np.cumsum(vn[:-1] * DT_S)])
        y = np.concatenate([[0.0], np.cumsum(ve[:-1] * DT_S)])
        z = -self.altitude_m + np.concatenate([[0.0], np.cumsum(c["vd"][:-1] * DT_S)])
        phi = np.angle(np.exp(1j * c["phi"]))  # a log's bank is wrapped to (-pi, pi]
        return FlightRecord(t=t, x=x, y=y, z=z, vn=vn, ve=ve, vd=c["vd"], phi=phi, theta=c["theta"], psi=psi,
                            p=c["phi_dot"], q=c["psi_rate"] * np.sin(phi), r=c["psi_rate"] * np.cos(phi),
                            source=source, format="synthetic")


def pirouette(flight: Flight, duration_s: float = 10.0, heading_change_deg: float = 90.0):
    n = int(round(duration_s / DT_S))
    flight.add(np.zeros(n), 0.3, psi_rate=math.radians(heading_change_deg) / duration_s)


def test_turn_found_and_pirouette_rejected(planned_turn):
    f = Flight().straight(20)
    f.turn(planned_turn)
    f.straight(15)
    f.add(np.zeros(150), np.linspace(V_MPS, 0.3, 150))  # decelerate to hover
    f.add(np.zeros(30), 0.3)
    pirouette(f)
    f.add(np.zeros(50), 0.3)
    rec = f.record()
    rep = extract_turns(rec, 90, 15)
    assert len(rep.candidates) == 2
    turn, pir = rep.candidates
    assert turn.kept, turn.reason
    # the record integrates psi by Euler steps: heading change within 1 deg of the planned 90
    assert turn.heading_change_deg == pytest.approx(90.0, abs=1.0)
    assert turn.peak_bank_deg == pytest.approx(math.degrees(planned_turn.max_bank), abs=0.5)
    assert turn.t_start_s < 20.0 < 20.0 + planned_turn.duration < turn.t_end_s
    demo = turn.demonstration
    assert demo is not None
    assert demo.meta["source"] == "synthetic.csv" and demo.meta["direction"] == "right"
    assert demo.meta["t_start_log_s"] == pytest.approx(turn.t_start_s)
    assert abs(demo.phi[0]) < math.radians(1) and abs(demo.phi[-1]) < math.radians(1)
    assert math.degrees(demo.upsilon) == pytest.approx(math.degrees(planned_turn.upsilon), rel=0.03)
    assert not pir.kept
    assert "pirouette" in pir.reason and "hover" in pir.reason
    assert pir.heading_change_deg == pytest.approx(90.0, abs=2.0)
    assert pir.demonstration is None


def test_segments_label_straight_turn_hover(planned_turn):
    f = Flight().straight(20)
    f.turn(planned_turn)
    f.straight(15)
    f.add(np.zeros(100), np.linspace(V_MPS, 0.3, 100))
    f.add(np.zeros(100), 0.3)
    segs = segment(f.record())
    labels = [s.label for s in segs]
    assert labels[:3] == ["straight_level", "turning", "straight_level"]
    assert labels[-1] == "hover"
    turning = segs[1]
    assert turning.heading_change_deg == pytest.approx(90, abs=5)
    assert 18 < turning.t_start_s < 22


def test_climb_descent_and_takeoff_labels():
    f = Flight(altitude_m=0.0)
    f.add(np.zeros(50), 0.0)                  # on the ground
    f.add(np.zeros(80), 0.5, vd=-2.5)          # vertical take-off
    f.add(np.zeros(100), V_MPS)                # level
    f.add(np.zeros(100), V_MPS, vd=-3.0)       # climb
    f.add(np.zeros(100), V_MPS, vd=+3.0)       # descent
    f.add(np.zeros(100), V_MPS)
    labels = label_samples(f.record())
    assert labels[20] == "takeoff_landing" and labels[90] == "takeoff_landing"
    assert labels[180] == "straight_level"
    assert labels[280] == "climb" and labels[380] == "descent"


def test_roll_rejected(planned_turn):
    f = Flight().straight(20)
    n = 40  # a 360 deg aileron roll in 4 s, heading held
    f.add(np.linspace(0, 2 * np.pi, n), V_MPS, psi_rate=0.0, phi_dot=np.full(n, 2 * np.pi / 4))
    f.straight(20)
    f.turn(planned_turn)
    f.straight(10)
    rep = extract_turns(f.record())
    assert len(rep.candidates) == 2
    roll, turn = rep.candidates
    assert not roll.kept and "roll or loop" in roll.reason
    assert turn.kept


def test_turn_cut_by_log_end(planned_turn):
    f = Flight().straight(15)
    t = np.arange(0.0, 0.6 * planned_turn.duration, DT_S)  # log stops mid-turn
    f.add(np.interp(t, planned_turn.t, planned_turn.phi), V_MPS)
    rep = extract_turns(f.record())
    assert len(rep.candidates) == 1
    assert not rep.candidates[0].kept and "end of the log" in rep.candidates[0].reason


def test_turn_cut_by_log_start(planned_turn):
    f = Flight()
    t = np.arange(0.4 * planned_turn.duration, planned_turn.duration, DT_S)
    f.add(np.interp(t, planned_turn.t, planned_turn.phi), V_MPS)
    f.straight(15)
    rep = extract_turns(f.record())
    assert not rep.candidates[0].kept and "start of the log" in rep.candidates[0].reason


def test_left_turn_kept_and_flagged_wrong_size_rejected(planned_turn):
    f = Flight().straight(15)
    f.turn(planned_turn, mirrored=True)
    f.straight(15)
    half = planned_turn.duration / 2  # a smaller (~35 deg) turn: same bank shape, scaled
    t = np.arange(0.0, half, DT_S)
    f.add(0.5 * np.interp(t * 2, planned_turn.t, planned_turn.phi), V_MPS)
    f.straight(15)
    rep = extract_turns(f.record(), 90, 15)
    left, small = rep.candidates
    assert left.kept and left.heading_change_deg == pytest.approx(-90, abs=1.0)
    assert left.demonstration.meta["direction"] == "left" and "mirror" in left.reason
    mirrored = left.demonstration.mirrored()
    assert math.degrees(mirrored.delta_psi) == pytest.approx(90, abs=1.0)
    assert not small.kept and "outside 90 +- 15" in small.reason
    rep_r = extract_turns(f.record(), 90, 15, direction="right")
    assert "wrong direction" in rep_r.candidates[0].reason


def _two_lobes(dip_deg: float) -> np.ndarray:
    """Two bank lobes (25 and 20 deg) over 30 s with the bank at ``dip_deg`` between them: ~90-120 deg."""
    t = np.arange(0.0, 30.0, DT_S)
    bank = np.radians(dip_deg + (25 - dip_deg) * np.sin(np.pi * t / 15) ** 2 * (t < 15)
                      + (20 - dip_deg) * np.sin(np.pi * t / 15) ** 2 * (t >= 15))
    return bank * np.clip(t / 3, 0, 1) * np.clip((30 - t) / 3, 0, 1)


def test_two_turns_without_level_flight_between_and_yaw_without_bank_rejected(planned_turn):
    f = Flight().straight(15)
    f.add(_two_lobes(4.5), V_MPS)  # rolled nearly out (4.5 deg < 25 % of 25 deg) and in again: two turns
    f.straight(15)
    f.add(np.zeros(150), V_MPS, psi_rate=math.radians(6.0))  # flat (pedal) turn at speed
    f.straight(15)
    rep = extract_turns(f.record(), 90, 60)
    double, flat = rep.candidates
    assert not double.kept and "2 bank peaks" in double.reason
    assert not flat.kept and "yaw without bank" in flat.reason


def test_bank_eased_inside_one_turn_is_one_peak():
    """A dip that holds a third of the peak bank (8 of 25 deg) is the bank eased inside one turn."""
    f = Flight().straight(15)
    f.add(_two_lobes(8.0), V_MPS)
    f.straight(15)
    (turn,) = extract_turns(f.record(), 120, 60).candidates
    assert turn.kept, turn.reason


def test_sideways_flight_rejected():
    f = Flight().straight(15)
    phi = np.radians(25) * np.sin(np.linspace(0, np.pi, 200)) ** 2
    f.add(phi, V_MPS, track_off=np.radians(90))  # moving sideways relative to the nose
    f.straight(15, )
    rep = extract_turns(f.record(), 90, 90)
    assert "ground track differs" in rep.candidates[0].reason


def test_count_peaks_and_config_validation():
    x = np.linspace(0, 1, 200)
    assert count_peaks(np.sin(np.pi * x), 0.1) == 1
    assert count_peaks(np.sin(3 * np.pi * x) ** 2, 0.1) == 3
    lobes = 0.2 + 0.8 * np.sin(3 * np.pi * x) ** 2  # three lobes, the profile back to 0.2 between them
    assert count_peaks(lobes, 0.1) == 3
    assert count_peaks(lobes, 0.1, max_saddle=0.25) == 3
    assert count_peaks(lobes, 0.1, max_saddle=0.15) == 1
    with pytest.raises(ValueError, match="SegmentConfig.margin_s"):
        SegmentConfig(margin_s=-1)
    rec = record_from_trajectory(planned_turn_stub())
    with pytest.raises(ValueError, match="direction must be"):
        extract_turns(rec, direction="up")


def planned_turn_stub():
    from planner import Trajectory
    t = np.linspace(0, 10, 11)
    z = np.zeros_like(t)
    return Trajectory(t, t, z, z, z, z, z, np.full_like(t, 30.0))


def test_record_from_trajectory_roundtrip(planned_turn):
    rec = record_from_trajectory(planned_turn)
    assert np.allclose(rec.ground_speed, planned_turn.v)
    assert np.allclose(rec.p, planned_turn.phi_dot)
    assert rec.t[0] == 0.0


# ------------------------------------------------------------------ the structures of real flying
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tests.logfactory import ManoeuvreBuilder, flight_record  # noqa: E402


def _extract(builder, heading=90.0, tol=15.0, **cfg):
    return extract_turns(flight_record(builder.flight()), heading, tol, SegmentConfig(**cfg) if cfg else
                         SegmentConfig())


def test_turns_a_fifth_of_a_second_apart_are_separate_candidates():
    b = ManoeuvreBuilder().level(5).turn(90, 30).level(0.2).turn(-90, 35).level(0.2).turn(90, 25).level(5)
    rep = _extract(b)
    assert [c.category for c in rep.candidates] == ["kept", "kept", "kept"]
    assert [round(c.heading_change_deg) for c in rep.candidates] == [90, -90, 90]
    # no window reaches into the neighbouring turn
    assert all(a.t_end_s <= b_.t_start_s + 0.05 for a, b_ in zip(rep.candidates, rep.candidates[1:]))


def test_loop_and_roll_next_to_turns_are_rejected_alone():
    b = (ManoeuvreBuilder().level(5).turn(90, 30).level(0.2).loop(6).level(0.3).turn(-90, 30).level(0.3)
         .roll(3).level(0.2).turn(90, 35).level(5))
    rep = _extract(b)
    cats = [c.category for c in rep.candidates]
    assert cats == ["kept", "aerobatic", "kept", "aerobatic", "kept"], [c.reason for c in rep.candidates]
    loop, roll = rep.candidates[1], rep.candidates[3]
    assert "roll or loop (loop)" in loop.reason and "roll or loop (roll)" in roll.reason


def test_climbing_turn_kept_up_to_the_climb_limit_with_its_flight_path_angle():
    b = ManoeuvreBuilder().level(5).turn(180, 40, climb_deg=12).level(5)
    kept = _extract(b, 180, 25).candidates[0]
    assert kept.kept and kept.flight_path_angle_deg == pytest.approx(12, abs=0.5)
    assert kept.coordination_ratio == pytest.approx(1.0, abs=0.1)
    steep = _extract(b, 180, 25, climb_angle_max_deg=10).candidates[0]
    assert steep.category == "climb" and "climbing turn: flight-path angle +12" in steep.reason


def test_small_bump_in_a_launch_run_is_not_a_bank_peak_of_the_turn():
    b = ManoeuvreBuilder(speed_mps=0.0).level(5)
    for v in np.linspace(2, 25, 10):  # the launch run: accelerating on the ground with a 4.7 deg bump
        b.v = float(v)
        b.level(0.5, bank_deg=4.7 if 3 <= v <= 12 else 0.0)
    b.level(3).turn(180, 35).level(5)
    rep = _extract(b, 180, 25)
    turns = [c for c in rep.candidates if abs(c.heading_change_deg) > 90]
    assert len(turns) == 1 and turns[0].kept, [c.reason for c in rep.candidates]


def test_turn_starting_on_the_ground_is_not_called_cut_by_the_log():
    b = ManoeuvreBuilder(speed_mps=0.0).level(20, bank_deg=4.0)  # parked on a slope, then lifts off turning
    b.v = 25.0
    b.turn(90, 30).level(5)
    rep = _extract(b)
    assert rep.candidates, "the turn after lift-off must be a candidate"
    assert not any(c.category == "cut_by_log" for c in rep.candidates)
    assert rep.candidates[-1].kept, rep.candidates[-1].reason


def test_vehicle_turned_over_by_hand_is_ground_not_a_roll():
    b = ManoeuvreBuilder(speed_mps=0.9).level(5).roll(4).level(5, yaw_rate_deg_s=20).level(5)
    rep = _extract(b)
    assert rep.candidates and all(c.category == "ground_or_hover" for c in rep.candidates)
    assert all("on the ground or hovering" in c.reason or "pirouette" in c.reason for c in rep.candidates)


def test_slipping_and_knife_edge_flight_are_not_coordinated():
    flat = ManoeuvreBuilder().level(5).level(10, yaw_rate_deg_s=9).level(5)  # pedal turn, no bank
    c = _extract(flat).candidates[0]
    assert c.category == "not_coordinated" and "slipping" in c.reason and c.coordination_ratio < 0.5
    knife = ManoeuvreBuilder().level(5).turn(90, 70, coordinated=False).level(5)  # bank, no turn
    c = _extract(knife).candidates[0]
    assert c.category == "not_coordinated" and "knife-edge" in c.reason


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(turns=st.lists(st.tuples(st.sampled_from([-1, 1]), st.floats(60, 120), st.floats(15, 45),
                                st.floats(-8, 8), st.booleans(), st.floats(0.1, 2.0)),
                      min_size=1, max_size=4),
       speed=st.floats(15, 45))
def test_every_kept_turn_satisfies_the_coordinated_turn_relation(turns, speed):
    """Property: whatever mix of coordinated and slipping turns is flown, a kept turn's bank fits
    ``tan(phi) = v psi_dot / g`` within the configured coordination range, measured here independently."""
    cfg = SegmentConfig()
    b = ManoeuvreBuilder(speed_mps=speed).level(3)
    for sign, dpsi, bank, climb, coordinated, gap in turns:
        b.turn(sign * dpsi, bank, climb_deg=climb, coordinated=coordinated).level(gap)
    b.level(3)
    rep = extract_turns(flight_record(b.flight()), 90, 30, cfg)
    for c in rep.kept:
        d = c.demonstration
        rate = np.gradient(d.psi, d.t)
        banked = np.abs(d.phi) >= 0.5 * np.max(np.abs(d.phi))
        coord = np.degrees(np.arctan(np.abs(d.v * rate) / G_MPS2))[banked]
        ratio = float(np.mean(np.degrees(np.abs(d.phi[banked])))) / float(np.mean(coord))
        assert cfg.coordination_ratio_min - 0.05 <= ratio <= cfg.coordination_ratio_max + 0.05, c.reason

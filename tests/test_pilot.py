"""Human-like pilot model and the bundled demonstration tlogs (harness/pilot/, tuning/data/demos/)."""

from __future__ import annotations

import hashlib
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from harness.pilot.demos import DEFAULT_EPOCH_UNIX_S, MANIFEST_NAME, DemoSettings, draw_profile, generate_demo_logs
from harness.pilot.model import min_jerk

SHIPPED = Path(__file__).resolve().parents[1] / "tuning" / "data" / "demos"
# A short configuration: one flight, an air start, two ~90 deg turns and a cut turn (~75 s of sim time).
SMALL = DemoSettings(turns_per_flight=2, odd_turns_per_flight=0, rebank_every=0, airspeed_kt=(68.0, 72.0),
                     straight_s=(10.0, 11.0), first_straight_s=(8.0, 9.0), wind_max_kt=0.0)


def test_min_jerk_known_values():
    assert min_jerk(0.0) == (0.0, 0.0)
    assert min_jerk(1.0) == (1.0, 0.0)
    s, ds = min_jerk(0.5)
    assert s == pytest.approx(0.5) and ds == pytest.approx(1.875)  # peak rate 1.875 x mean rate
    u = np.linspace(0, 1, 1001)
    assert max(min_jerk(x)[1] for x in u) == pytest.approx(1.875)
    assert min_jerk(-1.0) == (0.0, 0.0) and min_jerk(2.0) == (1.0, 0.0)


def test_draw_profile_mix_of_turns():
    st = DemoSettings()
    p = draw_profile(np.random.default_rng(3), st, flight_index=0)
    sizes = [abs(t.heading_change_deg) for t in p.turns]
    assert len(p.turns) == st.turns_per_flight + 1  # + the turn cut by the end of the log
    assert p.turns[-1].cut_fraction > 0 and all(t.cut_fraction == 0 for t in p.turns[:-1])
    assert sum(t.rebank for t in p.turns) == 1  # flight 0 has a re-bank
    assert all(abs(t.heading_change_deg) >= 135 for t in p.turns if t.rebank)
    assert sum(s != 90.0 for s in sizes[:-1]) <= st.odd_turns_per_flight + 1  # the re-bank turn may be widened
    assert all(st.bank_deg[0] <= t.peak_bank_deg <= st.bank_deg[1] for t in p.turns)
    assert all(st.airspeed_kt[0] <= t.airspeed_kt <= st.airspeed_kt[1] for t in p.turns)
    assert all(st.roll_rate_deg_s[0] <= t.roll_in_rate_deg_s <= st.roll_rate_deg_s[1] for t in p.turns)
    assert {math.copysign(1, t.heading_change_deg) for t in p.turns} <= {-1.0, 1.0}
    assert sum(t.rebank for t in draw_profile(np.random.default_rng(3), st, flight_index=1).turns) == 0
    assert draw_profile(np.random.default_rng(3), st, 0) == p  # seeded


def test_settings_errors_name_the_field():
    with pytest.raises(ValueError, match="n_flights and turns_per_flight must be >= 1"):
        DemoSettings(n_flights=0)
    with pytest.raises(ValueError, match="odd_turns_per_flight=5 not in 0..turns_per_flight=2"):
        DemoSettings(turns_per_flight=2, odd_turns_per_flight=5)


@pytest.fixture(scope="module")
def small_set(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("demos_a")
    paths = generate_demo_logs(out, seed=7, n_flights=1, turns_per_flight=2, settings=SMALL)
    assert [p.name for p in paths] == ["flight_0.tlog"]
    return paths[0], json.loads((out / MANIFEST_NAME).read_text())


@pytest.mark.slow
def test_regeneration_is_byte_identical(small_set, tmp_path):
    path, _ = small_set
    again = generate_demo_logs(tmp_path, seed=7, n_flights=1, turns_per_flight=2, settings=SMALL)
    assert again[0].read_bytes() == path.read_bytes()
    assert (tmp_path / MANIFEST_NAME).read_bytes() == (path.parent / MANIFEST_NAME).read_bytes()
    other = generate_demo_logs(tmp_path / "s8", seed=8, n_flights=1, turns_per_flight=2, settings=SMALL)
    assert other[0].read_bytes() != path.read_bytes()


@pytest.mark.slow
def test_tlog_readable_by_pymavlink_with_telemetry_rates(small_set):
    from pymavlink import mavutil

    path, manifest = small_set
    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    counts: Counter[str] = Counter()
    stamps, boot_ms = [], []
    while (m := conn.recv_msg()) is not None:
        counts[m.get_type()] += 1
        stamps.append(m._timestamp)
        if m.get_type() == "HEARTBEAT":
            assert m.type == mavutil.mavlink.MAV_TYPE_HELICOPTER
        if m.get_type() == "ATTITUDE":
            boot_ms.append(m.time_boot_ms)
    conn.close()
    assert counts.get("BAD_DATA", 0) == 0
    duration = manifest["flights"][0]["duration_s"]
    assert duration > 40.0
    for name, hz in (("HEARTBEAT", 1), ("ATTITUDE", 25), ("GLOBAL_POSITION_INT", 10), ("VFR_HUD", 5)):
        assert counts[name] / duration == pytest.approx(hz, rel=0.03), (name, counts[name])
    assert set(counts) == {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD"}
    # sim-time stamps from the fixed epoch, never the wall clock
    assert np.all(np.diff(stamps) >= 0)
    assert stamps[0] == pytest.approx(DEFAULT_EPOCH_UNIX_S, abs=0.05)
    assert stamps[-1] - stamps[0] == pytest.approx(duration, abs=0.1)
    assert np.allclose(np.diff(boot_ms), 40)  # ATTITUDE every 40 ms of sim time


@pytest.mark.slow
def test_flown_heading_changes_match_intent_and_sideslip_is_untidy(small_set):
    _, manifest = small_set
    turns = manifest["flights"][0]["turns"]
    full = [t for t in turns if not t["cut"]]
    assert len(full) == 2 and turns[-1]["cut"]
    for t in full:
        assert abs(t["flown_heading_change_deg"] - t["intended_heading_change_deg"]) <= 3.0, t
        assert abs(t["flown_peak_bank_deg"] - t["intended_peak_bank_deg"]) <= 2.5, t
        assert t["beta_rms_roll_in_deg"] > 0.5, t  # heliturn's controller: ~0.1-0.3 deg
        assert 0.5 < t["beta_max_deg"] < 4.0, t
        assert 2.0 * min(t["roll_in_rate_deg_s"], t["roll_out_rate_deg_s"]) * 0.8 < t["upsilon_true_deg_s"], t
    cut = turns[-1]
    assert 0.2 * 90 < abs(cut["flown_heading_change_deg"]) < 0.8 * 90


@pytest.mark.slow
def test_pilot_is_less_tidy_than_heliturn_controller(small_set):
    """Same speed and heading change: the pilot's roll-in sideslip is several times the controller's."""
    from harness.sim.truth_feedback import fly_on_truth
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope

    _, manifest = small_set
    turn = manifest["flights"][0]["turns"][0]
    plan = TurnPlanner(load_envelope("ah1s"), 60).plan(
        TurnRequest(airspeed_kt=70.0, heading_change_deg=90.0), Weights.from_log10_ratio(1.0)).trajectory
    s = fly_on_truth(plan, lead_in_s=2.0, lead_out_s=2.0).truth
    m = (s["tau_s"] >= 0) & (s["tau_s"] <= 6.0)
    beta_ctrl = float(np.sqrt(np.mean(s["beta_deg"][m] ** 2)))
    assert beta_ctrl < 0.4
    assert turn["beta_rms_roll_in_deg"] > 2.0 * beta_ctrl, (turn["beta_rms_roll_in_deg"], beta_ctrl)


def test_shipped_demos_match_manifest_and_extract():
    from tuning.extract import extract_turns
    from tuning.logs.tlog import read_tlog

    manifest = json.loads((SHIPPED / MANIFEST_NAME).read_text())
    assert manifest["seed"] == 7 and len(manifest["flights"]) == 3
    total = sum(f["bytes"] for f in manifest["flights"])
    assert total < 3_000_000
    kept90 = 0
    reasons: Counter[str] = Counter()
    rebank_turns = []
    for f in manifest["flights"]:
        path = SHIPPED / f["file"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == f["sha256"], f["file"]
        rep = extract_turns(read_tlog(str(path)), 90.0, 15.0)
        kept90 += len(rep.kept)
        for c in rep.rejected:
            reasons[c.reason.split(":")[0].split(" (")[0]] += 1
        rebank_turns += [c for c in rep.candidates if abs(abs(c.heading_change_deg) - 135) < 10]
    assert 10 <= kept90 <= 16
    assert reasons["turn cut by the end of the log"] == 3
    # the re-bank turns (bank eased to ~35 % of the peak mid-turn, never back near level) are one turn each,
    # ~135 deg: rejected at 90 +- 15 for their size, not split into two turns or called two peaks
    assert len(rebank_turns) >= 2
    assert all(c.category == "heading_change" for c in rebank_turns), [c.reason for c in rebank_turns]

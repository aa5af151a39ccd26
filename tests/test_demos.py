"""Demonstration-set files and the self-generated sets of section 3.5."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from planner import TurnPlanner, TurnRequest, Trajectory, Weights, load_envelope
from tuning.demos import (
    TABLE1_LEARNED,
    TABLE1_SETS,
    DemoSet,
    generate_self_set,
    heliturn_version,
    source_entry,
)

REQ = TurnRequest(airspeed_kt=70, heading_change_deg=90)


@pytest.fixture(scope="module")
def planner():
    return TurnPlanner(load_envelope("ah1s"), 60)


@pytest.fixture(scope="module")
def set2(planner):
    return generate_self_set(TABLE1_SETS["set2"], REQ, planner, name="set2")


def test_table1_weights_are_the_papers():
    assert [len(v) for v in TABLE1_SETS.values()] == [10, 10, 10]
    assert TABLE1_SETS["set1"][0] == Weights(0.0886, 999.9114)
    assert TABLE1_SETS["set2"][9] == Weights(10.3274, 989.6725)
    assert TABLE1_SETS["set3"][7] == Weights(999.9741, 0.0258)
    assert TABLE1_LEARNED["set3"] == Weights(929.7884, 70.2116)
    for ws in TABLE1_SETS.values():  # every pair sums to ~1000, as in the paper
        assert all(abs(w.w_t + w.w_s - 1000) < 1e-3 for w in ws)


def test_generate_from_table_records_weights(set2):
    assert len(set2) == 10 and set2.kind == "self-generated"
    for i, d in enumerate(set2.demonstrations):
        assert d.meta["w_t"] == TABLE1_SETS["set2"][i].w_t and d.meta["w_s"] == TABLE1_SETS["set2"][i].w_s
        assert math.degrees(d.delta_psi) == pytest.approx(90, abs=1e-6)
        assert "saturation" in d.meta and "bank_at_limit" in d.meta
    # set 2's ratios differ by ~7 %: the upsilons are close but not equal
    u = set2.upsilons()
    assert 0 < set2.std_upsilon < 0.1 * set2.mean_upsilon
    assert set2.mean_upsilon == pytest.approx(float(np.mean(u)))


def test_set3_reports_the_bank_limit(planner):
    s3 = generate_self_set(TABLE1_SETS["set3"][:2], REQ, planner, name="set3")
    assert all(d.meta["bank_at_limit"] for d in s3.demonstrations)


def test_generate_around_centre_is_reproducible(planner):
    a = generate_self_set(Weights(10.5, 989.5), REQ, planner, spread=0.03, count=4, seed=11)
    b = generate_self_set(Weights(10.5, 989.5), REQ, planner, spread=0.03, count=4, seed=11)
    c = generate_self_set(Weights(10.5, 989.5), REQ, planner, spread=0.03, count=4, seed=12)
    assert a.content_hash() == b.content_hash() != c.content_hash()
    assert [d.meta["w_t"] for d in a.demonstrations] == [d.meta["w_t"] for d in b.demonstrations]
    assert a.seed == 11
    lr = np.array([d.meta["log10_ratio"] for d in a.demonstrations])
    assert np.all(np.abs(lr - math.log10(10.5 / 989.5)) < 0.2)
    with pytest.raises(ValueError, match="seed is required"):
        generate_self_set(Weights(10.5, 989.5), REQ, planner, count=2)


def test_save_load_roundtrip_and_hash(tmp_path, set2):
    log = tmp_path / "flight.tlog"
    log.write_bytes(b"abc")
    ds = DemoSet(set2.demonstrations[:3], sources=(source_entry(log),), extraction={"heading_change_deg": 90},
                 postprocess={"degree": 11}, seed=None)
    assert ds.sources[0]["sha256"] == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    p = ds.save(tmp_path / "set.json")
    raw = json.loads(p.read_text())
    assert raw["format"] == "heliturn-demoset" and raw["version"] == 1
    back = DemoSet.load(p)
    assert back.content_hash() == ds.content_hash() == raw["content_sha256"]
    for a, b in zip(ds.demonstrations, back.demonstrations):
        assert np.array_equal(a.phi_dot, b.phi_dot) and a.meta == b.meta
    assert back.mean_upsilon == ds.mean_upsilon
    assert back.sources == ds.sources and back.created_utc == ds.created_utc
    # the hash ignores provenance and time, depends on the turns
    later = DemoSet(ds.demonstrations, created_utc="2030-01-01T00:00:00+00:00", notes=("x",))
    assert later.content_hash() == ds.content_hash()
    assert DemoSet(ds.demonstrations[:2]).content_hash() != ds.content_hash()
    assert heliturn_version() == raw["heliturn_version"]


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.update(format="other"), "field format"),
    (lambda d: d.update(version=2), "field version"),
    (lambda d: d["demonstrations"][0].pop("phi_dot"), r"demonstrations\[0\].phi_dot"),
    (lambda d: d["demonstrations"][1].update(v=["a"]), r"demonstrations\[1\].v"),
    (lambda d: d.update(seed="x"), "field seed"),
    (lambda d: d["demonstrations"][0]["phi"].__setitem__(3, 0.5), "content_sha256"),
])
def test_bad_files_name_file_and_field(tmp_path, set2, mutate, match):
    p = DemoSet(set2.demonstrations[:2]).save(tmp_path / "s.json")
    d = json.loads(p.read_text())
    mutate(d)
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=f"s.json: .*{match}"):
        DemoSet.load(p)


def test_not_json_and_bad_members(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{nope")
    with pytest.raises(ValueError, match="bad.json: not JSON"):
        DemoSet.load(p)
    with pytest.raises(ValueError, match="kind must be"):
        DemoSet((), kind="other")
    with pytest.raises(ValueError, match=r"demonstrations\[0\] is a list"):
        DemoSet(([1, 2],))


def test_flight_set_from_postprocessed_turns(tmp_path):
    from tuning.postprocess import postprocess
    t = np.linspace(0, 30, 301)
    phi = np.radians(25) * np.sin(np.pi * np.clip((t - 5) / 20, 0, 1)) ** 2
    v = np.full_like(t, 36.0)
    psi = np.concatenate([[0], np.cumsum(9.80665 * np.tan(phi[:-1]) / v[:-1] * 0.1)])
    z = np.zeros_like(t)
    demo = Trajectory(t, z, z, z, psi, phi, np.gradient(phi, t), v, meta={"id": "a"})
    kept, report = postprocess([demo])
    ds = DemoSet(tuple(kept), postprocess=report.to_dict())
    back = DemoSet.load(ds.save(tmp_path / "f.json"))
    # analytic: phi = A sin^2(pi s), max rate A pi / 20 -> upsilon 2 A pi / 20
    assert back.mean_upsilon == pytest.approx(2 * math.radians(25) * math.pi / 20, rel=0.02)
    assert back.postprocess["steps"]["a"][0]["step"] == "align_space"

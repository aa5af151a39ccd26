"""`heliturn extract` and `heliturn tune` end to end on logs the tests write, and their error paths."""

from __future__ import annotations

import json
import math

import pytest

from tests.clihelp import run_cli as _run
from tests import logfactory as lf


@pytest.fixture(scope="module")
def tlog(tmp_path_factory):
    return lf.write_tlog(tmp_path_factory.mktemp("logs") / "flight.tlog", lf.synthetic_flight())


def test_extract_json_and_file(tlog, tmp_path, capsys):
    out = tmp_path / "demos.json"
    rc, so, se = _run(["extract", str(tlog), "-o", str(out), "--json"], capsys)
    assert rc == 0, se
    data = json.loads(so)
    assert data["turns_found"] >= 1 and data["turns_kept"] == 1
    turn = next(t for t in data["turns"] if t["kept"])
    for key in ("heading_change_deg", "peak_bank_deg", "upsilon_deg_s", "kept", "reason"):
        assert key in turn
    assert turn["heading_change_deg"] == pytest.approx(90.0, abs=1.0)
    assert turn["peak_bank_deg"] == pytest.approx(lf.Flight.bank_peak_deg, abs=0.5)
    saved = json.loads(out.read_text())
    assert saved["format"] == "heliturn-demoset" and len(saved["demonstrations"]) == 1
    assert saved["sources"][0]["sha256"]


def test_extract_human_table(tlog, tmp_path, capsys):
    rc, so, _ = _run(["extract", str(tlog), "-o", str(tmp_path / "d.json")], capsys)
    assert rc == 0
    assert "1 of" in so and "turns kept" in so


def test_tune_planned_writes_weights(tlog, tmp_path, capsys):
    demos = tmp_path / "demos.json"
    assert _run(["extract", str(tlog), "-o", str(demos)], capsys)[0] == 0
    w = tmp_path / "weights.toml"
    rc, so, se = _run(["tune", str(demos), "-o", str(w), "--json"], capsys)
    assert rc == 0, se
    out = json.loads(so)
    for key in ("learned_wt", "learned_ws", "converged", "identifiable", "planner_solves", "upsilon_target_deg_s",
                "upsilon_learned_deg_s"):
        assert key in out
    assert out["converged"] and out["identifiable"]
    assert out["upsilon_learned_deg_s"] == pytest.approx(out["upsilon_target_deg_s"], rel=1e-6)
    text = w.read_text()
    assert "demo_set_hash" in text and "[provenance]" in text and "[criterion]" in text
    assert "train_error_pct" not in text  # one demonstration: no cross-validation possible
    # Algorithm 1 lands on the same ratio
    w2 = tmp_path / "w2.toml"
    rc, so2, _ = _run(["tune", str(demos), "--method", "algorithm1", "-o", str(w2), "--json"], capsys)
    assert rc == 0
    a1 = json.loads(so2)
    assert math.log10(a1["learned_wt"] / a1["learned_ws"]) == pytest.approx(
        math.log10(out["learned_wt"] / out["learned_ws"]), abs=1e-3)


@pytest.mark.parametrize("kind", ["empty", "corrupt", "wrong_format", "truncated", "missing"])
def test_bad_logs_one_line_exit_2(kind, tlog, tmp_path, capsys):
    p = tmp_path / "bad.tlog"
    if kind == "empty":
        p.write_bytes(b"")
    elif kind == "corrupt":
        p.write_bytes(bytes(range(256)) * 40)
    elif kind == "wrong_format":
        p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 500)
    elif kind == "truncated":
        p.write_bytes(tlog.read_bytes()[:300])
    else:
        p = tmp_path / "nope.tlog"
    rc, so, se = _run(["extract", str(p), "-o", str(tmp_path / "d.json")], capsys)
    assert rc == 2
    lines = se.strip().splitlines()
    assert len(lines) == 1, se
    assert str(p.name) in lines[0]
    assert "Traceback" not in se


def test_log_without_usable_turns(tmp_path, capsys):
    flight = lf.synthetic_flight()
    p = lf.write_tlog(tmp_path / "f.tlog", flight)
    rc, _, se = _run(["extract", str(p), "--heading-change-deg", "180", "--tolerance-deg", "5",
                      "-o", str(tmp_path / "d.json")], capsys)
    # a readable log without a usable turn is a result, exit 1 (issue 11), with the reasons counted
    assert rc == 1
    assert "0 of 1 candidate turns kept near 180 +- 5 deg" in se and len(se.strip().splitlines()) == 1
    assert "1 heading change outside the tolerance" in se and not (tmp_path / "d.json").exists()


def test_nan_fields_named(tmp_path, capsys):
    import numpy as np

    flight = lf.synthetic_flight()
    flight.phi[:] = np.nan
    p = lf.write_heliturn(tmp_path / "nan.csv", flight)
    rc, _, se = _run(["extract", str(p), "-o", str(tmp_path / "d.json")], capsys)
    assert rc == 2 and "nan.csv" in se and len(se.strip().splitlines()) == 1


def test_tune_bad_demos_file(tmp_path, capsys):
    p = tmp_path / "demos.json"
    p.write_text("{\"format\": \"something-else\"}")
    rc, _, se = _run(["tune", str(p), "-o", str(tmp_path / "w.toml")], capsys)
    assert rc == 2 and "demos.json" in se and len(se.strip().splitlines()) == 1


def _self_set(path, dh, lr, seed):
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope
    from tuning.demos import generate_self_set

    ds = generate_self_set(Weights.from_log10_ratio(lr), TurnRequest(70.0, dh), TurnPlanner(load_envelope(), 100),
                           spread=0.05, count=4, seed=seed)
    return ds.save(path)


def test_tune_piecewise_per_heading_class(tmp_path, capsys):
    a = _self_set(tmp_path / "d45.json", 45.0, 0.5, 1)
    b = _self_set(tmp_path / "d90.json", 90.0, 1.5, 2)
    w = tmp_path / "w.toml"
    rc, so, se = _run(["tune", str(a), str(b), "--piecewise", "-o", str(w), "--json"], capsys)
    assert rc == 0, se
    out = json.loads(so)
    assert set(out["piecewise"]) == {"45", "90"}
    assert out["piecewise"]["45"]["log10_ratio"] == pytest.approx(0.5, abs=0.1)
    assert out["piecewise"]["90"]["log10_ratio"] == pytest.approx(1.5, abs=0.1)
    from tuning.weights_file import load_weights

    assert load_weights(w, heading_change_deg=-50).log10_ratio == pytest.approx(
        out["piecewise"]["45"]["log10_ratio"], abs=1e-9)


@pytest.mark.slow
def test_tune_flown_from_cli(tmp_path, capsys):
    from scenarios import shipped_dir

    d = _self_set(tmp_path / "d.json", 90.0, 1.0, 3)
    w = tmp_path / "w.toml"
    rc, so, se = _run(["tune", str(d), "--source", "flown", "--seeds", "1", "--scenario",
                       str(shipped_dir() / "validation" / "val_right90_70kt_calm.toml"), "-o", str(w)], capsys)
    assert rc == 0, se + so
    assert "flown" in so and "iteration 0" in so
    assert 'source = "flown"' in w.read_text()

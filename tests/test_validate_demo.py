"""Weights validation go / no-go, the flown tuner, and the main job in reduced mode."""

from __future__ import annotations

import math

import pytest

from harness.cli import main
from harness.recording import verify_rrd
from planner import TurnPlanner, TurnRequest, Weights, load_envelope
from scenarios import shipped_dir
from tuning.demos import generate_self_set
from tuning.weights_file import write_weights

pytestmark = pytest.mark.slow

VAL = str(shipped_dir() / "validation" / "val_right90_70kt_calm.toml")
TRUE = Weights.from_log10_ratio(1.0)


@pytest.fixture(scope="module")
def demos_file(tmp_path_factory):
    planner = TurnPlanner(load_envelope(), 100)
    ds = generate_self_set(TRUE, TurnRequest(70.0, 90.0), planner, spread=0.15, count=8, seed=11)
    return ds.save(tmp_path_factory.mktemp("demos") / "demos.json")


def _validate(tmp_path, weights, demos, capsys, *extra):
    wf = write_weights(tmp_path / "w.toml", weights)
    try:
        rc = main(["validate", str(wf), "--demos", str(demos), "--suite", VAL, "--report", str(tmp_path / "rep"),
                   "--workers", "2", "--quiet", *extra])
    except SystemExit as exc:
        rc = exc.code
    return rc, capsys.readouterr().out


def test_validate_go_for_the_generating_weights(tmp_path, demos_file, capsys):
    import json

    import xmlschema

    junit, js = tmp_path / "v.xml", tmp_path / "v.json"
    rc, out = _validate(tmp_path, TRUE, demos_file, capsys, "--monte-carlo", "2", "--junit", str(junit),
                        "--json", str(js))
    assert rc == 0, out
    assert out.startswith("GO: 2 runs, 2 passed (2 dispersed runs per scenario)")
    md = (tmp_path / "rep" / "report.md").read_text()
    assert md.startswith("# Weights validation: GO") and "val_right90_70kt_calm#1" in md
    doc = json.loads(js.read_text())
    assert doc["verdict"] == "GO" and doc["monte_carlo_per_scenario"] == 2
    assert len(doc["seeds"]["val_right90_70kt_calm"]) == 2
    assert all(c["margin"] > 0 for r in doc["runs"] for c in r["checks"] if c["margin"] is not None)
    from pathlib import Path

    xmlschema.XMLSchema(str(Path(__file__).parent / "data" / "junit10_structure.xsd")).validate(str(junit))
    assert (tmp_path / "rep" / "margins.png").stat().st_size > 20000
    assert (tmp_path / "rep" / "upsilon_distribution.png").stat().st_size > 5000
    assert (tmp_path / "rep" / "profiles.png").stat().st_size > 5000
    rrds = list((tmp_path / "rep" / "runs").glob("*.rrd"))
    assert rrds and verify_rrd(rrds[0])[0]


def test_validate_no_go_when_flown_turns_disagree(tmp_path, demos_file, capsys):
    rc, out = _validate(tmp_path, Weights.from_log10_ratio(2.5), demos_file, capsys, "--monte-carlo", "1")
    assert rc == 1
    assert out.startswith("NO-GO")
    assert "upsilon" in out


def test_validate_says_when_flight_cannot_resolve_the_criterion(tmp_path, capsys):
    """Demonstrations gentler than the calm-air flight floor (issue 14, section 4): neither met nor
    failed on the closed loop's own roll activity, and no GO rests on it."""
    gentle = Weights.from_log10_ratio(-3.0)  # planned upsilon ~0.37 deg/s, floor 0.80 in calm air
    planner = TurnPlanner(load_envelope(), 100)
    ds = generate_self_set(gentle, TurnRequest(70.0, 90.0), planner, spread=0.05, count=4, seed=3)
    demos = ds.save(tmp_path / "gentle.json")
    rc, out = _validate(tmp_path, gentle, demos, capsys, "--monte-carlo", "1")
    assert rc == 1 and out.startswith("NO-GO"), out
    assert "cannot be resolved in flight" in out and "below the flight floor of ah1s in calm air" in out
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "not judged:" in md and "cannot be resolved in flight" in md


def test_validate_monte_carlo_0_is_a_nominal_check_never_a_go(tmp_path, demos_file, capsys):
    rc, out = _validate(tmp_path, TRUE, demos_file, capsys, "--monte-carlo", "0")
    assert rc == 1, out  # the exit code is 0 for a GO only
    assert out.startswith("NOMINAL CHECK PASSED: 1 runs, 1 passed (a nominal check, not a GO")
    assert (tmp_path / "rep" / "report.md").read_text().startswith(
        "# Weights validation: NOMINAL CHECK PASSED (not a GO")


def test_flown_tuner_converges_and_beats_planned_tuning():
    """In a brisk turn (upsilon 25 deg/s, 40 deg of bank at 90 kt) the flown roll-rate spread exceeds the
    planned one by ~9 % (the controller's roll response), well above the ~2 % seed-to-seed spread: tuning on
    planned turns misses what is flown; tuning on flown turns matches it."""
    from harness.flown import FlownSource
    from harness.sim.flight import FlightConfig, run_flight
    from tuning.tuners import PlannerSource, bracket

    req = TurnRequest(90.0, 90.0)
    target_deg = 25.0  # the pilot's upsilon
    target = math.radians(target_deg)
    planner = TurnPlanner(load_envelope(), 100)
    planned = bracket(target, PlannerSource(planner, req))
    with FlownSource(req, FlightConfig(), seeds=2, workers=2) as src:
        flown = bracket(target, src, initial=planned.weights, rtol=5e-3)
    assert flown.converged and flown.identifiable, flown.message
    assert flown.history and all(h["upsilon_flown_deg_s"] is not None for h in flown.history)
    # fly both answers on a seed the tuner never saw
    def fly(w):
        r = run_flight(FlightConfig(airspeed_kt=90.0, heading_change_deg=90.0, weights=w, seed=99))
        return r.metrics["upsilon_flown_deg_s"]

    err_planned = abs(fly(planned.weights) - target_deg)
    err_flown = abs(fly(flown.weights) - target_deg)
    assert err_planned > 0.05 * target_deg
    assert err_flown < 0.5 * err_planned
    assert err_flown < 0.04 * target_deg


def test_demo_reduced_mode_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--quick", "--workers", "1"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert (out / "weights.toml").exists() and "[provenance]" in (out / "weights.toml").read_text()
    assert (out / "report" / "report.md").exists()
    assert (out / "demos.json").exists()
    ok, msg = verify_rrd(out / "heliturn.rrd")
    assert ok, msg
    runs = list((out / "report" / "runs").glob("*.rrd"))
    assert runs
    for r in runs:
        assert verify_rrd(r)[0]
    assert "rerun" in text and str(out / "weights.toml") in text
    # heliturn.rrd opens on demonstrations, both tuning histories and a tab per validation run, all with data
    from tests.rrdhelp import assert_layout_shows_data, screenshot, tab_names

    _, timeline = assert_layout_shows_data(out / "heliturn.rrd")
    assert timeline == "demo_time"
    tabs = tab_names(out / "heliturn.rrd")
    assert {"demonstrations", "I raw", "II smoothed", "III time-aligned", "tuning/planned [timeline iteration]",
            "tuning/flown [timeline iteration]"} <= tabs
    assert {f"{r.stem} [timeline sim_time]" for r in runs} <= tabs
    # the real viewer: an all-empty layout scores ~0.0003
    assert screenshot(out / "heliturn.rrd", tmp_path / "demo.png") > 0.002


def test_validate_monte_carlo_samples(tmp_path, demos_file, capsys):
    wf = write_weights(tmp_path / "w.toml", TRUE)
    rc = main(["validate", str(wf), "--demos", str(demos_file), "--suite", VAL, "--monte-carlo", "2",
               "--report", str(tmp_path / "rep"), "--workers", "2", "--quiet"])
    out = capsys.readouterr().out
    assert rc in (0, 1), out
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "val_right90_70kt_calm#0" in md and "val_right90_70kt_calm#1" in md
    assert "2 runs" in out

"""Every numeric input has one bound, the same in the CLI and the scenario schema (issue 15, classes 4 and 5)."""

from __future__ import annotations

import math

import pytest

from harness.ci.scenario import ScenarioError, parse_scenario
from harness.sim.limits import BOUNDS, MAX_RUNS
from tests.clihelp import run_cli

FLY = ["fly", "--heading-change-deg", "90", "--airspeed-kt", "70"]

# the cases of the issue: each one exhausted the machine, hung, gave a traceback or was accepted silently
CASES = [
    (["tune", "d.json", "-o", "w.toml", "--source", "flown", "--seeds", "1000000000"], "--seeds"),
    (["validate", "w.toml", "--monte-carlo", "100000000"], "--monte-carlo"),
    (["validate", "w.toml", "--monte-carlo", "-1"], "--monte-carlo"),
    ([*FLY, "--control-hz", "1e9"], "--control-hz"),
    ([*FLY, "--control-hz", "0"], "--control-hz"),
    ([*FLY, "--altitude-ft", "1e6"], "--altitude-ft"),
    ([*FLY, "--link-latency-ms", "nan"], "--link-latency-ms"),
    ([*FLY, "--watchdog-s", "nan"], "--watchdog-s"),
    ([*FLY, "--seed", "-1"], "--seed"),
    ([*FLY, "--seed", "nan"], "--seed"),
    (["extract", "x.tlog", "-o", "d.json", "--heading-change-deg", "nan"], "--heading-change-deg"),
    (["regress", "--workers", "0"], "--workers"),
    (["make-demos", "--out", "d", "--flights", "1000000"], "--flights"),
]


@pytest.mark.parametrize("argv, flag", CASES, ids=[" ".join(c[0][-2:]) for c in CASES])
def test_out_of_bound_flags_are_one_line_naming_the_flag(argv, flag, capsys):
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and flag in err and "expected" in err


def _scenario(**over) -> dict:
    doc = {"name": "s", "description": "d", "seed": 1, "initial": {"airspeed_kt": 70.0, "altitude_ft": 1000.0},
           "turn": {"heading_change_deg": 90.0}}
    for key, value in over.items():
        table, _, k = key.rpartition(".")
        (doc.setdefault(table, {}) if table else doc)[k] = value
    return doc


# scenario key -> BOUNDS key
SCHEMA_KEYS = {"control_hz": "control_hz", "initial.airspeed_kt": "airspeed_kt", "initial.altitude_ft": "altitude_ft",
               "initial.heading_deg": "heading_deg", "turn.heading_change_deg": "heading_change_deg",
               "environment.wind_kt": "wind_kt", "environment.wind_from_deg": "wind_from_deg",
               "link.loss_pct": "loss_pct", "link.latency_ms": "latency_ms", "link.jitter_ms": "jitter_ms",
               "monte_carlo.count": "monte_carlo_count", "seed": "seed"}


@pytest.mark.parametrize("key", list(SCHEMA_KEYS))
def test_the_schema_uses_the_same_bounds_as_the_cli(key, tmp_path):
    b = BOUNDS[SCHEMA_KEYS[key]]
    lo, hi = (int(b.lo), int(b.hi)) if b.integer else (b.lo, b.hi)
    inside = [v for v in (lo, hi) if b.holds(v)]
    outside = [v for v in (lo - 1, hi + 1) if not b.holds(v)]
    if b.lo_open:
        outside.append(lo)
    if b.hi_open:
        outside.append(hi)
    for v in inside:
        if key == "turn.heading_change_deg" and v == 0:
            continue
        parse_scenario(tmp_path / "s.toml", _scenario(**{key: v}))
    for v in outside:
        with pytest.raises(ScenarioError, match=key.replace(".", r"\.") + ": expected " + b.describe()[:10]):
            parse_scenario(tmp_path / "s.toml", _scenario(**{key: v}))


def test_a_monte_carlo_count_of_a_million_is_refused_with_the_bound(tmp_path):
    with pytest.raises(ScenarioError, match=rf"monte_carlo\.count: expected an integer in \[1, {MAX_RUNS}\]"):
        parse_scenario(tmp_path / "s.toml", _scenario(**{"monte_carlo.count": 1_000_000}))


def test_every_bound_is_finite_and_stated_in_words():
    for key, b in BOUNDS.items():
        assert math.isfinite(b.lo) and math.isfinite(b.hi) and b.lo < b.hi, key
        assert b.describe().startswith(("a number in", "an integer in")), key


def test_a_missing_baseline_is_an_error_unless_it_is_being_made(tmp_path, capsys):
    rc, out, err = run_cli(["regress", "--baseline", str(tmp_path / "none.json")], capsys)
    assert rc == 2 and "none.json" in err and "--update-baseline" in err and err.count("\n") == 1


def _weights_for(tmp_path, aircraft: str):
    path = tmp_path / "w.toml"
    path.write_text(f'[weights]\nwt = 10.0\nws = 1.0\n\n[provenance]\naircraft = "{aircraft}"\n')
    return path


def test_weights_for_another_aircraft_are_refused_in_one_line(tmp_path, capsys):
    """validate and fly --weights read the aircraft in the weights' provenance (no GO for another aircraft)."""
    w = _weights_for(tmp_path, "bo105")
    rc, out, err = run_cli(["validate", str(w), "--report", str(tmp_path / "r")], capsys)
    assert rc == 2 and "bo105" in err and "--allow-aircraft-mismatch" in err and err.count("\n") == 1
    rc, out, err = run_cli([*FLY, "--weights", str(w)], capsys)
    assert rc == 2 and "bo105" in err and "'ah1s'" in err and err.count("\n") == 1


def test_weights_for_the_same_aircraft_or_a_profile_path_are_taken(tmp_path):
    from tuning.weights_file import check_aircraft

    check_aircraft(_weights_for(tmp_path, "ah1s"), "ah1s")
    check_aircraft(_weights_for(tmp_path, "aircraft/ah1s.toml"), "ah1s")


_BASE_TOML = ('name = "s"\ndescription = "d"\nseed = 1\n{top}\n[initial]\nairspeed_kt = {kt}\naltitude_ft = 1000.0\n'
              '[turn]\nheading_change_deg = 90.0\n{weights}{extra}')


@pytest.mark.parametrize("what, top, kt, weights, extra, named", [
    ("a missing aircraft", 'aircraft = "nosuch"', 70.0, "[weights]\nwt = 10.0\nws = 1.0\n", "", "nosuch"),
    ("an unknown sensor key", "", 70.0, "[weights]\nwt = 10.0\nws = 1.0\n", "[sensors]\nradar_sigma_m = 1.0\n",
     "radar_sigma_m"),
    ("airspeed outside the envelope", "", 200.0, "[weights]\nwt = 10.0\nws = 1.0\n", "", "airspeed"),
    ("GPS rate above the control rate", "control_hz = 20.0", 70.0, "[weights]\nwt = 10.0\nws = 1.0\n",
     "[sensors]\ngps_rate_hz = 40.0\n", "gps_rate_hz"),
    ("a sigma of 1e300", "", 70.0, "[weights]\nwt = 10.0\nws = 1.0\n", "[sensors]\ngps_pos_sigma_m = 1e300\n",
     "gps_pos_sigma_m"),
    ("no weights", "", 70.0, "", "", "weights"),
])
def test_input_errors_are_exit_2_at_load_not_failed_runs(what, top, kt, weights, extra, named, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(_BASE_TOML.format(top=top, kt=kt, weights=weights, extra=extra))
    rc, out, err = run_cli(["regress", str(path), "--quiet"], capsys)
    assert rc == 2, (what, out, err)
    assert err.count("\n") == 1 and "bad.toml" in err and named in err, (what, err)


def test_a_record_dir_that_is_a_file_is_exit_2(tmp_path, capsys):
    f = tmp_path / "runs"
    f.write_text("")
    from scenarios import shipped_dir

    one = sorted(shipped_dir().glob("*.toml"))[0]
    rc, out, err = run_cli(["regress", str(one), "--record-dir", str(f), "--quiet"], capsys)
    assert rc == 2 and "--record-dir" in err and err.count("\n") == 1


def test_failure_messages_are_printed_as_text_not_markup():
    import io

    from rich.console import Console

    from harness.ci.reporting import Outcome, print_table

    buf = io.StringIO()
    o = Outcome(name="[bold]x[/bold]", scenario="x.toml", seed=1, failures=["give [weights] or use heliturn validate"])
    print_table([o], console=Console(file=buf, width=300))
    assert "give [weights] or use" in buf.getvalue() and "[bold]x[/bold]" in buf.getvalue()


def test_a_one_demonstration_set_is_warned_about(tmp_path, capsys):
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope
    from tuning.demos import generate_self_set

    planner = TurnPlanner(load_envelope("ah1s"), 40)
    ds = generate_self_set([Weights.from_log10_ratio(1.0)], TurnRequest(70, 90), planner, name="one")
    demos = ds.save(tmp_path / "one.json")
    rc, out, err = run_cli(["tune", str(demos), "-o", str(tmp_path / "w.toml")], capsys)
    assert "warning: one demonstration has no spread" in err

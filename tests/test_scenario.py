"""Scenario schema, validating loader, Monte Carlo samples, shipped suite."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from harness.ci.scenario import ScenarioError, load_scenario, load_suite
from planner import TurnPlanner, Weights, load_envelope
from scenarios import shipped_dir

SHIPPED = sorted(shipped_dir().glob("*.toml"))
VALIDATION = sorted((shipped_dir() / "validation").glob("*.toml"))
FAILING = sorted((shipped_dir() / "failing").glob("*.toml"))

MINIMAL = """\
name = "t1"
description = "test"
seed = 7

[initial]
airspeed_kt = 70.0
altitude_ft = 1000.0
heading_deg = 0.0

[turn]
heading_change_deg = 90.0

[weights]
wt = 843.0
ws = 157.0
"""

MC = """
[monte_carlo]
count = {count}
wind_kt = {{dist = "uniform", low = 0.0, high = 15.0}}
wind_from_deg = {{dist = "uniform", low = 0.0, high = 360.0}}
airspeed_kt = {{dist = "normal", mean = 0.0, sigma = 2.0}}
sensor_noise_scale = {{dist = "uniform", low = 0.8, high = 1.5}}
turbulence_seed = {{dist = "integers"}}
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_shipped_suite_size_and_coverage():
    suite = load_suite(shipped_dir())
    assert len(suite) >= 12
    changes = {(abs(round(s.turn.heading_change_deg / 45)) * 45, s.turn.direction) for s in suite}
    for d in (45, 90, 135, 180):
        assert (d, "right") in changes and (d, "left") in changes, d
    speeds = [s.initial.airspeed_kt for s in suite]
    assert min(speeds) == 60 and max(speeds) == 90
    assert all(s.initial.altitude_ft == 1000 for s in suite)
    assert {s.environment.turbulence for s in suite} >= {"none", "light", "moderate"}
    assert any(s.environment.wind_kt > 0 and s.environment.turbulence == "none" for s in suite)
    assert any(s.sensors for s in suite)
    assert any(s.link.loss_pct > 0 and s.link.latency_ms >= 10 for s in suite)
    assert any(s.monte_carlo is not None for s in suite)
    assert all(s.weights is not None and s.weights.file is None for s in suite)
    assert 2 <= len(load_suite(shipped_dir(), tag="quick")) <= 4


@pytest.mark.parametrize("path", SHIPPED + VALIDATION + FAILING, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_shipped_scenario_loads(path):
    sc = load_scenario(path)
    assert sc.path == path.resolve()
    assert sc.name == path.stem
    json.dumps(sc.to_dict())
    for sample in sc.samples():
        json.dumps(sample.to_dict())


def test_shipped_planned_bank_is_20_to_30_deg():
    planner = TurnPlanner(load_envelope("ah1s"), 100)
    for sc in load_suite([shipped_dir(), shipped_dir() / "failing"]):
        bank = planner.plan(sc.turn_request(), sc.planner_weights()).trajectory.metrics()["max_bank_deg"]
        assert 20 <= bank <= 30, (sc.name, bank)


def test_validation_suite_has_no_weights_and_accepts_override():
    suite = load_suite(shipped_dir() / "validation")
    assert 3 <= len(suite) <= 4
    for sc in suite:
        assert sc.weights is None
        with pytest.raises(ScenarioError, match=re.escape(sc.path.name) + r".*weights: expected a \[weights\]"):
            sc.planner_weights()
        assert sc.with_weights(Weights(900, 100)).planner_weights() == Weights(900, 100)
        assert sc.expect.upsilon_epsilon_sigmas is not None


def test_minimal_defaults(tmp_path):
    sc = load_scenario(write(tmp_path, MINIMAL))
    assert sc.aircraft == "ah1s" and sc.control_hz == 50.0 and sc.tags == ()
    assert sc.environment.turbulence == "none" and sc.environment.wind_kt == 0.0
    assert sc.link.loss_pct == 0.0 and sc.monte_carlo is None
    assert sc.expect.exit_status == "completed" and sc.expect.sideslip_max_deg is None
    [nominal] = sc.samples()
    assert nominal.name == "t1" and nominal.index is None and nominal.seed == 7
    assert nominal.turn_request().heading_change_deg == 90.0 and nominal.weights == Weights(843, 157)


@pytest.mark.parametrize(
    "old,new,match",
    [
        # unknown keys
        ('seed = 7', 'seed = 7\ncolour = "red"', r"s\.toml: colour: unknown key"),
        ('heading_deg = 0.0', 'heading_deg = 0.0\nspeed_kt = 3', r"s\.toml: initial\.speed_kt: unknown key"),
        # wrong types
        ('seed = 7', 'seed = "7"', r"s\.toml: seed: expected an integer"),
        ('airspeed_kt = 70.0', 'airspeed_kt = "fast"', r"s\.toml: initial\.airspeed_kt: expected a number"),
        ('airspeed_kt = 70.0', 'airspeed_kt = true', r"s\.toml: initial\.airspeed_kt: expected a number"),
        ('seed = 7', 'seed = 7\ntags = "quick"', r"s\.toml: tags: expected a list of strings"),
        ('name = "t1"', 'name = "t1"\nenvironment = 3', r"s\.toml: environment: expected a table, got 3"),
        ('[turn]\nheading_change_deg = 90.0\n', '', r"s\.toml: turn: expected a table \(missing required table\)"),
        # missing fields
        ('seed = 7\n', '', r"s\.toml: seed: expected an integer \(missing required key\)"),
        ('altitude_ft = 1000.0\n', '', r"s\.toml: initial\.altitude_ft: expected a number \(missing"),
        ('ws = 157.0\n', '', r"s\.toml: weights\.ws: expected a number \(missing"),
        # out of range
        ('heading_change_deg = 90.0', 'heading_change_deg = 0.0', r"s\.toml: turn\.heading_change_deg: expected .*other than 0"),
        ('heading_change_deg = 90.0', 'heading_change_deg = -180.0', r"s\.toml: turn\.heading_change_deg: expected a number in \(-180, 180\]"),
        ('heading_deg = 0.0', 'heading_deg = 360.0', r"s\.toml: initial\.heading_deg: expected a number in \[0, 360\)"),
        ('airspeed_kt = 70.0', 'airspeed_kt = -5.0', r"s\.toml: initial\.airspeed_kt: expected a number in \(0, 250\]"),
        ('seed = 7', 'seed = -1', r"s\.toml: seed: expected an integer in \[0,"),
        ('wt = 843.0\nws = 157.0', 'wt = 0.0\nws = 0.0', r"s\.toml: weights\.wt: expected valid weights \(weights w_t and w_s are both 0"),
        ('ws = 157.0', 'ws = -1.0', r"s\.toml: weights\.ws: expected a number in \[0, inf\]"),
        ('name = "t1"', 'name = "bad name!"', r"s\.toml: name: expected a string matching"),
    ],
)
def test_malformed_top_and_core_sections(tmp_path, old, new, match):
    assert old in MINIMAL
    text = MINIMAL.replace(old, new, 1)
    with pytest.raises(ScenarioError, match=match) as info:
        load_scenario(write(tmp_path, text))
    assert "\n" not in str(info.value)
    assert str(tmp_path / "s.toml") in str(info.value)


@pytest.mark.parametrize(
    "section,match",
    [
        ('[environment]\nwind_kt = -3.0', r"environment\.wind_kt: expected a number in \[0, 60\], got -3\.0"),
        ('[environment]\nturbulence = "hurricane"', r"environment\.turbulence: expected one of 'none', 'light'"),
        ('[environment]\ngusts_kt = 3', r"environment\.gusts_kt: unknown key"),
        ('[link]\nloss_pct = 150', r"link\.loss_pct: expected a number in \[0, 99\]"),
        ('[link]\nlatency_ms = "slow"', r"link\.latency_ms: expected a number"),
        ('[sensors]\ngps_pos_sigma_m = -1.0', r"sensors\.gps_pos_sigma_m: expected a number in \[0, 1e\+06\]"),
        ('[sensors]\ngps_pos_sigma_m = "big"', r"sensors\.gps_pos_sigma_m: expected a number"),
        ('[monte_carlo]\nwind_kt = {dist = "uniform", low = 0.0, high = 5.0}', r"monte_carlo\.count: expected an integer \(missing"),
        ('[monte_carlo]\ncount = 0', r"monte_carlo\.count: expected an integer in \[1, 10000\]"),
        ('[monte_carlo]\ncount = 3\nmass_kg = {dist = "uniform", low = 0.0, high = 5.0}', r"monte_carlo\.mass_kg: unknown key"),
        ('[monte_carlo]\ncount = 3\nwind_kt = {dist = "cauchy"}', r"monte_carlo\.wind_kt\.dist: expected one of 'uniform', 'normal'"),
        ('[monte_carlo]\ncount = 3\nwind_kt = {dist = "uniform", low = 5.0, high = 1.0}', r"monte_carlo\.wind_kt\.high: expected a number above low=5"),
        ('[monte_carlo]\ncount = 3\nwind_kt = {dist = "uniform", low = -5.0, high = 1.0}', r"monte_carlo\.wind_kt\.low: expected a number in \[0, 60\]"),
        ('[monte_carlo]\ncount = 3\nairspeed_kt = {dist = "normal", mean = 0.0}', r"monte_carlo\.airspeed_kt\.sigma: expected a number \(missing"),
        ('[monte_carlo]\ncount = 3\nturbulence_seed = {dist = "uniform", low = 0.0, high = 5.0}', r"monte_carlo\.turbulence_seed\.dist: expected one of 'integers'"),
        ('[expect]\nsideslip_max_deg = 0.0', r"expect\.sideslip_max_deg: expected a number in \(0, inf\]"),
        ('[expect]\nsideslip_max = 2.0', r"expect\.sideslip_max: unknown key"),
        ('[expect]\nexit_status = "great"', r"expect\.exit_status: expected one of 'completed'"),
        ('[expect]\ndemos = "nowhere.json"\nupsilon_epsilon_deg_s = 1.0', r"expect\.demos: expected an existing demos file"),
        ('[expect]\nupsilon_epsilon_deg_s = 1.0\nupsilon_epsilon_sigmas = 2.0', r"expect\.upsilon_epsilon_sigmas: expected only one of"),
    ],
)
def test_malformed_optional_sections(tmp_path, section, match):
    with pytest.raises(ScenarioError, match=re.escape(str(tmp_path / "s.toml")) + ": " + match) as info:
        load_scenario(write(tmp_path, MINIMAL + "\n" + section + "\n"))
    assert "\n" not in str(info.value)


def test_known_sensor_keys(tmp_path):
    p = write(tmp_path, MINIMAL + "\n[sensors]\ngps_pos_sigma_m = 5.0\nbaro_sigma_m = 1.0\n")
    assert load_scenario(p, known_sensor_keys={"gps_pos_sigma_m", "baro_sigma_m"}).sensors == {
        "gps_pos_sigma_m": 5.0, "baro_sigma_m": 1.0}
    with pytest.raises(ScenarioError, match=r"s\.toml: sensors\.baro_sigma_m: unknown sensor key \(known: gps_pos_sigma_m\)"):
        load_scenario(p, known_sensor_keys={"gps_pos_sigma_m"})


def test_bad_toml_syntax(tmp_path):
    p = write(tmp_path, MINIMAL + "\n[environment\nwind_kt = 3\n")
    with pytest.raises(ScenarioError, match=re.escape(str(p)) + r": \(TOML syntax\): expected valid TOML") as info:
        load_scenario(p)
    assert "\n" not in str(info.value)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ScenarioError, match=r"nope\.toml.*not found"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match=r"nope: expected a scenario file or directory"):
        load_suite([tmp_path / "nope"])


def test_weights_file(tmp_path):
    sub = tmp_path / "learned"
    sub.mkdir()
    (sub / "w.toml").write_text('[provenance]\ntool = "heliturn"\n\n[weights]\nwt = 600.0\nws = 400.0\ncriterion = "x"\n')
    text = MINIMAL.replace("wt = 843.0\nws = 157.0\n", 'file = "learned/w.toml"\n')
    sc = load_scenario(write(tmp_path, text))
    assert sc.planner_weights() == Weights(600, 400)
    assert sc.weights.file == (sub / "w.toml").resolve()


def test_missing_weights_file(tmp_path):
    text = MINIMAL.replace("wt = 843.0\nws = 157.0\n", 'file = "learned/absent.toml"\n')
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError, match=re.escape(str(p)) + r": weights\.file: expected an existing file, got .*absent\.toml.* \(not found\)"):
        load_scenario(p)


def test_weights_file_malformed_and_both_forms(tmp_path):
    (tmp_path / "w.toml").write_text("[weights]\nwt = 600.0\n")
    p = write(tmp_path, MINIMAL.replace("wt = 843.0\nws = 157.0\n", 'file = "w.toml"\n'))
    with pytest.raises(ScenarioError, match=re.escape(str((tmp_path / "w.toml").resolve())) + r": weights\.ws: expected a number \(missing"):
        load_scenario(p)
    p = write(tmp_path, MINIMAL.replace("ws = 157.0\n", 'ws = 157.0\nfile = "w.toml"\n'))
    with pytest.raises(ScenarioError, match=r"s\.toml: weights\.file: expected either file or inline wt/ws"):
        load_scenario(p)


def test_demos_path_resolved(tmp_path):
    (tmp_path / "d.json").write_text("[5.0, 6.0]")
    sc = load_scenario(write(tmp_path, MINIMAL + '\n[expect]\ndemos = "d.json"\nupsilon_epsilon_deg_s = 1.5\n'))
    assert sc.expect.demos == (tmp_path / "d.json").resolve() and sc.expect.upsilon_epsilon_deg_s == 1.5
    with pytest.raises(ScenarioError, match=r"expect\.upsilon_epsilon_deg_s: expected upsilon_epsilon_deg_s or"):
        load_scenario(write(tmp_path, MINIMAL + '\n[expect]\ndemos = "d.json"\n'))


def test_suite_filter_tag_and_duplicates(tmp_path):
    write(tmp_path, MINIMAL, "a.toml")
    write(tmp_path, MINIMAL.replace('name = "t1"', 'name = "t2"\ntags = ["quick"]'), "b.toml")
    assert [s.name for s in load_suite(tmp_path)] == ["t1", "t2"]
    assert [s.name for s in load_suite(tmp_path, "*2")] == ["t2"]
    assert [s.name for s in load_suite(tmp_path, tag="quick")] == ["t2"]
    assert [s.name for s in load_suite([tmp_path / "a.toml"])] == ["t1"]
    write(tmp_path, MINIMAL, "c.toml")
    with pytest.raises(ScenarioError, match=r"c\.toml: name: expected a name unique in the suite, got 't1' \(also in .*a\.toml\)"):
        load_suite(tmp_path)


# --------------------------------------------------------------------------- Monte Carlo


def test_mc_samples_deterministic_and_independent_of_count(tmp_path):
    sc3 = load_scenario(write(tmp_path, MINIMAL + MC.format(count=3), "a.toml"))
    sc50 = load_scenario(write(tmp_path, MINIMAL + MC.format(count=50), "b.toml"))
    a, b = sc3.samples(), sc50.samples()
    assert [s.name for s in a] == ["t1#0", "t1#1", "t1#2"] and len(b) == 50
    assert [s.to_dict() for s in a] == [s.to_dict() for s in b[:3]]
    assert [s.to_dict() for s in a] == [s.to_dict() for s in sc3.samples()]  # same again
    assert sc50.sample(17) == b[17]  # one sample alone, as a worker would draw it
    seeds = {s.seed for s in b}
    assert len(seeds) == 50 and 7 not in seeds
    wind = [s.environment.wind_kt for s in b]
    assert all(0 <= w <= 15 for w in wind) and len(set(wind)) == 50
    assert all(0 <= s.environment.wind_from_deg < 360 for s in b)
    assert all(0.8 <= s.sensor_noise_scale <= 1.5 for s in b)
    offsets = [s.initial.airspeed_kt - 70.0 for s in b]
    assert abs(sum(offsets) / 50) < 1.0 and 0.8 < (sum(o * o for o in offsets) / 49) ** 0.5 < 3.5
    assert len({s.turbulence_seed for s in b}) == 50
    # a different scenario seed gives different draws
    other = load_scenario(write(tmp_path, MINIMAL.replace("seed = 7", "seed = 8") + MC.format(count=3), "c.toml"))
    assert other.samples()[0].environment.wind_kt != a[0].environment.wind_kt


def test_mc_draw_of_one_quantity_independent_of_others(tmp_path):
    only_wind = MINIMAL + '\n[monte_carlo]\ncount = 4\nwind_kt = {dist = "uniform", low = 0.0, high = 15.0}\n'
    a = load_scenario(write(tmp_path, only_wind, "a.toml")).samples()
    b = load_scenario(write(tmp_path, MINIMAL + MC.format(count=4), "b.toml")).samples()
    assert [s.environment.wind_kt for s in a] == [s.environment.wind_kt for s in b]
    assert [s.seed for s in a] == [s.seed for s in b]
    assert all(s.initial.airspeed_kt == 70.0 and s.sensor_noise_scale == 1.0 for s in a)


def test_mc_sample_index_out_of_range(tmp_path):
    sc = load_scenario(write(tmp_path, MINIMAL + MC.format(count=3)))
    with pytest.raises(ScenarioError, match=r"monte_carlo\.count: expected sample index in \[0, 3\), got 3"):
        sc.sample(3)

"""Hypothesis fuzzing of the scenario and baseline parsers and of the CLI's numeric flags (issue 15,
"How it is checked"): no traceback, no hang; a bad input is one line naming the file (or the flag).

The quick subset runs a few dozen examples each; the slow test runs 10,000 per target.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.ci import reporting
from harness.ci.scenario import load_scenario, parse_scenario
from harness.cli import build_parser

QUICK = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
SLOW = settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

toml_scalar = st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats() | st.text(max_size=8)
json_value = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
                          lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner,
                                                                                      max_size=3), max_leaves=10)

GOOD_SCENARIO = {"name": "s", "description": "d", "seed": 1, "control_hz": 50.0,
                 "initial": {"airspeed_kt": 70.0, "altitude_ft": 1000.0, "heading_deg": 0.0},
                 "turn": {"heading_change_deg": 90.0}, "weights": {"wt": 10.0, "ws": 1.0},
                 "environment": {"wind_kt": 5.0, "wind_from_deg": 10.0, "turbulence": "none"},
                 "link": {"loss_pct": 1.0, "latency_ms": 5.0, "jitter_ms": 1.0},
                 "monte_carlo": {"count": 2, "wind_kt": {"dist": "uniform", "low": 0.0, "high": 5.0}},
                 "expect": {"bank_error_max_deg": 5.0}}
KEYS = [(t, k) for t, v in GOOD_SCENARIO.items() if isinstance(v, dict) for k in v] + \
       [(None, k) for k, v in GOOD_SCENARIO.items() if not isinstance(v, dict)]


def test_the_document_the_fuzzers_start_from_is_valid(tmp_path):
    """Else every replaced field would fail for the same reason and the fuzzing would prove nothing."""
    assert parse_scenario(tmp_path / "s.toml", json.loads(json.dumps(GOOD_SCENARIO))).samples()


def _one_line_error(exc: BaseException, name: str) -> None:
    assert isinstance(exc, ValueError), f"{type(exc).__name__}: {exc}"
    assert name in str(exc) and "\n" not in str(exc), str(exc)


def check_scenario_field(tmp_path, table, key, value) -> None:
    doc = json.loads(json.dumps(GOOD_SCENARIO))
    (doc[table] if table else doc)[key] = value
    try:
        sc = parse_scenario(tmp_path / "s.toml", doc)
        sc.samples()  # what a run needs is made at load, not when it flies
    except Exception as exc:
        _one_line_error(exc, "s.toml")


def check_scenario_text(tmp_path, data: bytes) -> None:
    path = tmp_path / "fuzz.toml"
    path.write_bytes(data)
    try:
        load_scenario(path)
    except Exception as exc:
        _one_line_error(exc, "fuzz.toml")


def check_baseline(tmp_path, doc) -> None:
    path = tmp_path / "baseline.json"
    path.write_text(json.dumps(doc))
    try:
        base = reporting.load_baseline(path)
    except Exception as exc:
        _one_line_error(exc, "baseline.json")
        return
    # what it loaded can be compared with a suite's outcomes without a TypeError
    outcomes = [reporting.Outcome(name=n, scenario="x.toml", seed=1, passed=True,
                                  metrics={k: 1.0 for k in reporting.BASELINE_TOLERANCES}) for n in base.scenarios]
    reporting.compare_baseline(outcomes, base)


NUMERIC_FLAGS = [
    (["fly", "--heading-change-deg", "90", "--airspeed-kt", "70"], f)
    for f in ("--control-hz", "--altitude-ft", "--heading-deg", "--seed", "--wind-kt", "--wind-from-deg",
              "--link-loss-pct", "--link-latency-ms", "--watchdog-s", "--wt")
] + [(["validate", "w.toml"], "--monte-carlo"), (["regress"], "--workers"),
     (["tune", "d.json", "-o", "w.toml"], "--seeds"), (["tune", "d.json", "-o", "w.toml"], "--bootstrap"),
     (["extract", "x.tlog", "-o", "d.json"], "--heading-change-deg"),
     (["extract", "x.tlog", "-o", "d.json"], "--tolerance-deg"), (["make-demos", "--out", "d"], "--flights")]
flag_text = st.one_of(st.floats().map(repr), st.integers(-10**30, 10**30).map(str), st.text(max_size=12),
                      st.sampled_from(["nan", "-nan", "inf", "-inf", "1e309", "0x10", "1_000", " 5 ", "", "-0"]))


def check_flag(base: list[str], flag: str, text: str) -> None:
    """Parsing alone (no work): either the value is taken or argparse exits 2 with one line."""
    import contextlib
    import io

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            build_parser().parse_args([*base, f"{flag}={text}"])
    except SystemExit as exc:
        assert exc.code == 2
        assert err.getvalue().count("\n") == 1 and flag in err.getvalue(), err.getvalue()


@QUICK
@given(data=st.data())
def test_scenario_fields(tmp_path, data):
    table, key = data.draw(st.sampled_from(KEYS))
    check_scenario_field(tmp_path, table, key, data.draw(toml_scalar | json_value))


@QUICK
@given(data=st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_scenario_text(tmp_path, data):
    check_scenario_text(tmp_path, data)


@QUICK
@given(doc=st.fixed_dictionaries({"format": st.just("heliturn-baseline") | json_value,
                                  "scenarios": st.dictionaries(st.text(max_size=5), json_value, max_size=3)
                                  | json_value},
                                 optional={"tolerances": json_value}))
def test_baseline_documents(tmp_path, doc):
    check_baseline(tmp_path, doc)


@QUICK
@given(case=st.sampled_from(NUMERIC_FLAGS), text=flag_text)
def test_cli_numeric_flags(case, text):
    check_flag(*case, text)


def test_deeply_nested_and_non_utf8_baselines_are_one_line(tmp_path):
    path = tmp_path / "baseline.json"
    path.write_text("[" * 200_000 + "]" * 200_000)
    with pytest.raises(ValueError, match="baseline.json"):
        reporting.load_baseline(path)
    path.write_bytes(b'{"format": "heliturn-baseline", "scenarios": {"\xff": {}}}')
    with pytest.raises(ValueError, match="baseline.json: baseline is not UTF-8"):
        reporting.load_baseline(path)
    path.write_text('{"format": "heliturn-baseline", "scenarios": {"a": {"bank_rms_err_deg": "0.3"}}}')
    with pytest.raises(ValueError, match=r"scenarios\.a\.bank_rms_err_deg: expected a number or null"):
        reporting.load_baseline(path)


@pytest.mark.slow
@SLOW
@given(data=st.data())
def test_ten_thousand_examples_of_every_parser(tmp_path, data):
    """10,000 examples, each one a scenario field, a scenario file, a baseline and a CLI flag."""
    table, key = data.draw(st.sampled_from(KEYS))
    check_scenario_field(tmp_path, table, key, data.draw(toml_scalar | json_value))
    check_scenario_text(tmp_path, data.draw(st.binary(max_size=200) | st.text(max_size=200).map(str.encode)))
    check_baseline(tmp_path, {"format": "heliturn-baseline",
                              "scenarios": data.draw(st.dictionaries(st.text(max_size=5), json_value, max_size=3))})
    check_flag(*data.draw(st.sampled_from(NUMERIC_FLAGS)), data.draw(flag_text))

"""`heliturn regress`: exit codes, JUnit, baselines, worker-count independence, Ray."""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.clihelp import run_cli as _run
from scenarios import shipped_dir

QUICK = sorted(str(p) for p in shipped_dir().glob("*.toml") if 'tags = ["quick"]' in p.read_text())
FAILING = str(shipped_dir() / "failing" / "impossible_sideslip.toml")


def test_quick_subset_exists():
    assert len(QUICK) >= 2


@pytest.mark.slow
def test_failing_scenario_exits_1_with_message(tmp_path, capsys):
    junit = tmp_path / "r.xml"
    rc, out, _ = _run(["regress", FAILING, "--junit", str(junit), "--workers", "1", "--quiet",
                       "--record-dir", str(tmp_path / "runs")], capsys)
    assert rc == 1
    assert "sideslip" in out and "exceeded bound" in out
    root = ET.parse(junit).getroot()
    cases = root.findall(".//testcase")
    assert len(cases) == 1
    failure = cases[0].find("failure")
    assert failure is not None and "sideslip" in failure.get("message") and "first at t=" in failure.get("message")
    # the failing run's recordings are kept
    assert list((tmp_path / "runs").glob("*.tlog")) and list((tmp_path / "runs").glob("*.rrd"))


@pytest.mark.slow
def test_summary_identical_for_1_and_2_workers_and_junit(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default record folder, ./heliturn-runs, goes here
    outs = []
    for w in ("1", "2"):
        js = tmp_path / f"s{w}.json"
        junit = tmp_path / f"j{w}.xml"
        rc, _, err = _run(["regress", *QUICK[:2], "--workers", w, "--json", str(js), "--junit", str(junit),
                           "--quiet"], capsys)
        assert rc in (0, 1), err
        outs.append(json.loads(js.read_text()))
        cases = ET.parse(junit).getroot().findall(".//testcase")
        assert len(cases) == 2
    assert outs[0] == outs[1]
    assert outs[0]["total"] == 2
    if outs[0]["failed"] == 0:  # nothing to keep: no empty folder left behind
        assert not (tmp_path / "heliturn-runs").exists()


@pytest.mark.slow
def test_baseline_regression_detected(tmp_path, capsys):
    scen = tmp_path / "s.toml"
    shutil.copy(QUICK[0], scen)
    base = tmp_path / "baseline.json"
    rc, _, err = _run(["regress", str(scen), "--baseline", str(base), "--update-baseline", "--quiet",
                       "--workers", "1"], capsys)
    assert rc == 0, err
    doc = json.loads(base.read_text())
    name = next(iter(doc["scenarios"]))
    # the same run against its own baseline passes ...
    assert _run(["regress", str(scen), "--baseline", str(base), "--quiet", "--workers", "1"], capsys)[0] == 0
    # ... and against a baseline whose bank error was much smaller it is a regression
    doc["scenarios"][name]["bank_rms_err_deg"] = doc["scenarios"][name]["bank_rms_err_deg"] / 10
    base.write_text(json.dumps(doc))
    rc, out, _ = _run(["regress", str(scen), "--baseline", str(base), "--quiet", "--workers", "1"], capsys)
    assert rc == 1 and "regression: bank_rms_err_deg" in out


def test_baseline_tolerances_are_the_files(tmp_path, capsys):
    scen = tmp_path / "s.toml"
    shutil.copy(QUICK[0], scen)
    base = tmp_path / "baseline.json"
    assert _run(["regress", str(scen), "--baseline", str(base), "--update-baseline", "--quiet", "--workers", "1"],
                capsys)[0] == 0
    doc = json.loads(base.read_text())
    name = next(iter(doc["scenarios"]))
    # a bank error 0.05 deg off is inside the default tolerance (0.15 deg abs) ...
    doc["scenarios"][name]["bank_rms_err_deg"] += 0.05
    base.write_text(json.dumps(doc))
    assert _run(["regress", str(scen), "--baseline", str(base), "--quiet", "--workers", "1"], capsys)[0] == 0
    # ... and a regression once the file's own tolerance for it is tighter
    doc["tolerances"]["bank_rms_err_deg"] = [0.01, 0.01]
    base.write_text(json.dumps(doc))
    rc, out, _ = _run(["regress", str(scen), "--baseline", str(base), "--quiet", "--workers", "1"], capsys)
    assert rc == 1 and "regression: bank_rms_err_deg" in out and "tolerance 0.01 abs" in out
    # an update keeps the file's tolerances
    _run(["regress", str(scen), "--baseline", str(base), "--update-baseline", "--quiet", "--workers", "1"], capsys)
    assert json.loads(base.read_text())["tolerances"]["bank_rms_err_deg"] == [0.01, 0.01]
    doc["tolerances"]["bank_rms_err_deg"] = [-1, 0]
    base.write_text(json.dumps(doc))
    rc, _, err = _run(["regress", str(scen), "--baseline", str(base), "--quiet", "--workers", "1"], capsys)
    assert rc == 2 and "tolerances.bank_rms_err_deg: expected [absolute, relative] numbers >= 0" in err


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda s: "bogus = 1\n" + s, "bogus"),
        (lambda s: s.replace("seed = ", 'seed = "one"\n#'), "seed"),
        (lambda s: s.replace("airspeed_kt = ", "#airspeed_kt = "), "initial.airspeed_kt"),
        (lambda s: s.replace("airspeed_kt = 70.0", "airspeed_kt = -70.0").replace("airspeed_kt = 60.0", "airspeed_kt = -60.0")
         .replace("airspeed_kt = 80.0", "airspeed_kt = -80.0"), "initial.airspeed_kt"),
        (lambda s: s + "\n[[broken\n", "TOML"),
    ],
)
def test_malformed_scenarios_exit_2(tmp_path, capsys, edit, match):
    p = tmp_path / "bad.toml"
    p.write_text(edit(Path(QUICK[0]).read_text()))
    rc, _, err = _run(["regress", str(p), "--quiet"], capsys)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "bad.toml" in err and match in err


def test_update_baseline_needs_baseline(capsys):
    rc, _, err = _run(["regress", "--update-baseline"], capsys)
    assert rc == 2 and "--update-baseline needs --baseline" in err


def test_no_match_is_usage_error(capsys):
    rc, _, err = _run(["regress", str(shipped_dir()), "--filter", "no-such-*", "--quiet"], capsys)
    assert rc == 2 and "no scenario matched" in err


@pytest.mark.slow
def test_ray_executor_same_summary(tmp_path, capsys):
    pytest.importorskip("ray")
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    _run(["regress", QUICK[0], "--workers", "1", "--json", str(a), "--quiet"], capsys)
    rc, _, err = _run(["regress", QUICK[0], "--executor", "ray", "--workers", "2", "--json", str(b), "--quiet"], capsys)
    assert rc in (0, 1), err
    assert json.loads(a.read_text()) == json.loads(b.read_text())


def test_shipped_scenario_files_are_package_data():
    assert (Path(shipped_dir()) / "README.md").exists()
    assert len(list(Path(shipped_dir()).glob("*.toml"))) >= 12

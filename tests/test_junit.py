"""JUnit XML for Jenkins: the structure of the xunit plugin's junit-10.xsd, wall time, timestamp, failure types."""

from __future__ import annotations

import datetime
import socket
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from harness.ci.reporting import Outcome, check_margin, write_junit

xmlschema = pytest.importorskip("xmlschema")
SCHEMA = Path(__file__).parent / "data" / "junit10_structure.xsd"


def _check(name, passed, value, bound, unit, message):
    return {"name": name, "passed": passed, "value": value, "bound": bound, "unit": unit, "message": message}


def _outcomes() -> list[Outcome]:
    ok = Outcome(name="right9_calm", scenario="/x/right9_calm.toml", seed=5, passed=True, status="completed",
                 metrics={"bank_max_err_deg": 1.25, "sideslip_max_deg": 0.5}, wall_s=3.25,
                 checks=[_check("exit_status", True, "completed", "completed", "", "exit status 'completed' as expected"),
                         _check("sideslip_max_deg", True, 0.5, 3.0, "deg", "sideslip max 0.500 deg within bound 3.000 deg")])
    bad = Outcome(name="left90_wind#1", scenario="/x/left90_wind.toml", seed=99, passed=False, status="completed",
                  failures=["airspeed error 6.004 kt exceeded bound 6.000 kt first at t=12.00 s"],
                  regressions=["regression: bank_max_err_deg moved from 1 to 3 (tolerance 0.4 abs and 25% rel)"],
                  metrics={"airspeed_max_dev_kt": 6.004}, wall_s=4.0,
                  checks=[_check("airspeed_error_max_kt", False, 6.004, 6.0, "kt",
                                 "airspeed error 6.004 kt exceeded bound 6.000 kt first at t=12.00 s")])
    err = Outcome(name="broken", scenario="/x/broken.toml", seed=1, passed=False, status="error",
                  failures=["PlannerInfeasible: no turn"])
    return [ok, bad, err]


@pytest.fixture()
def junit(tmp_path):
    path = tmp_path / "r.xml"
    write_junit(_outcomes(), path, started_unix_s=1_800_000_000.0, wall_s=5.0,
                properties={"seeds": "5 99 1", "monte_carlo": 3},
                extra_cases=[{"name": "criterion", "passed": False, "type": "upsilon_agreement", "message": "no"}])
    return path


def test_junit_validates_against_the_junit10_structure(junit):
    xmlschema.XMLSchema(str(SCHEMA)).validate(str(junit))


def test_the_schema_rejects_the_old_layout(tmp_path):
    """properties inside a testcase (what heliturn wrote before) is refused: the check can fail."""
    old = tmp_path / "old.xml"
    old.write_text('<testsuites><testsuite name="s" tests="1" failures="0" errors="0" time="1.0">'
                   '<testcase name="c"><properties><property name="a" value="1"/></properties></testcase>'
                   '</testsuite></testsuites>')
    with pytest.raises(xmlschema.XMLSchemaValidationError):
        xmlschema.XMLSchema(str(SCHEMA)).validate(str(old))


def test_suite_time_is_wall_time_with_timestamp_hostname_and_properties_at_suite_level(junit):
    root = ET.parse(junit).getroot()
    suite = root.find("testsuite")
    assert float(suite.get("time")) == 5.0  # not 3.25 + 4.0 + 0
    assert float(root.get("time")) == 5.0
    assert suite.get("timestamp") == datetime.datetime.fromtimestamp(
        1_800_000_000, datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")
    assert suite.get("hostname") == socket.gethostname()
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("4", "2", "1")
    assert {p.get("name"): p.get("value") for p in suite.find("properties")} == {"seeds": "5 99 1", "monte_carlo": "3"}
    assert not suite.findall("testcase/properties")


def test_failure_type_is_the_check_that_failed_and_output_has_margins(junit):
    cases = {c.get("name"): c for c in ET.parse(junit).getroot().iter("testcase")}
    assert cases["right9_calm"].find("failure") is None
    fails = cases["left90_wind#1"].findall("failure")
    assert [f.get("type") for f in fails] == ["airspeed_error_max_kt", "baseline:bank_max_err_deg"]
    assert "6.004 kt exceeded bound 6.000 kt" in fails[0].get("message")
    assert "margin -0.004 kt" in fails[0].text
    assert "margin +2.500 deg" in cases["right9_calm"].find("system-out").text
    assert cases["broken"].find("error").get("message") == "PlannerInfeasible: no turn"
    assert cases["criterion"].find("failure").get("type") == "upsilon_agreement"


def test_check_margin():
    assert check_margin(_check("a", True, 5.96, 6.0, "kt", "")) == pytest.approx(0.04)
    assert check_margin(_check("exit_status", True, "completed", "completed", "", "")) is None
    assert check_margin(_check("a", False, None, 6.0, "kt", "")) is None

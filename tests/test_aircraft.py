"""The aircraft as data: one profile loader, one ProfileError, and a profile (with its model) from anywhere."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import jsbsim
import pytest

from aircraft import DEFAULT_AIRCRAFT, ProfileError, load_profile, profile_path, profile_table
from harness.sim.airframe import load_airstart
from harness.sim.jsbsim_vehicle import JsbsimVehicle
from harness.sim.flight import FlightConfig, run_flight


def _profile_copy(tmp_path: Path, jsbsim_table: str) -> Path:
    """The bundled default profile with its [jsbsim] table replaced."""
    text = profile_path(DEFAULT_AIRCRAFT).read_text()
    start = text.index("\n[jsbsim]\n") + 1
    end = text.index("\n#", start)
    out = tmp_path / "heli.toml"
    out.write_text(text[:start] + jsbsim_table + text[end:])
    return out


@pytest.fixture()
def own_model_profile(tmp_path) -> Path:
    """A copy of the default profile and of its JSBSim model folder, outside the package (copied at test time)."""
    model = load_airstart(DEFAULT_AIRCRAFT).model
    shutil.copytree(Path(jsbsim.get_default_root_dir()) / "aircraft" / model, tmp_path / "models" / model)
    return _profile_copy(tmp_path, f'[jsbsim]\nmodel = "{model}"\naircraft_dir = "models"\n')


def test_errors_are_one_type_and_name_file_and_key(tmp_path):
    with pytest.raises(ProfileError, match="unknown aircraft 'nope'"):
        load_profile("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("[jsbsim\n")
    with pytest.raises(ProfileError, match=r"bad\.toml: not valid TOML"):
        load_profile(bad)
    empty = tmp_path / "empty.toml"
    empty.write_text("[jsbsim]\nmodel = 'x'\n")
    with pytest.raises(ProfileError, match=r"empty\.toml: missing \[airstart\] table"):
        load_airstart(empty)
    assert profile_table(empty, "pilot", required=False) == (empty, {})
    p = _profile_copy(tmp_path, '[jsbsim]\nmodel = "ah1s"\naircraft_dir = "nowhere"\n')
    with pytest.raises(ProfileError, match=r"heli\.toml: jsbsim\.aircraft_dir: no ah1s/ah1s\.xml in"):
        load_airstart(p)
    text = p.read_text().replace('["ap/afcs/psi-trim-rad", "heading_rad"]', '["ap/afcs/psi-trim-rad", "north"]')
    p.write_text(text.replace('aircraft_dir = "nowhere"\n', ""))
    with pytest.raises(ProfileError, match=r"airstart\.engage_properties\[5\]: value 'north' is neither a number"):
        load_airstart(p)


def test_recipe_is_read_in_order():
    rc = load_airstart(DEFAULT_AIRCRAFT)
    assert rc.aircraft_dir is None  # JSBSim's own model: loaded from the jsbsim package
    assert [name for name, _ in rc.spinup_properties][0] == "fcs/adj/collective-profile"
    assert ("ap/afcs/psi-trim-rad", "heading_rad") in rc.engage_properties
    names = [n for n, _ in rc.engage_properties]
    assert names.index("ap/afcs/adj/pitch-rate-ctrl-gain") < names.index("ap/afcs/pitch-channel-active-norm")


def test_vehicle_loads_the_model_from_the_profiles_folder(own_model_profile):
    v = JsbsimVehicle.from_profile(own_model_profile)
    v.reset(70.0, 1000.0, 0.0)
    assert Path(v._fdm.get_full_aircraft_path()).resolve() == (own_model_profile.parent / "models" / v.model).resolve()
    assert math.isfinite(v.trim_bank_rad) and v.trim_bank_rad != 0.0


@pytest.mark.slow
def test_profile_and_model_outside_the_package_fly_the_acceptance_turn_the_same(own_model_profile):
    def metrics(aircraft: str) -> dict:
        res = run_flight(FlightConfig(heading_change_deg=90.0, airspeed_kt=70.0, seed=3, aircraft=aircraft))
        assert res.ok, res.message
        return {k: v for k, v in res.metrics.items() if not k.endswith("_wall_s") and k != "real_time_factor"}

    bundled, copied = metrics(DEFAULT_AIRCRAFT), metrics(str(own_model_profile))
    assert copied == bundled
    assert copied["bank_rms_err_deg"] <= 1.0 and abs(copied["heading_change_error_deg"]) <= 2.0


@pytest.mark.slow
def test_cli_flies_a_profile_given_by_path(own_model_profile, capsys):
    import json

    from tests.clihelp import run_cli

    def fly(*extra: str) -> dict:
        rc, out, err = run_cli(["fly", "--heading-change-deg", "45", "--airspeed-kt", "70", "--seed", "2", "--json",
                                *extra], capsys)
        assert rc == 0, err
        doc = json.loads(out)
        return {k: v for k, v in doc.items() if not k.endswith("_wall_s") and k != "real_time_factor"}

    assert fly("--aircraft", str(own_model_profile)) == fly()

"""``heliturn extract`` as a user meets it: folders and CSV sets, exit codes, the report, other aircraft."""

from __future__ import annotations

import json
import math

import pytest

from tests import logfactory as lf
from tests.clihelp import run_cli
from tuning.logs import flights_from_paths
from tuning.record import LogFormatError


@pytest.fixture(scope="module")
def csv_set(tmp_path_factory):
    """A mavlogdump export of one flight, named as users name them: flight7_ATT.csv, flight7_GPS.csv, ..."""
    d = tmp_path_factory.mktemp("csvset")
    bin_path = lf.write_dataflash(d / "flight7.bin", lf.synthetic_flight())
    plain = lf.write_mavlogdump_csvs(bin_path, d / "export")
    named = []
    for p in plain:
        q = d / "export" / f"flight7_{p.stem.lower()}.csv"
        p.rename(q)
        named.append(q)
    lf.write_tlog(d / "export" / "other.tlog", lf.synthetic_flight())
    return d / "export", sorted(named)


def test_flights_group_csv_files_by_name_and_keep_other_logs_apart(csv_set, tmp_path):
    folder, files = csv_set
    flights = flights_from_paths([folder])
    assert sorted(len(f.paths) for f in flights) == [1, len(files)]
    (grouped,) = [f for f in flights if len(f.paths) > 1]
    assert "flight7_*.csv" in grouped.label and sorted(grouped.paths) == files
    # the same files given one by one on the command line are one flight too
    assert [len(f.paths) for f in flights_from_paths(files)] == [len(files)]
    with pytest.raises(LogFormatError, match="no such file or folder"):
        flights_from_paths([tmp_path / "missing"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogFormatError, match="folder has no flight logs"):
        flights_from_paths([tmp_path / "empty"])


def test_cli_extract_takes_a_folder(csv_set, tmp_path, capsys):
    folder, _ = csv_set
    rc, out, err = run_cli(["extract", str(folder), "-o", str(tmp_path / "d.json"), "--json"], capsys)
    assert rc == 0, err
    report = json.loads(out)
    assert len(report["flights"]) == 2 and report["turns_kept"] == 2
    for row in report["turns"]:
        for key in ("t_start_s", "t_end_s", "heading_change_deg", "peak_bank_deg", "mean_speed_kt",
                    "flight_path_angle_deg", "coordination_ratio", "kept", "reason", "category"):
            assert key in row
        assert row["coordination_ratio"] == pytest.approx(1.0, abs=0.15)


def test_no_usable_turn_is_exit_1_with_the_whole_report(csv_set, tmp_path, capsys):
    folder, _ = csv_set
    out_file = tmp_path / "d.json"
    rc, out, err = run_cli(["extract", str(folder), "--heading-change-deg", "180", "-o", str(out_file), "--json"],
                           capsys)
    assert rc == 1 and not out_file.exists()
    report = json.loads(out)
    assert report["turns_kept"] == 0 and report["rejected_by_reason"] == {"heading_change": 2}
    assert err.count("\n") == 1 and "2 heading change outside the tolerance" in err and "nothing written" in err
    rc, out, err = run_cli(["extract", str(folder), "--heading-change-deg", "180", "-o", str(out_file)], capsys)
    assert rc == 1 and "outside 180 +- 15" in out


def test_unreadable_log_stays_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(b"\x00garbage" * 10)
    rc, out, err = run_cli(["extract", str(bad), "-o", str(tmp_path / "d.json")], capsys)
    assert rc == 2 and "bad.tlog" in err and "Traceback" not in err
    rc, _, err = run_cli(["extract", str(bad), "--heading-change-deg", "nan", "-o", "x.json"], capsys)
    assert rc == 2 and "--heading-change-deg" in err and "nan" in err and err.count("\n") == 1


def test_demonstrations_of_a_slow_aircraft_tune_in_its_own_envelope(tmp_path, capsys):
    """A 38 kt turn is outside the AH-1S envelope; a profile holding only an envelope makes it plannable."""
    import numpy as np

    from planner import load_envelope

    ah1s = load_envelope("ah1s")
    slow = lf.ManoeuvreBuilder(speed_mps=38 * 0.514444).level(8).turn(90, 20, ramp_s=3).level(8)
    log = lf.write_heliturn(tmp_path / "slow.csv", slow.flight())
    profile = tmp_path / "trainer.toml"
    fields = {k: getattr(ah1s, k) for k in ah1s.__dataclass_fields__ if k != "name"}
    fields["airspeed_min_kt"] = 20.0
    profile.write_text("[envelope]\n" + "".join(f"{k} = {float(v)!r}\n" for k, v in fields.items()))
    demos = tmp_path / "d.json"
    rc, out, err = run_cli(["extract", str(log), "-o", str(demos), "--aircraft", str(profile)], capsys)
    assert rc == 0, err
    rc, out, err = run_cli(["tune", str(demos), "-o", str(tmp_path / "w.toml"), "--json", "--aircraft", "ah1s"],
                           capsys)
    assert rc == 2 and "outside the ah1s envelope" in err
    rc, out, err = run_cli(["tune", str(demos), "-o", str(tmp_path / "w.toml"), "--json"], capsys)
    assert rc in (0, 1), err
    res = json.loads(out)
    assert math.isfinite(res["log10_ratio"]) and np.isfinite(res["upsilon_learned_deg_s"])
    assert "trainer" in (tmp_path / "w.toml").read_text()
    rc, out, err = run_cli(["plan", "--heading-change-deg", "90", "--airspeed-kt", "38", "--wt", "10", "--ws", "990",
                            "--aircraft", str(profile), "--json"], capsys)
    assert rc == 0, err
    rc, out, err = run_cli(["plan", "--heading-change-deg", "90", "--airspeed-kt", "38", "--wt", "10", "--ws", "990",
                            "--json"], capsys)
    assert rc == 2 and "outside the ah1s envelope" in err


def test_max_climb_flag_default_is_the_library_default_and_it_applies(tmp_path, capsys):
    from harness.cli import build_parser
    from tuning.extract import SegmentConfig

    sub = build_parser()._subparsers._group_actions[0].choices["extract"]
    (action,) = [a for a in sub._actions if a.dest == "max_climb_deg"]
    assert f"(default {SegmentConfig().climb_angle_max_deg:g})" in action.help
    log = lf.write_heliturn(tmp_path / "climb.csv",
                            lf.ManoeuvreBuilder().level(8).turn(90, 30, climb_deg=12).level(8).flight())
    rc, out, _ = run_cli(["extract", str(log), "-o", str(tmp_path / "d.json"), "--json"], capsys)
    assert rc == 0 and json.loads(out)["turns"][0]["flight_path_angle_deg"] == pytest.approx(12, abs=0.5)
    rc, out, err = run_cli(["extract", str(log), "-o", str(tmp_path / "d.json"), "--json", "--max-climb-deg", "10"],
                           capsys)
    assert rc == 1 and json.loads(out)["rejected_by_reason"] == {"climb": 1}

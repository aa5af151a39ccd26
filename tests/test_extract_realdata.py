"""Extraction on real third-party flight logs (``../shared/realdata``; skipped where it is absent).

What an independent analysis found in these logs is in that folder's README;
the files are never copied into the project.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.clihelp import run_cli

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
PSEQ1 = REALDATA / "kd0aij_octave"
QUADS = [REALDATA / "phoenix" / "mission1_2018-09-17_16-44-06.tlog", REALDATA / "loganalyzer" / "mechanical_fail.log"]

pytestmark = pytest.mark.skipif(not PSEQ1.is_dir(), reason=f"real development logs not present ({REALDATA})")


@pytest.fixture(scope="module")
def pseq1_180():
    from tuning.extract import extract_turns
    from tuning.logs import flights_from_paths, read_log

    (flight,) = flights_from_paths([PSEQ1])
    assert len(flight.paths) == 3
    rec = read_log(list(flight.paths))
    return rec, extract_turns(rec, 180.0, 25.0)


def test_pseq1_both_180_turns_are_kept(pseq1_180):
    _, rep = pseq1_180
    near = [c for c in rep.candidates if c.category != "aerobatic" and abs(abs(c.heading_change_deg) - 180) <= 25
            and c.mean_speed_mps > 15]
    starts = sorted(round(c.t_start_s) for c in near)
    assert len(near) == 2, [(c.t_start_s, c.reason) for c in near]
    first, second = sorted(near, key=lambda c: c.t_start_s)
    # README: 374.6-382.3 s, -170 deg, 39 deg bank, climbing a little; 772.2-781.7 s, -165 deg, 55 deg bank
    assert first.t_start_s < 374.6 and first.t_end_s > 382.3 and first.peak_bank_deg == pytest.approx(39, abs=2)
    assert second.t_start_s < 772.2 and second.t_end_s > 781.7 and second.peak_bank_deg == pytest.approx(55, abs=2)
    assert first.kept, first.reason
    assert 0 < first.flight_path_angle_deg < 20 and 0.7 < first.coordination_ratio < 1.3
    # The second has two bank lobes (55 and 50 deg) with the bank eased to 16 deg between them, never back
    # near level: one turn (count_peaks' saddle rule), level and coordinated.
    assert second.kept, second.reason
    assert abs(second.flight_path_angle_deg) < 10 and 0.7 < second.coordination_ratio < 1.3
    assert starts == sorted(starts)


def test_pseq1_every_loop_and_roll_is_rejected_on_its_own(pseq1_180):
    rec, rep = pseq1_180
    aerobatic = (np.abs(np.degrees(rec.phi)) > 75) | (np.abs(np.degrees(rec.theta)) > 60)
    moving = np.sqrt(rec.vn ** 2 + rec.ve ** 2 + rec.vd ** 2) > 5
    runs = np.flatnonzero(np.diff(np.concatenate([[0], (aerobatic & moving).astype(int), [0]])) == 1)
    aero = [c for c in rep.candidates if c.category == "aerobatic"]
    assert len(aero) >= 15
    assert not any(c.kept for c in aero)
    # every aerobatic sample of the flight lies in a rejected candidate, never in a kept turn
    for c in rep.kept:
        inside = (rec.t >= c.t_start_s) & (rec.t <= c.t_end_s)
        assert not np.any(aerobatic[inside] & moving[inside])
    covered = np.zeros(len(rec), dtype=bool)
    for c in rep.candidates:
        if not c.kept:
            covered |= (rec.t >= c.t_start_s) & (rec.t <= c.t_end_s)
    assert all(covered[i] for i in runs)
    # one by one: no aerobatic candidate spans more than ~30 s of the sequence
    assert max(c.t_end_s - c.t_start_s for c in aero) < 30


def test_cli_reads_the_csv_set_as_one_flight_from_its_folder_or_its_files(tmp_path, capsys):
    files = sorted(str(p) for p in PSEQ1.glob("*.csv"))
    for argv in ([str(PSEQ1)], files):
        rc, out, err = run_cli(["extract", *argv, "--heading-change-deg", "180", "--tolerance-deg", "25",
                                "-o", str(tmp_path / "d.json"), "--json"], capsys)
        report = json.loads(out)
        assert len(report["flights"]) == 1 and "(3 files)" in report["flights"][0]["flight"]
        assert report["turns_found"] > 30 and report["rejected_by_reason"]["aerobatic"] >= 15
        # both 180 deg turns, the climbing one and the level one, survive post-processing as well (exit 0)
        assert rc == 0 and report["turns_kept"] == 2, err
        first, second = sorted((r for r in report["turns"] if r["kept"]), key=lambda r: r["t_start_s"])
        assert first["t_start_s"] < 374.6 < 382.3 < first["t_end_s"] and first["upsilon_deg_s"] > 0
        assert second["t_start_s"] < 772.2 < 781.7 < second["t_end_s"] and second["upsilon_deg_s"] > 0


@pytest.mark.parametrize("log", QUADS, ids=lambda p: p.name)
def test_quad_logs_give_no_turn_with_reasons_and_exit_1(log, tmp_path, capsys):
    out_file = tmp_path / "d.json"
    rc, out, err = run_cli(["extract", str(log), "-o", str(out_file), "--json"], capsys)
    report = json.loads(out)
    assert rc == 1 and not out_file.exists()
    assert report["turns_kept"] == 0 and report["turns_found"] >= 1
    assert all(r["reason"] for r in report["turns"])
    assert sum(report["rejected_by_reason"].values()) == report["turns_found"]
    assert "rejected:" in err and "nothing written" in err and "Traceback" not in err

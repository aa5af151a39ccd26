"""The CLI's own surface: --version, list, every option's unit and default in --help, --connect failing fast."""

from __future__ import annotations

import argparse
import socket
import time

import pytest

from harness.cli import _UNIT_SUFFIXES, build_parser
from tests.clihelp import run_cli


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    ap = build_parser()
    action = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_version(capsys):
    rc, out, _ = run_cli(["--version"], capsys)
    assert rc == 0 and out.startswith("heliturn ") and out.split()[1][0].isdigit()


def test_list_aircraft_and_scenarios(capsys):
    rc, out, _ = run_cli(["list", "aircraft"], capsys)
    assert rc == 0 and out.split()[0] == "ah1s"
    rc, out, _ = run_cli(["list", "scenarios"], capsys)
    assert rc == 0
    assert "validation/val_right90_70kt_calm.toml" in out and "right90_70kt_calm.toml " in out
    assert "Validation: 90 deg right turn at 70 kt" in out


@pytest.mark.parametrize("command", sorted(_subparsers()))
def test_every_option_states_its_unit_and_default(command):
    parser = _subparsers()[command]
    text = parser.format_help()  # also proves that every help string formats (a bare % would raise)
    for action in parser._actions:
        if not action.option_strings or isinstance(action, argparse._HelpAction):
            continue
        formatter = parser._get_formatter()
        shown = formatter._expand_help(action)
        assert shown.strip(), (command, action.dest)
        assert "default" in shown or "(required)" in shown, (command, action.dest, shown)
        unit = next((u for suffix, u in _UNIT_SUFFIXES if action.dest.endswith(suffix)), None)
        if unit is not None:
            assert f"[{unit}]" in shown, (command, action.dest, shown)
    assert text


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_without_a_viewer_fails_fast_with_one_line(capsys, tmp_path):
    url = f"rerun+http://127.0.0.1:{_closed_port()}/proxy"
    t0 = time.perf_counter()
    rc, out, err = run_cli(["plan", "--heading-change-deg", "90", "--airspeed-kt", "60", "--wt", "10", "--ws", "990",
                            "--connect", url], capsys)
    elapsed = time.perf_counter() - t0
    assert rc == 2
    assert elapsed < 10.0  # importing rerun included; without the check the run "succeeded" after ~16 s
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("heliturn plan: error: no Rerun viewer at " + url)
    assert out == ""


def test_fly_says_which_weights_it_used():
    from harness.cli import _weights_from_args, _weights_source

    args = build_parser().parse_args(["fly", "--heading-change-deg", "90", "--airspeed-kt", "70"])
    assert _weights_from_args(args).log10_ratio == pytest.approx(1.0)
    assert _weights_source(args) == "the default (no --weights or --wt/--ws given)"
    args = build_parser().parse_args(["fly", "--heading-change-deg", "90", "--airspeed-kt", "70", "--wt", "1",
                                      "--ws", "2"])
    assert _weights_source(args) == "--wt/--ws"


def test_tables_in_a_pipe_keep_whole_names_and_reasons(capsys):
    from harness.ci.reporting import Outcome, print_table

    name = "right90_70kt_wind15_with_a_long_descriptive_name#11"
    reasons = ["airspeed error 6.004 kt exceeded bound 6.000 kt first at t=12.00 s",
               "sideslip 3.10 deg exceeded bound 2.50 deg first at t=1.00 s"]
    print_table([Outcome(name=name, scenario="x.toml", seed=1, passed=False, status="completed", failures=reasons,
                         metrics={"bank_rms_err_deg": 1.0, "bank_max_err_deg": 2.0})])
    out = capsys.readouterr().out  # captured: not a terminal
    row = next(line for line in out.splitlines() if line.startswith("│ " + name))
    assert "; ".join(reasons) in row and "…" not in out


def test_check_viewer_itself_takes_under_a_second_on_a_closed_port():
    from harness.recording import ViewerUnavailable, check_viewer

    url = f"rerun+http://127.0.0.1:{_closed_port()}/proxy"
    t0 = time.perf_counter()
    with pytest.raises(ViewerUnavailable, match="no Rerun viewer at " + url.replace("+", r"\+")):
        check_viewer(url)
    assert time.perf_counter() - t0 < 1.0
    with pytest.raises(ViewerUnavailable, match="expected a Rerun gRPC URL"):
        check_viewer("not a url")


def test_check_viewer_passes_when_something_listens():
    from harness.recording import check_viewer

    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        check_viewer(f"rerun+http://127.0.0.1:{srv.getsockname()[1]}/proxy")


def test_make_demos_takes_save(tmp_path, capsys):
    from harness.recording import verify_rrd

    rrd = tmp_path / "demos.rrd"
    rc, out, err = run_cli(["make-demos", "--out", str(tmp_path / "logs"), "--flights", "1", "--turns", "1",
                            "--save", str(rrd)], capsys)
    assert rc == 0, err
    assert f"recording written to {rrd}" in out
    ok, msg = verify_rrd(rrd)
    assert ok, msg


def test_demo_takes_save_and_monte_carlo():
    args = build_parser().parse_args(["demo", "--save", "d.rrd", "--monte-carlo", "3"])
    assert args.save == "d.rrd" and args.monte_carlo == 3 and args.connect is False


def test_make_demos_says_its_progress_off_a_terminal(tmp_path, capsys, monkeypatch):
    import harness.ci.progress as progress

    seen = []
    real_advance = progress.Progress.advance

    def advance(self, failed=False):  # each flight reported as it is written, not all at the end
        seen.append(len(list((tmp_path / "logs").glob("flight_*.tlog"))))
        real_advance(self, failed)

    monkeypatch.setattr(progress.Progress, "advance", advance)
    rc, out, err = run_cli(["make-demos", "--out", str(tmp_path / "logs"), "--flights", "2", "--turns", "1"], capsys)
    assert rc == 0, err
    assert seen == [1, 2]
    assert "heliturn: demonstration flights 2/2 done, 0 failed" in err  # captured stderr: not a terminal
    rc, _, err = run_cli(["make-demos", "--out", str(tmp_path / "q"), "--flights", "1", "--turns", "1", "--quiet"],
                         capsys)
    assert rc == 0 and "demonstration flights" not in err

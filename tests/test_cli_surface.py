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
    assert elapsed < 3.0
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

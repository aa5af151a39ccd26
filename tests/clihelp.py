"""Run the CLI in-process the way a user would and capture what they would see."""

from __future__ import annotations

from harness.cli import main


def run_cli(argv, capsys):
    """(exit code, stdout, stderr); argparse's own errors exit through SystemExit."""
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    cap = capsys.readouterr()
    return rc, cap.out, cap.err

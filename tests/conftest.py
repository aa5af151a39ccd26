"""Test-session settings: no analytics from any Rerun process, no GUI backend for plots."""

import os

os.environ.setdefault("CI", "1")  # the Rerun viewer/CLI sends no analytics when CI is set
os.environ.setdefault("MPLBACKEND", "Agg")

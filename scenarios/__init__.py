"""Scenario files (data): shipped regression scenarios, ``validation/`` and ``failing/`` sub-suites.

Schema and conventions: ``scenarios/README.md``; loader: ``harness.ci.scenario``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def shipped_dir() -> Path:
    """Directory holding the shipped scenario TOML files (installed or in a checkout)."""
    return Path(str(resources.files(__name__)))

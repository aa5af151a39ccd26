"""Aircraft profiles (data) and the one loader for them.

A profile is a TOML file: bundled here by name (``ah1s``), or anywhere by
path (``--aircraft my/heli.toml``). Every table of it is read through
:func:`profile_table`, and every problem with one (missing file, bad TOML,
missing table, bad key) raises :class:`ProfileError` naming the file and key.
The tables and who reads them:

``[jsbsim]``   the JSBSim model and where to load it from (harness JSBSim vehicle)
``[airstart]`` the air-start recipe: rates, properties and their order (same)
``[envelope]`` planning limits (``planner.load_envelope``)
``[sensors]``  sensor noise (harness sensor model)
``[control]``  the turn controller's gains
``[pilot]``    the pilot model's gains (the demonstration generator)
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

#: The profile flown when none is named (the only aircraft name in code).
DEFAULT_AIRCRAFT = "ah1s"


class ProfileError(ValueError):
    """An aircraft profile that cannot be used: the message names the file, the table and the key."""


def available() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


def profile_path(name_or_path: str | Path) -> Path:
    """A bundled profile by name (``ah1s``) or a TOML file by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    candidate = resources.files(__name__) / f"{name_or_path}.toml"
    if not candidate.is_file():
        raise ProfileError(
            f"unknown aircraft {str(name_or_path)!r}: not a TOML file and not a bundled profile "
            f"(bundled: {', '.join(available())})"
        )
    return Path(str(candidate))


def load_profile(name_or_path: str | Path) -> tuple[Path, dict[str, Any]]:
    """Parse a profile; errors name the file."""
    path = profile_path(name_or_path)
    try:
        with open(path, "rb") as fh:
            return path, tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ProfileError(f"{path}: cannot read ({exc.strerror})") from None


def profile_table(name_or_path: str | Path, table: str, *, required: bool = True) -> tuple[Path, dict[str, Any]]:
    """``(path, [table])`` of a profile; a missing table is a :class:`ProfileError` (or ``{}`` if not required)."""
    path, data = load_profile(name_or_path)
    got = data.get(table)
    if got is None and not required:
        return path, {}
    if not isinstance(got, dict):
        raise ProfileError(f"{path}: missing [{table}] table")
    return path, got


def check_keys(path: Path, table: str, got: dict[str, Any], known: set[str]) -> None:
    """ProfileError naming the first unknown, then the first missing key of ``[table]``."""
    unknown = sorted(set(got) - known)
    if unknown:
        raise ProfileError(f"{path}: unknown key {table}.{unknown[0]} (expected one of {', '.join(sorted(known))})")
    missing = sorted(known - set(got))
    if missing:
        raise ProfileError(f"{path}: missing key {table}.{missing[0]}")

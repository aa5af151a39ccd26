"""Aircraft profiles (data). ``profile_path("ah1s")`` finds the bundled TOML, installed or not."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any


def available() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


def profile_path(name_or_path: str) -> Path:
    """A bundled profile by name (``ah1s``) or a TOML file by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    candidate = resources.files(__name__) / f"{name_or_path}.toml"
    if not candidate.is_file():
        raise ValueError(
            f"unknown aircraft {name_or_path!r}: not a TOML file and not a bundled profile (bundled: {', '.join(available())})"
        )
    return Path(str(candidate))


def load_profile(name_or_path: str) -> tuple[Path, dict[str, Any]]:
    """Parse a profile; errors name the file."""
    path = profile_path(name_or_path)
    try:
        with open(path, "rb") as fh:
            return path, tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None

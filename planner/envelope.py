"""Load an :class:`Envelope` from an aircraft profile's ``[envelope]`` table."""

from __future__ import annotations

import dataclasses

from aircraft import load_profile

from .types import Envelope, EnvelopeError


def load_envelope(aircraft: str = "ah1s") -> Envelope:
    """The planning envelope of a bundled profile name or a TOML path; errors name file and key."""
    path, data = load_profile(aircraft)
    table = data.get("envelope")
    if not isinstance(table, dict):
        raise EnvelopeError(f"{path}: missing [envelope] table")
    fields = {f.name for f in dataclasses.fields(Envelope)} - {"name"}
    unknown = sorted(set(table) - fields)
    if unknown:
        raise EnvelopeError(f"{path}: unknown key envelope.{unknown[0]} (expected one of {', '.join(sorted(fields))})")
    missing = sorted(fields - set(table))
    if missing:
        raise EnvelopeError(f"{path}: missing key envelope.{missing[0]}")
    for k, v in table.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise EnvelopeError(f"{path}: envelope.{k} must be a number, got {v!r}")
    try:
        return Envelope(name=path.stem, **{k: float(v) for k, v in table.items()})
    except EnvelopeError as exc:
        raise EnvelopeError(f"{path}: {exc}") from None

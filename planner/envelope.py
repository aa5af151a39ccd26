"""Load an :class:`Envelope` from an aircraft profile's ``[envelope]`` table."""

from __future__ import annotations

import dataclasses

from aircraft import DEFAULT_AIRCRAFT, ProfileError, check_keys, profile_table

from .types import Envelope, EnvelopeError


def load_envelope(aircraft: str = DEFAULT_AIRCRAFT) -> Envelope:
    """The planning envelope of a bundled profile name or a TOML path; a bad profile is an
    :class:`aircraft.ProfileError` naming the file and the key."""
    path, table = profile_table(aircraft, "envelope")
    check_keys(path, "envelope", table, {f.name for f in dataclasses.fields(Envelope)} - {"name"})
    for k, v in table.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ProfileError(f"{path}: envelope.{k} must be a number, got {v!r}")
    try:
        return Envelope(name=path.stem, **{k: float(v) for k, v in table.items()})
    except EnvelopeError as exc:  # values the envelope itself refuses: the profile is at fault
        raise ProfileError(f"{path}: {exc}") from None

"""The common result of every flight-log reader."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


class LogFormatError(ValueError):
    """A log that cannot be read: the message names the file and the cause (one line)."""


_SERIES = ("t", "x", "y", "z", "vn", "ve", "vd", "phi", "theta", "psi", "p", "q", "r")


@dataclass(eq=False)
class FlightRecord:
    """One flight, resampled onto one time base.

    t [s] from the first sample; x, y, z [m] NED relative to the first fix;
    vn, ve, vd [m/s] NED; phi, theta [rad]; psi [rad] heading, *unwrapped*;
    p, q, r [rad/s] body rates (derived from attitude when the log has none).
    ``airspeed`` [m/s] is optional (None when the log has none).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    vn: np.ndarray
    ve: np.ndarray
    vd: np.ndarray
    phi: np.ndarray
    theta: np.ndarray
    psi: np.ndarray
    p: np.ndarray
    q: np.ndarray
    r: np.ndarray
    source: str = ""
    format: str = ""
    airspeed: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = None
        for name in _SERIES:
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.ndim != 1:
                raise LogFormatError(f"{self.source}: field {name} is not a 1-D series")
            if n is None:
                n = arr.size
            elif arr.size != n:
                raise LogFormatError(f"{self.source}: field {name} has {arr.size} samples, t has {n}")
            setattr(self, name, arr)
        if self.airspeed is not None:
            self.airspeed = np.asarray(self.airspeed, dtype=float)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def ground_speed(self) -> np.ndarray:
        return np.hypot(self.vn, self.ve)

    def slice(self, i0: int, i1: int) -> "FlightRecord":
        """Samples [i0, i1) as a new record (same source)."""
        kw = {name: getattr(self, name)[i0:i1] for name in _SERIES}
        return FlightRecord(**kw, source=self.source, format=self.format,
                            airspeed=None if self.airspeed is None else self.airspeed[i0:i1],
                            notes=list(self.notes), meta=dict(self.meta))

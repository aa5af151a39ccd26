"""Rigid-body kinematics shared by the planner, the log readers and the harness."""

from __future__ import annotations

import math
from typing import overload

import numpy as np


@overload
def euler_roll_rate(p: float, q: float, r: float, phi: float, theta: float) -> float: ...
@overload
def euler_roll_rate(p: np.ndarray, q: np.ndarray, r: np.ndarray, phi: np.ndarray, theta: np.ndarray) -> np.ndarray: ...


def euler_roll_rate(p, q, r, phi, theta):
    """Euler roll rate ``phi_dot = p + tan(theta) (q sin(phi) + r cos(phi))`` [rad/s].

    ``p, q, r``: body rates [rad/s]; ``phi, theta``: bank and pitch [rad].
    Scalars (Python or numpy floats) take the ``math`` path, arrays the numpy
    one: per control step a ``math`` call is several times cheaper, and each
    path gives the same bits as the code it replaced.
    """
    if isinstance(phi, float) and isinstance(theta, float):
        return p + math.tan(theta) * (q * math.sin(phi) + r * math.cos(phi))
    return p + np.tan(theta) * (q * np.sin(phi) + r * np.cos(phi))

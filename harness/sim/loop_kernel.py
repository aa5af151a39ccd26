"""A compiled column of the loop's record: the true Euler roll rate, from the recorded truth, once per run.

:func:`euler_roll_rate` is :func:`planner.kinematics.euler_roll_rate`'s scalar (``math``) path, element
by element (the same operations, the same bits: numba calls the same C library functions as ``math``;
with Intel's SVML installed numba may vectorise the loop with SVML's functions, which can differ in the
last bit). Imported by the loop's recorder when a run's series are made, not at CLI start-up.
"""

from __future__ import annotations

import math

import numpy as np

from harness.sim.jit import kernel


@kernel
def euler_roll_rate(euler, omega):
    """``p + tan(theta) (q sin(phi) + r cos(phi))`` [rad/s] of each row of ``euler`` (n, 3) and ``omega`` (n, 3)."""
    n = euler.shape[0]
    out = np.empty(n)
    for k in range(n):
        phi, theta = euler[k, 0], euler[k, 1]
        out[k] = omega[k, 0] + math.tan(theta) * (omega[k, 1] * math.sin(phi) + omega[k, 2] * math.cos(phi))
    return out


def warm() -> None:
    """Compile :func:`euler_roll_rate` (or load it from numba's disk cache) for the arrays the recorder passes."""
    euler_roll_rate(np.zeros((2, 3)), np.zeros((2, 3)))

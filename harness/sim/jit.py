"""Compiled kernels for the loop's hot arithmetic: numba's ``njit``, with one set of options for all of them.

Why numba: a control step is ~150 us of small-matrix and scalar arithmetic spread over many Python
calls (issue 16); each call into numpy costs ~1 us whatever the size of its matrices. A kernel
compiled by numba does the same arithmetic, in the same order as written, in one call of ~0.5 us.

``kernel`` is ``numba.njit`` with:

- ``cache=True``: the machine code is kept on disk next to the module (``__pycache__``; numba falls
  back to a per-user cache folder when that is not writable), so a process pays the compile once
  per machine and source version (~1-2 s a kernel), and later processes load it (~0.1 s in all);
- ``nogil=True``: a kernel releases the GIL, so a sampler or progress thread does not slow it;
- ``fastmath`` off (numba's default): no reassociation, no fused multiply-add contraction, so a
  kernel's result is the same bits on every CPU, as the sums are written.

``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (numba's own switch), for a debugger.
"""

from __future__ import annotations

from typing import Any, Callable

from numba import njit


def kernel(fn: Callable[..., Any] | None = None, **options: Any) -> Any:
    """``numba.njit(cache=True, nogil=True, **options)``, usable bare (``@kernel``) or with options."""
    opts = {"cache": True, "nogil": True, **options}
    if fn is None:
        return lambda f: njit(**opts)(f)
    return njit(**opts)(fn)

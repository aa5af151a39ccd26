"""Child processes that die with their parent, on any signal (Linux: ``PR_SET_PDEATHSIG``).

A SIGKILL of the parent (what ``timeout -s KILL``, systemd and CI
cancellation end with) runs no handler in it, so the parent cannot clean up:
the kernel has to. :func:`die_with_parent` asks it to send the calling
process SIGKILL when its parent ends, and exits at once if the parent ended
before the request was made (the race between ``fork`` and ``prctl``).

The death signal fires when the *thread* that forked the child ends; every
heliturn child is forked from its parent's main thread.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Callable

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def one_blas_thread() -> None:
    """One BLAS/OpenMP thread per process unless the user set one; takes effect only before numpy loads, and
    children (pool workers, a Ray instance started here) inherit it. A run's few small fits otherwise spin
    BLAS threads that only steal the other worker's core: measured with benchmarks/parallel.py on a quiet
    2-core host, 2 workers went from 3.07 to 3.48 runs/s (CPU per run 0.61 -> 0.54 s); one run alone is
    about 7 % slower in wall time."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def die_with_parent(parent_pid: int) -> bool:
    """Have the kernel SIGKILL this process when its parent ends; True if that was arranged.

    ``parent_pid`` is the parent's pid as the parent saw it before forking:
    if ``os.getppid()`` differs, the parent has already gone and this process
    exits now. Off Linux nothing is arranged (False).
    """
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        return False
    if os.getppid() != parent_pid:
        os._exit(1)
    return True


def worker_init(parent_pid: int, warm_up: Callable[[], None] | None = None) -> None:
    """Initializer of a pool worker: die with the parent; leave Ctrl-C to the parent, which stops the pool
    (a worker that took SIGINT would turn it into a failed job and take the next one); then ``warm_up()``
    (per-process start-up, paid once per worker instead of inside its first job)."""
    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if warm_up is not None:
        warm_up()


def kill_pool(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: drop the jobs not started, kill the workers (a running job is not waited for)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # no public handle on the workers
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.kill()
    for p in procs:
        p.join(timeout=5.0)

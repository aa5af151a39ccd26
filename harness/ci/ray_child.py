"""The process a Ray actor flies its runs in (:data:`harness.ci.ray_pool.RAY_CLEAN_PROCESS`).

A Ray worker process is heavy: Ray's own modules, threads and heap, under which the same run took 6-8 % more
CPU than in a plain process when both cores were busy (measured: :mod:`harness.ci.ray_pool`). So each actor
starts this process once, a plain Python that never imports Ray, warms it up, and hands it its batches.

    python -m harness.ci.ray_child ACTOR_PID

Protocol, on its stdin and stdout (anything the runs print goes to stderr, never into the protocol): the
messages of :class:`multiprocessing.connection.Connection` (a length and a pickle each). In: the warm-up function (or None), then
``(call, fn, batch)`` per batch. Out: ``(wall_s, cpu_s)`` of the warm-up (or the exception it raised, and the
process ends), then per batch ``(results, stats)``
as :meth:`harness.ci.ray_pool._Worker.run` returns them. It dies with the actor (``PR_SET_PDEATHSIG``), leaves
Ctrl-C to the driver, and exits at the end of its input.
"""

from __future__ import annotations

import os
import sys
import time
from multiprocessing.connection import Connection
from typing import Any


def pipes(read_fd: int, write_fd: int) -> tuple[Connection, Connection]:
    """One-way connections on copies of a pipe's two ends: (to read from, to write to)."""
    return Connection(os.dup(read_fd), writable=False), Connection(os.dup(write_fd), readable=False)


def warm(warm_up: Any) -> tuple[float, float]:
    """``warm_up()`` (if any), then ``gc.freeze()`` of what it built (never collected again: the collector skips
    it in every run); the wall and CPU seconds this took here."""
    import gc

    t0, c0 = time.perf_counter(), time.process_time()
    if warm_up is not None:
        warm_up()
    gc.freeze()
    return time.perf_counter() - t0, time.process_time() - c0


def run_batch(call: Any, fn: Any, batch: list) -> tuple[list, dict[str, float]]:
    """``call(fn, i, job)`` for each ``(i, job)`` of the batch, and what it cost in this process: wall and CPU
    seconds (``thread_cpu_s``: the runs' thread alone) and the resident memory after it (MB)."""
    from harness.ci.executor import _rss_mb

    t0, c0, tc0 = time.perf_counter(), time.process_time(), time.thread_time()
    out = [call(fn, i, job) for i, job in batch]
    return out, {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                 "thread_cpu_s": time.thread_time() - tc0, "rss_mb": _rss_mb()}


def main(argv: list[str]) -> int:
    actor = int(argv[0])
    inp, out = pipes(0, 1)
    os.dup2(2, 1)  # print() and friends: to stderr (the actor's log), not into the protocol
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    from harness.sim.procs import one_blas_thread, worker_init

    one_blas_thread()  # before numpy loads
    worker_init(actor)  # dies with the actor, leaves Ctrl-C to the driver
    try:
        took = warm(inp.recv())
    except Exception as exc:  # the warm-up failed: the actor raises it as its own
        out.send(exc)
        return 1
    out.send(took)
    while True:
        try:
            call, fn, batch = inp.recv()
        except EOFError:
            return 0
        out.send(run_batch(call, fn, batch))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

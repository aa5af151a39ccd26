"""Run independent jobs on a local process pool or on a Ray cluster, through one code path.

``run_jobs(fn, jobs, executor="local"|"ray", workers=N)`` returns results in
job order whatever order they finish in, so a summary does not depend on the
number of workers. ``jobs`` may be any iterable, a generator included: it is
consumed lazily, with at most a few jobs per worker in flight, so a
10,000-run suite never holds 10,000 jobs. With ``collect=False`` nothing is
kept either: each result goes to ``on_result(index, result)`` as it comes in
and is dropped (a caller that streams results to disk keeps memory flat). ``fn`` must be a module-level function (picklable) that
takes one job and returns a picklable result; it should catch its own
expected failures and return them as data, so one bad job does not take the
others down. Unexpected exceptions are returned as :class:`JobError`.
``warm_up`` is run once per worker before its first job (the pool's
initializer; a Ray actor's constructor), so that start-up stays out of the
runs. Ray runs on long-lived actors fed batches (:mod:`harness.ci.ray_pool`).

Ctrl-C (and SIGTERM, which the CLI turns into it) stops the work within
about a second: the pool's workers ignore SIGINT and are killed by the
parent, jobs not started are dropped, and :class:`JobsInterrupted` carries
the results that had come in. Workers die with the parent on any signal,
SIGKILL included (:mod:`harness.sim.procs`). On Ray the actors are killed and
a Ray instance started here is shut down (a cluster given by address keeps
running).
"""

from __future__ import annotations

import itertools
import os
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator

from harness.sim.procs import kill_pool, worker_init

IN_FLIGHT_PER_WORKER = 2  # jobs submitted ahead per worker: enough to keep it busy, few enough to stay lazy


@dataclass(frozen=True)
class JobError:
    """A job that raised: the exception's one-line message and the traceback text (for logs only)."""

    index: int
    message: str
    traceback: str


class JobsInterrupted(KeyboardInterrupt):
    """The work was interrupted. ``results``: in job order, None where a job had not finished (empty when the
    caller asked for ``collect=False``); ``finished``: how many jobs had finished."""

    def __init__(self, results: list[Any], finished: int, total: int | None) -> None:
        of = f" of {total}" if total is not None else ""
        super().__init__(f"interrupted after {finished}{of} jobs")
        self.results, self.finished, self.total = results, finished, total


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def _call(fn: Callable[[Any], Any], index: int, job: Any) -> tuple[int, Any]:
    try:
        return index, fn(job)
    except Exception as exc:  # reported as data; the caller decides what it means
        return index, JobError(index, f"{type(exc).__name__}: {exc}".splitlines()[0], traceback.format_exc())


def run_jobs(
    fn: Callable[[Any], Any],
    jobs: Iterable[Any],
    executor: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    on_result: Callable[[int, Any], None] | None = None,
    total: int | None = None,
    collect: bool = True,
    warm_up: Callable[[], None] | None = None,
) -> list[Any]:
    """Results in job order (``collect=False``: an empty list). ``on_result(index, result)`` is called in the
    parent as each job finishes (progress is the caller's: :mod:`harness.ci.progress`). ``total``: the number
    of jobs, when ``jobs`` has no ``len``. ``warm_up``: a module-level function called once in each worker before its first job (the pool's
    initializer, a Ray actor's constructor; in this process when the jobs run here, on one worker), so that
    per-process start-up (imports, the planner build) is not paid inside a run, e.g.
    :func:`harness.ci.warm.warm_up`."""
    if executor not in ("local", "ray"):
        raise ValueError(f"unknown executor {executor!r} (expected 'local' or 'ray')")
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if total is None and hasattr(jobs, "__len__"):
        total = len(jobs)  # type: ignore[arg-type]
    results: list[Any] = []
    finished = 0
    it: Iterator[tuple[int, Any]] = iter(enumerate(jobs))
    first = next(it, None)
    if first is None:
        return results
    it = itertools.chain([first], it)

    def done(i: int, r: Any) -> None:
        nonlocal finished
        finished += 1
        if collect:
            if i >= len(results):
                results.extend([None] * (i + 1 - len(results)))
            results[i] = r
        if on_result:
            on_result(i, r)

    try:
        if executor == "ray":
            from .ray_pool import run_on_ray

            run_on_ray(_call, fn, it, ray_address, workers if total is None else min(workers, total), done, warm_up,
                       total)
        elif workers == 1 or total == 1:
            if warm_up is not None:
                warm_up()
            for i, job in it:
                done(*_call(fn, i, job))
        else:
            _run_pool(fn, it, workers if total is None else min(workers, total), done, warm_up)
    except KeyboardInterrupt:
        raise JobsInterrupted(_padded(results, total, collect), finished, total) from None
    return _padded(results, total, collect)


def _padded(results: list[Any], total: int | None, collect: bool) -> list[Any]:
    if collect and total is not None and len(results) < total:
        results.extend([None] * (total - len(results)))
    return results


def _run_pool(fn: Callable[[Any], Any], jobs: Iterator[tuple[int, Any]], workers: int,
              done: Callable[[int, Any], None], warm_up: Callable[[], None] | None = None) -> None:
    pool = ProcessPoolExecutor(max_workers=workers, initializer=worker_init, initargs=(os.getpid(), warm_up))
    try:
        pending = {pool.submit(_call, fn, i, job) for i, job in itertools.islice(jobs, IN_FLIGHT_PER_WORKER * workers)}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                done(*fut.result())
            for i, job in itertools.islice(jobs, len(finished)):
                pending.add(pool.submit(_call, fn, i, job))
    except BaseException:
        kill_pool(pool)
        raise
    pool.shutdown()



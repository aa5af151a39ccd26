"""Run independent jobs on a local process pool or on a Ray cluster, through one code path.

``run_jobs(fn, jobs, executor="local"|"ray", workers=N)`` returns results in
job order whatever order they finish in, so a summary does not depend on the
number of workers. ``fn`` must be a module-level function (picklable) that
takes one job and returns a picklable result; it should catch its own
expected failures and return them as data, so one bad job does not take the
others down. Unexpected exceptions are returned as :class:`JobError`.

Ctrl-C (and SIGTERM, which the CLI turns into it) stops the work within
about a second: the pool's workers ignore SIGINT and are killed by the
parent, jobs not started are dropped, and :class:`JobsInterrupted` carries
the results that had come in. Workers die with the parent on any signal,
SIGKILL included (:mod:`harness.sim.procs`).
"""

from __future__ import annotations

import os
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from harness.sim.procs import kill_pool, worker_init
from dataclasses import dataclass
from typing import Any, Callable, Sequence


@dataclass(frozen=True)
class JobError:
    """A job that raised: the exception's one-line message and the traceback text (for logs only)."""

    index: int
    message: str
    traceback: str


class JobsInterrupted(KeyboardInterrupt):
    """The work was interrupted; ``results`` is in job order, None where a job had not finished."""

    def __init__(self, results: list[Any]) -> None:
        super().__init__(f"interrupted after {sum(r is not None for r in results)} of {len(results)} jobs")
        self.results = results


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def _call(fn: Callable[[Any], Any], index: int, job: Any) -> tuple[int, Any]:
    try:
        return index, fn(job)
    except Exception as exc:  # reported as data; the caller decides what it means
        return index, JobError(index, f"{type(exc).__name__}: {exc}".splitlines()[0], traceback.format_exc())


def _progress(total: int, label: str, enabled: bool):
    if not enabled:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    prog = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    transient=False)
    prog.start()
    task = prog.add_task(label, total=total)
    return prog, task


def run_jobs(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    executor: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    label: str = "running",
    on_result: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """Results in job order. ``on_result(index, result)`` is called as each finishes (in the parent)."""
    if executor not in ("local", "ray"):
        raise ValueError(f"unknown executor {executor!r} (expected 'local' or 'ray')")
    n = len(jobs)
    results: list[Any] = [None] * n
    if n == 0:
        return results
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    bar = _progress(n, label, progress)

    def done(i: int, r: Any) -> None:
        results[i] = r
        if on_result:
            on_result(i, r)
        if bar:
            bar[0].advance(bar[1])

    try:
        if executor == "ray":
            _run_ray(fn, jobs, ray_address, workers, done)
        elif workers == 1:
            for i, job in enumerate(jobs):
                done(*_call(fn, i, job))
        else:
            _run_pool(fn, jobs, min(workers, n), done)
    except KeyboardInterrupt:
        raise JobsInterrupted(results) from None
    finally:
        if bar:
            bar[0].stop()
    return results


def _run_pool(fn: Callable[[Any], Any], jobs: Sequence[Any], workers: int,
              done: Callable[[int, Any], None]) -> None:
    pool = ProcessPoolExecutor(max_workers=workers, initializer=worker_init, initargs=(os.getpid(),))
    try:
        pending = {pool.submit(_call, fn, i, job) for i, job in enumerate(jobs)}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                done(*fut.result())
    except BaseException:
        kill_pool(pool)
        raise
    pool.shutdown()


def _run_ray(fn: Callable[[Any], Any], jobs: Sequence[Any], address: str | None, workers: int,
             done: Callable[[int, Any], None]) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("the ray executor needs Ray: pip install 'heliturn[ray]'") from None
    started_here = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False, "include_dashboard": False}
        if address:
            kw["address"] = address
        else:
            kw["num_cpus"] = workers
        ray.init(**kw)
        started_here = True
    try:
        remote = ray.remote(num_cpus=1)(_call)
        refs = {remote.remote(fn, i, job): i for i, job in enumerate(jobs)}
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    done(*ray.get(ref))
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
    finally:
        if started_here:
            ray.shutdown()

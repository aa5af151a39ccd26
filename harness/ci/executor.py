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
runs; one marked ``inherited_by_forks`` (:func:`harness.ci.warm.warm_up`) is run once in this process
before the local pool forks, so that its workers and their replacements start warm. Ray runs on long-lived actors fed batches (:mod:`harness.ci.ray_pool`). The local
pool's workers are forked processes that are replaced after
:data:`RECYCLE_AFTER_JOBS` jobs (or above :data:`RECYCLE_ABOVE_RSS_MB`), so that
a worker's memory does not grow with the run count; Ray's actors are replaced
by fresh ones on the same limits, between their batches.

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
import multiprocessing
import os
import traceback
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait as connection_wait
from typing import Any, Callable, Iterable, Iterator

from harness.sim.procs import worker_init

IN_FLIGHT_PER_WORKER = 2  # jobs submitted ahead per worker: enough to keep it busy, few enough to stay lazy
RECYCLE_AFTER_JOBS = 50  # a local pool worker is replaced after this many jobs (None: never)
RECYCLE_ABOVE_RSS_MB = 600.0  # ... or as soon as its resident memory exceeds this (None: no limit)
RETIRE_WAIT_S = 10.0  # a retired worker that has not exited by then is killed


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
    recycle_after: int | None = RECYCLE_AFTER_JOBS,
    recycle_rss_mb: float | None = RECYCLE_ABOVE_RSS_MB,
) -> list[Any]:
    """Results in job order (``collect=False``: an empty list). ``on_result(index, result)`` is called in the
    parent as each job finishes (progress is the caller's: :mod:`harness.ci.progress`). ``total``: the number
    of jobs, when ``jobs`` has no ``len``. ``warm_up``: a module-level function called once in each worker before its first job (the pool's
    initializer, a Ray actor's constructor; in this process when the jobs run here, on one worker), so that
    per-process start-up (imports, the planner build) is not paid inside a run, e.g.
    :func:`harness.ci.warm.warm_up`. ``recycle_after``, ``recycle_rss_mb``: a local pool worker or a Ray actor
    is replaced (and warmed up again) after that many jobs or above that RSS, so memory a run leaves behind in
    native code stays bounded (None: never); on one worker the jobs run in this process and are not
    recycled."""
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
                       total, recycle_after, recycle_rss_mb)
        elif workers == 1 or total == 1:
            if warm_up is not None:
                warm_up()
            for i, job in it:
                done(*_call(fn, i, job))
        else:
            _run_pool(fn, it, workers if total is None else min(workers, total), done, warm_up, recycle_after,
                      recycle_rss_mb, total)
    except KeyboardInterrupt:
        raise JobsInterrupted(_padded(results, total, collect), finished, total) from None
    return _padded(results, total, collect)


def _padded(results: list[Any], total: int | None, collect: bool) -> list[Any]:
    if collect and total is not None and len(results) < total:
        results.extend([None] * (total - len(results)))
    return results


@dataclass(eq=False)  # hashed by identity (the wait loop keeps a set of ready workers)
class _Worker:
    """One forked worker of :func:`_run_pool`: its process, its end of the pipe, the jobs sent to it and not
    answered (job index -> job), how many it was sent in all, and its resident memory after its last job."""

    proc: Any
    conn: Connection
    in_flight: dict[int, Any] = field(default_factory=dict)
    sent: int = 0
    rss_mb: float = 0.0
    retiring: bool = False


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):  # not Linux
        return 0.0


def _worker_main(conn: Connection, parent_pid: int, warm_up: Callable[[], None] | None,
                 fn: Callable[[Any], Any], others: list[Connection]) -> None:
    """A pool worker: die with the parent, warm up, then answer ``(index, job)`` messages with
    ``(index, result, rss_mb)`` until it receives None."""
    for c in others:  # the parent's ends of the other workers' pipes, inherited by the fork
        c.close()
    try:
        worker_init(parent_pid, warm_up)
    except Exception as exc:  # the pool cannot work: say why, instead of failing every job one fork at a time
        conn.send((None, f"{type(exc).__name__}: {exc}".splitlines()[0], 0.0))
        return
    while True:
        msg = conn.recv()
        if msg is None:
            return
        i, r = _call(fn, *msg)
        try:
            conn.send((i, r, _rss_mb()))
        except Exception as exc:  # a result that does not pickle is the job's error, not the pool's
            conn.send((i, JobError(i, f"result not picklable: {type(exc).__name__}: {exc}".splitlines()[0],
                                   traceback.format_exc()), _rss_mb()))


def _run_pool(fn: Callable[[Any], Any], jobs: Iterator[tuple[int, Any]], workers: int,
              done: Callable[[int, Any], None], warm_up: Callable[[], None] | None = None,
              recycle_after: int | None = RECYCLE_AFTER_JOBS,
              recycle_rss_mb: float | None = RECYCLE_ABOVE_RSS_MB, total: int | None = None) -> None:
    """Run ``jobs`` on ``workers`` forked processes (a :class:`LocalPool` for these jobs only)."""
    with LocalPool(fn, workers, warm_up, recycle_after, recycle_rss_mb) as pool:
        pool.run(jobs, done, total)


class LocalPool:
    """``workers`` forked processes that run ``fn``, at most :data:`IN_FLIGHT_PER_WORKER` jobs per worker in flight.

    :meth:`run` may be called more than once: the workers (and what they warmed up) stay between the calls
    until :meth:`close` (or the end of a ``with`` block; an exception there kills them at once).
    A worker is replaced by a fresh fork (its ``warm_up`` paid again) once it has been sent ``recycle_after``
    jobs or its RSS went above ``recycle_rss_mb`` after a job: memory that a run leaves behind in native
    code (rerun 0.46 keeps each recording's blueprint stream, ~1.4 MB a kept ``.rrd``) then stays bounded.
    A worker that dies (a crash, the OOM killer) turns its unanswered jobs into :class:`JobError` and is
    replaced.
    Python 3.11's ``ProcessPoolExecutor(max_tasks_per_child=...)`` refuses the fork context, hence this pool.
    """

    def __init__(self, fn: Callable[[Any], Any], workers: int, warm_up: Callable[[], None] | None = None,
                 recycle_after: int | None = RECYCLE_AFTER_JOBS,
                 recycle_rss_mb: float | None = RECYCLE_ABOVE_RSS_MB) -> None:
        self.fn, self.workers, self.warm_up = fn, workers, warm_up
        self.recycle_after, self.recycle_rss_mb = recycle_after, recycle_rss_mb
        self._ctx = multiprocessing.get_context("fork")
        self._parent = os.getpid()
        self._pool: list[_Worker] = []
        self.started = 0  # worker processes forked so far (replacements included)
        self._parent_warm = False

    def __enter__(self) -> "LocalPool":
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        self.close(kill=exc_type is not None)

    def _warm_parent(self) -> None:
        """Before the first fork: a ``warm_up`` marked ``inherited_by_forks`` (what it loads, a fork inherits, and
        a second call in a warm process returns at once: :func:`harness.ci.warm.warm_up`) is run here once, so
        that every worker, each replacement of a recycled one included, is forked warm."""
        if self._parent_warm or not getattr(self.warm_up, "inherited_by_forks", False):
            return
        try:
            self.warm_up()  # type: ignore[misc]
        except Exception as exc:  # as a worker's would: one error, no worker started
            raise RuntimeError(f"a pool worker's warm-up failed: {type(exc).__name__}: {exc}".splitlines()[0]) \
                from exc
        self._parent_warm = True

    def _start(self) -> None:
        self._warm_parent()
        parent_end, child_end = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, daemon=True,
                                 args=(child_end, self._parent, self.warm_up, self.fn,
                                       [w.conn for w in self._pool] + [parent_end]))
        proc.start()
        child_end.close()
        self._pool.append(_Worker(proc, parent_end))
        self.started += 1

    def run(self, jobs: Iterator[tuple[int, Any]], done: Callable[[int, Any], None],
            total: int | None = None) -> None:
        """Run ``(index, job)`` pairs, calling ``done(index, result)`` in this process as each finishes.

        ``total``: how many pairs ``jobs`` holds, if known. Then the last jobs (no more than there are workers)
        are not queued behind a running job but each sent to the first worker that is free, so that the end of
        the work does not wait on a job queued behind a slower one while another worker idles."""
        pool = self._pool
        recycle_after, recycle_rss_mb = self.recycle_after, self.recycle_rss_mb
        ahead: list[tuple[int, Any]] = []  # a job taken to learn whether one is left, not yet sent
        taken = 0  # jobs taken from `jobs`

        def pull() -> tuple[int, Any] | None:
            nonlocal taken
            nxt = next(jobs, None)
            taken += nxt is not None
            return nxt

        def take() -> tuple[int, Any] | None:
            return ahead.pop() if ahead else pull()

        def jobs_left() -> bool:
            if not ahead:
                nxt = pull()
                if nxt is None:
                    return False
                ahead.append(nxt)
            return True

        def unsent() -> int:  # with total: jobs not yet sent
            return total - taken + len(ahead)  # type: ignore[operator]

        def near_the_end() -> bool:  # no more jobs left to send than workers to run them
            return total is not None and unsent() <= len(pool)

        def feed(w: _Worker, up_to: int = IN_FLIGHT_PER_WORKER) -> None:
            while not w.retiring and len(w.in_flight) < up_to:
                if w.in_flight and near_the_end():
                    return
                nxt = take()
                if nxt is None:
                    return
                w.in_flight[nxt[0]] = nxt[1]
                try:
                    w.conn.send(nxt)
                except (BrokenPipeError, ConnectionResetError):  # it died idle: its sentinel reports it below
                    w.retiring = True
                    return
                w.sent += 1
                if recycle_after is not None and w.sent >= recycle_after:
                    w.retiring = True

        def retire(w: _Worker, died: bool) -> None:
            pool.remove(w)
            if not died:
                w.conn.send(None)
            w.proc.join(timeout=RETIRE_WAIT_S)
            _kill_workers([w.proc])
            w.conn.close()
            # a replacement only when there is work for it that the other workers will not take (near the end,
            # each of the last jobs goes to the first worker that is free)
            if jobs_left() and (total is None or unsent() > sum(not o.retiring for o in pool)):
                self._start()

        try:
            if jobs_left():  # workers retired at the end of an earlier run were not replaced then
                while len(pool) < self.workers:
                    self._start()
            while True:
                for level in range(1, IN_FLIGHT_PER_WORKER + 1):  # a job for every idle worker before a queued one
                    for w in list(pool):
                        feed(w, level)
                busy = [w for w in pool if w.in_flight]
                if not busy:
                    break
                by_handle: dict[Any, _Worker] = {}
                for w in busy:
                    by_handle[w.conn] = by_handle[w.proc.sentinel] = w
                ready = {by_handle[h] for h in connection_wait(list(by_handle))}
                for w in ready:
                    died = False
                    while w.in_flight and (w.conn.poll() or not w.proc.is_alive()):
                        try:
                            i, r, w.rss_mb = w.conn.recv()
                        except (EOFError, OSError):
                            died = True
                            break
                        if i is None:
                            raise RuntimeError(f"a pool worker's warm-up failed: {r}")
                        del w.in_flight[i]
                        if recycle_rss_mb is not None and w.rss_mb > recycle_rss_mb:
                            w.retiring = True
                        feed(w)  # its next job before this process spends time on the result
                        done(i, r)
                    if died or not w.proc.is_alive():
                        w.proc.join(timeout=5.0)
                        for i in sorted(w.in_flight):
                            done(i, JobError(i, f"the worker process died (exit code {w.proc.exitcode})", ""))
                        w.in_flight.clear()
                        retire(w, died=True)
                    elif w.retiring and not w.in_flight:
                        retire(w, died=False)
        except BaseException:  # also on Ctrl-C: kill what is left at once, a running job is not waited for
            self.close(kill=True)
            raise

    def close(self, kill: bool = False) -> None:
        """Let the workers exit (``kill``: kill them now) and reap them."""
        pool = self._pool
        try:
            if not kill:
                for w in pool:  # all done: let the workers exit
                    try:
                        w.conn.send(None)
                    except OSError:  # one that died idle
                        pass
                for w in pool:
                    w.proc.join(timeout=RETIRE_WAIT_S)
        finally:
            _kill_workers([w.proc for w in pool])
            for w in pool:
                w.conn.close()
            pool.clear()


def _kill_workers(procs: list[Any]) -> None:
    """Kill workers now (a running job is not waited for) and reap them."""
    for p in procs:
        if p.is_alive():
            p.kill()
    for p in procs:
        p.join(timeout=5.0)

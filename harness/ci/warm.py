"""Per-worker start-up, paid once per worker process instead of inside its first run.

:func:`warm_up` is what :func:`harness.ci.executor.run_jobs` is handed as
``warm_up`` for scenario runs: a Ray actor calls it from its constructor; the local pool calls it once in
its own process before it forks the first worker (``warm_up.inherited_by_forks``), so that every worker,
the ones that replace recycled workers included, starts warm and its own call returns at once. It imports
the modules a run needs and hands the rest to :func:`harness.sim.flight.warm_up`: the planner of the
default aircraft built into the process-wide cache that :func:`harness.sim.flight.plan_for` reads, a first
JSBSim load and the compiled kernels (numba's disk cache).

Measured here (fresh process, benchmarks/parallel.py): the imports take about
1 s and the planner build about 0.2 s; without this, a fresh process's first
run took about 0.6 s longer than the next ones (a run: about 0.55 s).

BLAS threads: the heliturn CLI sets one BLAS/OpenMP thread per process before
numpy loads (:func:`harness.sim.procs.one_blas_thread`); on a quiet 2-core host that took 2 workers
from 3.07 to 3.48 runs/s (benchmarks/parallel.py). Workers inherit it.
"""

from __future__ import annotations

_warm = False  # this process, or the one it was forked from, has warmed up


def warm_up() -> None:
    """Import, build and cache what every run of the default aircraft needs, in this process (once: a second
    call, or a call in a process forked from one that warmed up, returns at once)."""
    global _warm
    if _warm:
        return
    from aircraft import DEFAULT_AIRCRAFT

    import harness.ci.regress  # noqa: F401  (the job function's module and everything a run imports)
    from harness.sim import flight

    # run_flight's lazy imports, the planner's NLP, a first JSBSim load, every compiled kernel (numba's disk
    # cache; compiled the first time on a machine)
    flight.warm_up(DEFAULT_AIRCRAFT)
    _warm = True


# what warm_up loads is inherited by a fork: the local pool runs it in its own process before forking
warm_up.inherited_by_forks = True  # type: ignore[attr-defined]

"""The local pool and Ray run the same jobs to the same results, in job order."""

from __future__ import annotations

import os

import pytest

from harness.ci.executor import JobError, run_jobs


def square_or_fail(x: int) -> int:
    if x == 3:
        raise ValueError("three is bad")
    return x * x


@pytest.mark.parametrize("workers", [1, 2])
def test_local_pool_results_in_order(workers):
    out = run_jobs(square_or_fail, list(range(6)), workers=workers)
    assert out[:3] == [0, 1, 4] and out[4:] == [16, 25]
    assert isinstance(out[3], JobError) and out[3].message == "ValueError: three is bad"


def test_bad_executor_and_workers():
    with pytest.raises(ValueError, match="unknown executor 'slurm'"):
        run_jobs(square_or_fail, [1], executor="slurm")
    with pytest.raises(ValueError, match="--workers must be >= 1"):
        run_jobs(square_or_fail, [1], workers=0)


@pytest.mark.slow
def test_ray_matches_local():
    pytest.importorskip("ray")
    local = run_jobs(square_or_fail, list(range(6)), workers=2)
    remote = run_jobs(square_or_fail, list(range(6)), executor="ray", workers=2)
    assert [r if not isinstance(r, JobError) else r.message for r in remote] == \
        [r if not isinstance(r, JobError) else r.message for r in local]


def _interrupted_at_two(job: int) -> int:
    if job == 2:
        raise KeyboardInterrupt
    return job * 10


def test_an_interrupt_stops_the_jobs_and_keeps_what_finished():
    """Ctrl-C is not a failed job that the next one follows: the work stops, the finished results come out."""
    from harness.ci.executor import JobsInterrupted

    with pytest.raises(JobsInterrupted) as info:
        run_jobs(_interrupted_at_two, list(range(6)), workers=1)
    assert info.value.results == [0, 10, None, None, None, None]
    assert isinstance(info.value, KeyboardInterrupt)  # whoever does not handle it still stops


def _identity(x):
    return x


@pytest.mark.parametrize("workers", [1, 2])
def test_jobs_from_a_generator_are_taken_lazily(workers):
    taken = []

    def gen():
        for i in range(50):
            taken.append(i)
            yield i

    seen = []

    def on_result(i, r):
        # jobs read from the generator but not finished: at most a few per worker
        seen.append(len(taken) - len(seen))

    out = run_jobs(_identity, gen(), workers=workers, on_result=on_result, collect=False)
    assert out == []
    assert len(taken) == 50
    assert max(seen) <= 2 * workers + 1


def test_collect_keeps_job_order_from_a_generator():
    assert run_jobs(_identity, (i for i in range(7)), workers=2, total=7) == list(range(7))


_WARM_UPS = 0  # per process: how many times _count_warm_up ran in it


def _count_warm_up() -> None:
    global _WARM_UPS
    _WARM_UPS += 1


def _pid_and_warm_ups(x: int) -> tuple[int, int, int]:
    import os

    return x, os.getpid(), _WARM_UPS


@pytest.mark.parametrize("workers", [1, 2])
def test_warm_up_runs_once_in_each_worker_before_its_jobs(workers):
    global _WARM_UPS
    _WARM_UPS = 0
    out = run_jobs(_pid_and_warm_ups, list(range(12)), workers=workers, warm_up=_count_warm_up)
    assert [x for x, _, _ in out] == list(range(12))
    assert all(n == 1 for _, _, n in out)  # warmed before the first job, and not again for the next ones
    assert 1 <= len({pid for _, pid, _ in out}) <= workers


def test_warm_up_is_optional_and_not_called_without_jobs():
    global _WARM_UPS
    _WARM_UPS = 0
    assert run_jobs(_pid_and_warm_ups, [], workers=1, warm_up=_count_warm_up) == []
    assert _WARM_UPS == 0
    assert [n for _, _, n in run_jobs(_pid_and_warm_ups, [1, 2], workers=1)] == [0, 0]


def test_scenario_warm_up_builds_the_planner_that_runs_use():
    """harness.ci.warm.warm_up builds the default aircraft's planner in the process-wide cache that a run's
    plan_for reads, so a warm worker's first run does not build one."""
    from aircraft import DEFAULT_AIRCRAFT
    from planner import get_planner, load_envelope

    from harness.ci.warm import warm_up
    from harness.sim.flight import FlightConfig

    warm_up()
    built = get_planner(load_envelope(DEFAULT_AIRCRAFT), FlightConfig().nodes)
    warm_up()
    assert get_planner(load_envelope(DEFAULT_AIRCRAFT), FlightConfig().nodes) is built


def test_ray_batches_shrink_to_one_at_the_end():
    from harness.ci.ray_pool import RAY_BATCH_MAX, _batch_size

    assert _batch_size(10_000, 2) == RAY_BATCH_MAX
    assert _batch_size(3, 2) == 1 and _batch_size(0, 2) == 1
    sizes, left = [], 200
    while left:
        n = min(left, _batch_size(left, 2))
        sizes.append(n)
        left -= n
    assert sum(sizes) == 200 and sizes[-8:] == [1] * 8 and max(sizes) <= RAY_BATCH_MAX


@pytest.mark.slow
def test_ray_actors_warm_up_once_and_take_jobs_lazily():
    pytest.importorskip("ray")
    global _WARM_UPS
    _WARM_UPS = 0
    out = run_jobs(_pid_and_warm_ups, list(range(20)), executor="ray", workers=2,
                   warm_up=_count_warm_up)
    assert [x for x, _, _ in out] == list(range(20))
    assert all(n == 1 for _, _, n in out)  # each actor warmed once, in its constructor
    pids = {pid for _, pid, _ in out}
    assert len(pids) == 2 and os.getpid() not in pids  # long-lived actors, not one process per job

    from harness.ci.ray_pool import RAY_BATCH_MAX

    taken, seen = [], []

    def gen():
        for i in range(30):
            taken.append(i)
            yield i

    run_jobs(_identity, gen(), executor="ray", workers=2, collect=False,
             on_result=lambda i, r: seen.append(len(taken) - len(seen)))
    assert len(taken) == 30 and max(seen) <= 2 * RAY_BATCH_MAX + 1


def test_a_local_pool_keeps_its_workers_between_runs():
    import os

    from harness.ci.executor import LocalPool

    global _WARM_UPS
    _WARM_UPS = 0
    got: dict[int, tuple] = {}
    with LocalPool(_pid_and_warm_ups, 2, _count_warm_up, recycle_after=None, recycle_rss_mb=None) as pool:
        pool.run(iter(enumerate(range(6))), got.__setitem__, 6)
        first = {pid for _, pid, _ in got.values()}
        got.clear()
        pool.run(iter(enumerate(range(10, 16))), got.__setitem__)
        assert [got[i][0] for i in range(6)] == list(range(10, 16))
        assert {pid for _, pid, _ in got.values()} <= first and len(first) == 2  # the same two processes
        assert all(n == 1 for _, _, n in got.values())  # warmed up once each, not again for the second run
        assert pool.started == 2
        assert os.getpid() not in first
    import multiprocessing

    assert not multiprocessing.active_children()

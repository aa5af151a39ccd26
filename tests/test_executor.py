"""The local pool and Ray run the same jobs to the same results, in job order."""

from __future__ import annotations

import pytest

from harness.ci.executor import JobError, run_jobs


def square_or_fail(x: int) -> int:
    if x == 3:
        raise ValueError("three is bad")
    return x * x


@pytest.mark.parametrize("workers", [1, 2])
def test_local_pool_results_in_order(workers):
    out = run_jobs(square_or_fail, list(range(6)), workers=workers, progress=False)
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
    local = run_jobs(square_or_fail, list(range(6)), workers=2, progress=False)
    remote = run_jobs(square_or_fail, list(range(6)), executor="ray", workers=2, progress=False)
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
        run_jobs(_interrupted_at_two, list(range(6)), workers=1, progress=False)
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

    out = run_jobs(_identity, gen(), workers=workers, progress=False, on_result=on_result, collect=False)
    assert out == []
    assert len(taken) == 50
    assert max(seen) <= 2 * workers + 1


def test_collect_keeps_job_order_from_a_generator():
    assert run_jobs(_identity, (i for i in range(7)), workers=2, progress=False, total=7) == list(range(7))

"""The local pool replaces its workers after K jobs or above an RSS limit, and survives a worker that dies."""

from __future__ import annotations

import collections
import multiprocessing
import os

import psutil
import pytest

from harness.ci.executor import JobError, JobsInterrupted, run_jobs

import tests.test_executor as shared
from tests.test_executor import _count_warm_up, _pid_and_warm_ups  # (job, worker pid, warm-ups in that worker)


def _live_children() -> list[psutil.Process]:
    return [p for p in psutil.Process().children(recursive=True)
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


@pytest.mark.parametrize("after", [1, 3, 5])
def test_workers_are_replaced_after_k_jobs_each_warmed_once(after):
    shared._WARM_UPS = 0  # the count the forked workers start from
    out = run_jobs(_pid_and_warm_ups, list(range(23)), workers=2, warm_up=_count_warm_up, recycle_after=after)
    assert [x for x, _, _ in out] == list(range(23))
    per_pid = collections.Counter(pid for _, pid, _ in out)
    assert max(per_pid.values()) <= after
    assert len(per_pid) >= -(-23 // after)  # at least ceil(23 / K) processes did the work
    assert os.getpid() not in per_pid
    assert all(n == 1 for _, _, n in out)  # every replacement warmed up once, before its first job
    assert not _live_children()


def test_without_recycling_two_workers_do_everything():
    out = run_jobs(_pid_and_warm_ups, list(range(30)), workers=2, recycle_after=None, recycle_rss_mb=None)
    assert [x for x, _, _ in out] == list(range(30))
    assert len({pid for _, pid, _ in out}) == 2


def test_a_worker_above_the_rss_limit_is_replaced():
    # every process is above 1 MB: each worker is retired after its first answer, and finishes only the one
    # further job it had already been sent
    out = run_jobs(_pid_and_warm_ups, list(range(12)), workers=2, recycle_after=None, recycle_rss_mb=1.0)
    assert [x for x, _, _ in out] == list(range(12))
    per_pid = collections.Counter(pid for _, pid, _ in out)
    assert max(per_pid.values()) <= 2 and len(per_pid) >= 6


def _die_at_five(x: int) -> int:
    if x == 5:
        os._exit(7)  # a crash in native code, or the OOM killer, as the parent sees it
    return x * 10


def test_a_worker_that_dies_fails_its_jobs_and_is_replaced():
    out = run_jobs(_die_at_five, list(range(16)), workers=2)
    assert isinstance(out[5], JobError) and "worker process died (exit code 7)" in out[5].message
    errors = [i for i, r in enumerate(out) if isinstance(r, JobError)]
    # the job it had queued behind job 5 (at most one) goes with it; every other job ran
    assert 5 in errors and len(errors) <= 2
    assert all(out[i] == i * 10 for i in range(16) if i not in errors)
    assert not _live_children()


def _slow_identity(x: int) -> int:
    import time

    time.sleep(0.05)
    return x


def test_an_interrupt_in_the_parent_kills_the_workers_and_keeps_the_results():
    seen = []

    def on_result(i, r):
        seen.append(i)
        if len(seen) == 4:
            raise KeyboardInterrupt

    with pytest.raises(JobsInterrupted) as info:
        run_jobs(_slow_identity, list(range(40)), workers=2, on_result=on_result, recycle_after=3)
    assert info.value.finished == 4
    assert sorted(i for i, r in enumerate(info.value.results) if r is not None) == sorted(seen)
    assert not _live_children()
    assert not multiprocessing.active_children()


_WARM_LOG: str | None = None  # a file each warm-up appends its pid to (set before the pool forks)


def _log_warm_up() -> None:
    with open(_WARM_LOG, "a") as fh:
        fh.write(f"{os.getpid()}\n")


def test_no_replacement_is_started_when_no_job_is_left(tmp_path):
    global _WARM_LOG
    _WARM_LOG = str(tmp_path / "warm.log")
    out = run_jobs(_pid_and_warm_ups, list(range(4)), workers=2, warm_up=_log_warm_up, recycle_after=2)
    assert [x for x, _, _ in out] == list(range(4))
    started = (tmp_path / "warm.log").read_text().split()
    assert len(started) == 2 and set(map(int, started)) == {pid for _, pid, _ in out}


def _failing_warm_up() -> None:
    raise OSError("no JSBSim model here")


def test_a_warm_up_that_fails_stops_the_pool_in_one_error():
    with pytest.raises(RuntimeError, match="a pool worker's warm-up failed: OSError: no JSBSim model here"):
        run_jobs(_pid_and_warm_ups, list(range(50)), workers=2, warm_up=_failing_warm_up)
    assert not _live_children()


def _write_a_recording(path: str) -> str:
    from harness.recording import Recorder

    import rerun as rr

    with Recorder.open(save_path=path) as rec:
        rec._log("runs/x/series/bank_deg/truth", rr.Scalars(1.0))  # any entity: close() sends its layout
    return path


def test_workers_write_recordings_while_the_parent_holds_one(tmp_path):
    """A worker forked from a process with an open recording (the demo records while validating) closes its
    own recordings without error: rerun cannot sweep orphaned streams in such a child."""
    from harness.recording import Recorder, verify_rrd

    with Recorder.open(save_path=tmp_path / "parent.rrd"):
        out = run_jobs(_write_a_recording, [str(tmp_path / f"r{i}.rrd") for i in range(4)], workers=2)
    assert not any(isinstance(r, JobError) for r in out), out
    assert all(verify_rrd(p)[0] for p in out)


_PARENT_WARM = False  # set by _warm_once in the process that did the work; a fork inherits it


def _warm_once() -> None:
    """A warm-up whose work a fork inherits: it logs the pid that did the work, once per process image."""
    global _PARENT_WARM
    if _PARENT_WARM:
        return
    with open(_WARM_LOG, "a") as fh:
        fh.write(f"{os.getpid()}\n")
    _PARENT_WARM = True


_warm_once.inherited_by_forks = True


def _pid_and_warm(x: int) -> tuple[int, int, bool]:
    return x, os.getpid(), _PARENT_WARM


def test_an_inherited_warm_up_is_done_once_in_the_parent_and_not_again_in_replacements(tmp_path, monkeypatch):
    global _WARM_LOG
    _WARM_LOG = str(tmp_path / "warm.log")
    monkeypatch.setattr(f"{__name__}._PARENT_WARM", False)
    out = run_jobs(_pid_and_warm, list(range(12)), workers=2, warm_up=_warm_once, recycle_after=2)
    assert [x for x, _, _ in out] == list(range(12))
    assert len({pid for _, pid, _ in out}) >= 6  # recycled: at least 6 workers, each forked warm
    assert all(warm for _, _, warm in out)
    assert (tmp_path / "warm.log").read_text().split() == [str(os.getpid())]  # the work, once, here
    assert not _live_children()


def _failing_inherited_warm_up() -> None:
    raise OSError("no JSBSim model here")


_failing_inherited_warm_up.inherited_by_forks = True


def test_an_inherited_warm_up_that_fails_stops_the_pool_in_one_error_before_any_fork():
    before = len(_live_children())
    with pytest.raises(RuntimeError, match="a pool worker's warm-up failed: OSError: no JSBSim model here"):
        run_jobs(_pid_and_warm_ups, list(range(50)), workers=2, warm_up=_failing_inherited_warm_up)
    assert len(_live_children()) == before == 0


def test_the_scenario_warm_up_is_inherited_by_forks():
    """harness.ci.warm.warm_up is run in the pool's parent (marked inherited_by_forks), and a second call in a
    warm process (a forked worker) does nothing."""
    from harness.ci import warm

    assert warm.warm_up.inherited_by_forks is True
    warm.warm_up()
    assert warm._warm
    from harness.sim import flight

    calls = []
    orig = flight.warm_up
    flight.warm_up = lambda *a, **k: calls.append(a)
    try:
        warm.warm_up()
    finally:
        flight.warm_up = orig
    assert calls == []


def _sleep_for(s: float) -> tuple[float, int]:
    import time

    time.sleep(s)
    return s, os.getpid()


def test_the_last_jobs_go_to_the_worker_that_is_free():
    """With the job count known, the jobs at the end are not queued behind a long one: the short ones all run
    on the other worker while the long one runs."""
    out = run_jobs(_sleep_for, [1.5, 0.05, 0.05, 0.05], workers=2, recycle_after=None)
    pids = [pid for _, pid in out]
    assert pids[1] == pids[2] == pids[3] != pids[0]

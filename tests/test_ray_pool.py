"""What heliturn sets on the Ray it runs on (harness.ci.ray_pool), and the record of where the time went."""

from __future__ import annotations

import logging
import os

import pytest

from harness.ci.executor import run_jobs


def _process_settings(x: int) -> tuple[int, int, str | None, str | None]:
    return x, os.nice(0), os.environ.get("OPENBLAS_NUM_THREADS"), os.environ.get("OMP_NUM_THREADS")


@pytest.mark.slow
def test_actors_run_at_the_pools_priority_with_one_blas_thread_and_the_time_is_logged(monkeypatch, caplog):
    """A Ray instance heliturn starts runs its actors at nice 0 like the local pool's workers (Ray's default is
    15, below every other process on the machine), and each actor sets one BLAS thread itself, even when the
    node it runs on was started without (here: the driver's environment, which the node inherits, has none)."""
    pytest.importorskip("ray")
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with caplog.at_level(logging.DEBUG, logger="harness.ci.ray_pool"):
        out = run_jobs(_process_settings, list(range(10)), executor="ray", workers=2)
    assert [x for x, *_ in out] == list(range(10))
    assert {nice for _, nice, _, _ in out} == {os.nice(0)} == {0}
    assert {blas for _, _, blas, _ in out} == {"1"}
    assert {omp for _, _, _, omp in out} == {"1"}

    records = [r for r in caplog.records if hasattr(r, "ray_phases")]
    assert len(records) == 1
    ph = records[0].ray_phases
    assert ph["started_ray"] is True and ph["init_s"] > 0 and ph["shutdown_s"] > 0
    assert 2 <= ph["batches"] <= 10  # every run in some batch, one batch at least per actor
    assert 0 < ph["run_wall_s"] and 0 <= ph["run_cpu_s"]
    assert len(ph["warm_up"]) == 2 and all(w >= 0 and c >= 0 for w, c in ph["warm_up"])

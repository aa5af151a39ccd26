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


@pytest.mark.slow
@pytest.mark.parametrize("limits", [{"recycle_after": 3}, {"recycle_rss_mb": 1.0}], ids=["after_3", "rss"])
def test_actors_are_replaced_past_either_limit_and_every_run_is_flown_once(monkeypatch, caplog, limits):
    """As the local pool's workers: an actor that has had ``recycle_after`` runs, or whose RSS after a batch is
    above ``recycle_rss_mb`` (every process is above 1 MB: each actor goes after its first batch), is replaced
    between batches by a fresh actor that warms up again; no run is lost or flown twice."""
    pytest.importorskip("ray")
    import collections

    import tests.test_executor as shared

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    shared._WARM_UPS = 0
    calls: list[int] = []
    with caplog.at_level(logging.DEBUG, logger="harness.ci.ray_pool"):
        out = run_jobs(shared._pid_and_warm_ups, list(range(13)), executor="ray", workers=2,
                       warm_up=shared._count_warm_up, on_result=lambda i, r: calls.append(i),
                       **{"recycle_after": None, "recycle_rss_mb": None, **limits})
    assert [x for x, _, _ in out] == list(range(13))
    assert sorted(calls) == list(range(13))  # each result handed back once
    assert all(n == 1 for _, _, n in out)  # every actor warmed up once, before its first run
    per_pid = collections.Counter(pid for _, pid, _ in out)
    ph = next(r.ray_phases for r in caplog.records if hasattr(r, "ray_phases"))
    # every actor that flew reported its warm-up once; each replaced one went (a replacement started ahead
    # may have found no work left: started, never used)
    assert len(per_pid) == len(ph["warm_up"]) == ph["recycled"] + 2 <= ph["actors"]
    if "recycle_after" in limits:
        assert max(per_pid.values()) <= 3 and len(per_pid) >= 5  # ceil(13 / 3) actors at least
        assert ph["prewarmed"] >= 1  # a Ray started here: replacements started while their predecessor flew
    else:
        assert len(per_pid) == ph["batches"] and ph["prewarmed"] == 0  # one batch per actor; RSS: known after it


@pytest.mark.slow
def test_without_limits_two_actors_do_everything(monkeypatch):
    pytest.importorskip("ray")
    import tests.test_executor as shared

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    out = run_jobs(shared._pid_and_warm_ups, list(range(20)), executor="ray", workers=2, recycle_after=None,
                   recycle_rss_mb=None)
    assert [x for x, _, _ in out] == list(range(20)) and len({pid for _, pid, _ in out}) == 2


@pytest.mark.slow
@pytest.mark.parametrize("stubs", [True, False], ids=["agent_stand_ins", "ray_agents"])
def test_a_ray_started_here_has_no_autoscaler_monitor_nor_log_monitor_nor_dashboard_head(monkeypatch, stubs):
    """RAY_NODE_PARAMS reach the node that ray.init starts (Ray's RayParams is patched only while it does), and
    the rest of Ray's processes are there and work: the raylet's two agents, or with RAY_AGENT_STUBS the two
    stand-ins in their place."""
    pytest.importorskip("ray")
    import psutil

    from harness.ci import ray_pool

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(ray_pool, "RAY_AGENT_STUBS", stubs)
    ray = ray_pool.import_ray(None)
    from ray._private import services, utils
    from ray._private.parameter import RayParams

    from ray._private.node import Node

    before, api_before, raylet_before = RayParams.__init__, Node.start_api_server, Node.start_raylet
    process_before, deps_before = services.start_ray_process, utils.get_dashboard_dependency_error
    assert not ray.is_initialized()
    assert ray_pool._init(ray, None, 2) is True
    try:
        assert RayParams.__init__ is before and Node.start_api_server is api_before
        assert Node.start_raylet is raylet_before and services.start_ray_process is process_before
        assert utils.get_dashboard_dependency_error is deps_before
        cmds = []
        for p in psutil.Process().children(recursive=True):
            try:
                cmds.append(p.cmdline() or [p.name()])
            except psutil.Error:
                pass
        lines = [" ".join(c) for c in cmds]
        assert any("raylet" in c for c in lines) and any("gcs_server" in c for c in lines), lines
        assert not [c for c in lines if "log_monitor.py" in c or "autoscaler/_private/monitor.py" in c], lines
        # nor a dashboard head (RAY_NO_DASHBOARD_HEAD)
        assert not [c for c in lines if "dashboard/dashboard.py" in c], lines
        # (the raylet's own command line holds their commands)
        agents = [c for c in cmds if c[0].startswith(("ray::DashboardAgent", "ray::RuntimeEnvAgent"))
                  or any(a.endswith(("dashboard/agent.py", "runtime_env/agent/main.py")) for a in c)]
        stand_ins = [c for c in cmds if ray_pool._AGENT_STUB in c]
        assert (len(agents), len(stand_ins)) == ((0, 2) if stubs else (2, 0)), lines
        assert ray.get(ray.remote(lambda: 7).remote()) == 7
        if not stubs:
            # the runtime-env agent answers on the port written ahead (RAY_AGENT_PORTS_AHEAD): a task with a
            # runtime env of its own runs (with the stand-ins it cannot: nothing heliturn runs has one)
            env_task = ray.remote(lambda: os.environ.get("HELITURN_RAY_TEST"))
            assert ray.get(env_task.options(runtime_env={"env_vars": {"HELITURN_RAY_TEST": "1"}}).remote()) == "1"
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_the_agent_stand_ins_end_with_their_raylet(monkeypatch):
    """A stand-in (RAY_AGENT_STUBS) that outlived its raylet would be left behind: with the raylet killed by
    SIGKILL (none of its own clean-up runs), its two stand-ins exit within a few seconds."""
    pytest.importorskip("ray")
    import signal

    import psutil

    from harness.ci import ray_pool

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(ray_pool, "RAY_AGENT_STUBS", True)
    ray = ray_pool.import_ray(None)
    assert ray_pool._init(ray, None, 2) is True
    try:
        raylet = [p for p in psutil.Process().children(recursive=True) if p.name() == "raylet"]
        assert len(raylet) == 1
        stand_ins = [p for p in raylet[0].children() if ray_pool._AGENT_STUB in p.cmdline()]
        assert len(stand_ins) == 2
        raylet[0].send_signal(signal.SIGKILL)
        _, alive = psutil.wait_procs(stand_ins, timeout=5)
        assert not alive
    finally:
        ray.shutdown()


def test_regress_recycles_ray_actors_on_rss_only_and_pool_workers_after_a_count(monkeypatch, tmp_path):
    """run_suite hands run_jobs the Ray limits (ray_pool.RAY_RECYCLE_AFTER_JOBS: no run count, the RSS limit
    kept) for --executor ray and the pool's for the local pool."""
    from harness.ci import executor as ex
    from harness.ci import ray_pool, regress
    from scenarios import shipped_dir

    seen: dict[str, dict] = {}

    def fake_run_jobs(fn, jobs, executor="local", **kw):
        seen[executor] = kw
        for _ in jobs:
            pass
        return []

    monkeypatch.setattr(regress, "run_jobs", fake_run_jobs)
    sc = regress.load_scenarios([shipped_dir()])[:1]
    for executor in ("local", "ray"):
        regress.run_suite(sc, executor=executor, progress=False, record_dir=str(tmp_path / executor))
    assert ray_pool.RAY_RECYCLE_AFTER_JOBS is None
    assert seen["ray"]["recycle_after"] is None and seen["ray"]["recycle_rss_mb"] == ex.RECYCLE_ABOVE_RSS_MB
    assert seen["local"]["recycle_after"] == ex.RECYCLE_AFTER_JOBS
    assert seen["local"]["recycle_rss_mb"] == ex.RECYCLE_ABOVE_RSS_MB


def test_the_raylet_is_given_the_agent_stand_ins_only_where_its_command_holds_both_agents():
    """RAY_AGENT_STUBS: both agents' commands replaced by the stand-in's, the rest of the raylet's command as it
    was; a command without both (another Ray) is left as Ray gave it (None: not replaced)."""
    import shlex
    import sys

    from harness.ci import ray_pool

    cmd = ["/ray/raylet", "--dashboard_agent_command=/py /ray/dashboard/agent.py --node-id=1",
           "--runtime_env_agent_command=/py /ray/_private/runtime_env/agent/main.py", "--head"]
    out = ray_pool._stub_agents(cmd)
    assert out is not None and (out[0], out[3]) == (cmd[0], cmd[3]) and len(out) == len(cmd)
    for arg, name in zip(out[1:3], ("--dashboard_agent_command", "--runtime_env_agent_command")):
        key, value = arg.split("=", 1)
        assert key == name and shlex.split(value) == [sys.executable, "-I", "-S", ray_pool._AGENT_STUB]
    assert ray_pool._stub_agents([cmd[0], cmd[1], cmd[3]]) is None
    assert ray_pool._stub_agents([cmd[0], cmd[2], cmd[3]]) is None


def _where(x: int) -> tuple[int, int, bool]:
    import sys

    if x < 0:
        os._exit(3)  # a crash in native code, as the flight process sees it
    return x, os.getpid(), "ray" in sys.modules


@pytest.mark.slow
@pytest.mark.parametrize("clean", [True, False], ids=["child_process", "in_the_actor"])
def test_runs_fly_in_a_plain_child_process_of_each_actor(monkeypatch, clean):
    """RAY_CLEAN_PROCESS: each actor flies its runs in a child process of its own that never imports Ray (one per
    actor, kept for all its batches); without it, in the actor itself. The results are the same either way."""
    pytest.importorskip("ray")
    from harness.ci import ray_pool

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(ray_pool, "RAY_CLEAN_PROCESS", clean)
    out = run_jobs(_where, list(range(12)), executor="ray", workers=2, recycle_after=None, recycle_rss_mb=None)
    assert [x for x, _, _ in out] == list(range(12))
    assert len({pid for _, pid, _ in out}) == 2
    assert {has_ray for _, _, has_ray in out} == {not clean}


@pytest.mark.slow
@pytest.mark.parametrize("clean", [True, False], ids=["child_process", "in_the_actor"])
def test_a_crash_while_flying_is_the_same_error_with_or_without_the_child_process(monkeypatch, clean):
    """A flight process that dies (here os._exit, as a crash in native code would) ends its actor, so that the
    driver sees what it sees when an actor itself crashes."""
    ray = pytest.importorskip("ray")
    from harness.ci import ray_pool

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(ray_pool, "RAY_CLEAN_PROCESS", clean)
    with pytest.raises(ray.exceptions.ActorDiedError):
        run_jobs(_where, [0, 1, -1, 2, 3], executor="ray", workers=1, recycle_after=None, recycle_rss_mb=None)


def _failing_warm_up() -> None:
    raise ValueError("warm-up failed: no planner for this aircraft")


@pytest.mark.slow
@pytest.mark.parametrize("clean", [True, False], ids=["child_process", "in_the_actor"])
def test_a_failed_warm_up_is_the_same_error_with_or_without_the_child_process(monkeypatch, clean):
    """The warm-up runs in the flight process; where it raises, the actor raises the same exception, as it did
    when the warm-up ran in the actor itself."""
    ray = pytest.importorskip("ray")
    from harness.ci import ray_pool

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(ray_pool, "RAY_CLEAN_PROCESS", clean)
    with pytest.raises(ray.exceptions.RayActorError) as info:
        run_jobs(_where, [0, 1], executor="ray", workers=1, warm_up=_failing_warm_up)
    assert "warm-up failed: no planner for this aircraft" in str(info.value)

"""The Ray path of :func:`harness.ci.executor.run_jobs`: long-lived actors, jobs sent in batches.

One actor per worker, created once per ``run_jobs`` call. It flies its runs
in a plain child process of its own (:mod:`harness.ci.ray_child`, which never
imports Ray: :data:`RAY_CLEAN_PROCESS`), started by its constructor, which
runs ``warm_up`` (imports, planner build) there, so that start-up is paid once
per worker and not in each run. Jobs go to an actor in batches (a few runs
per call: fewer round trips through Ray), one batch in flight per actor so
that a worker that finishes early takes the next batch instead of waiting
behind a queue of its own. Batches shrink towards the end of a suite of
known length, so the last runs spread over all workers. The jobs iterator
is read lazily, a batch at a time. Results come back per batch and are
handed to ``done`` per run, in the order they arrive. Actors are recycled on
the limits given (runs sent, RSS), between batches; regress/validate give Ray
the RSS limit only (:data:`RAY_RECYCLE_AFTER_JOBS`).

Start-up of a Ray instance heliturn starts itself is kept small: no
dashboard, no logs forwarded to the driver, ``num_cpus`` = workers, Ray's
INFO lines off; its workers are not niced and its metrics are off
(:data:`RAY_SYSTEM_CONFIG`); no autoscaler monitor and no log monitor
(:data:`RAY_NODE_PARAMS`), no dashboard head process (:data:`RAY_NO_DASHBOARD_HEAD`), and the raylet does
not wait for its agents to start (:data:`RAY_AGENT_PORTS_AHEAD`), which are stand-ins that serve nothing
(:data:`RAY_AGENT_STUBS`). Per actor, on any cluster: no task events, one
BLAS thread. It binds to 127.0.0.1 only (Ray binds every interface and
the machine's address otherwise, measured here); that needs the setting
before Ray is imported (see :func:`_loopback_only`). A cluster given by
address is used as Ray finds it: Ray 2.61 refuses a second node in its
loopback mode, so a cluster's nodes (two on one machine included) register
the machine's own address, and a driver must do the same to find them.

Ctrl-C or SIGTERM (which the CLI turns into it): our actors are killed (a
batch in progress is lost; the results that came back are kept by the
caller), and a Ray instance heliturn started is shut down with all its
processes. A cluster given by address is left running. ``ray.init``
replaces the process's SIGTERM handler with one that exits; the caller's
handler is put back.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import itertools
import logging
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator

from harness.sim.procs import one_blas_thread

log = logging.getLogger(__name__)

RAY_BATCH_MAX = 8  # runs per actor call, at most (~4 s of work): Ray's per-call cost is then well under 1 %
# On a Ray heliturn started: an actor's replacement is created (with no CPU of Ray's accounting, which the actor
# it replaces still holds) when that actor is sent its last batch, so that the new Ray worker's start and
# warm-up overlap that batch instead of leaving a CPU idle between the two: measured, 2 workers, recycled every
# 10 runs, load 3.4-4.8, the time from an actor's retirement to its replacement's first results, less that
# batch's own time, went from 1.3-2.3 s to 0.02-0.14 s per replacement. Not on a cluster given by address
# (an actor holding no CPU could be placed on a node with none free).
RAY_PREWARM_REPLACEMENTS = True
RAY_BATCHES_PER_WORKER = 4  # batch size = what is left / (this x workers): batches shrink towards the end
# Ray reads this at import: with it off, a Ray node takes 127.0.0.1 as its address and binds there
# (meant for laptops; on Linux the default is the machine's own address and every interface).
_RAY_LOOPBACK_VAR = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
# Only for a Ray instance heliturn starts itself (a cluster's nodes have their own; Ray refuses a system
# config from a driver that joins one). Ray runs its workers at nice 15 so that its daemons come first; our
# actors then also yield to every other process of their scheduling group, where the local pool's workers
# run at 0. Metrics are collected for a dashboard, which is not started: with
# them off an idle instance took 0.040 instead of 0.044 CPU s/s here (measured: README, Ray section).
RAY_SYSTEM_CONFIG: dict[str, Any] = {"worker_niceness": 0, "enable_metrics_collection": False}
# Also only for a Ray instance heliturn starts: two of its processes that nothing here uses, which ray.init
# starts and has no option for (its RayParams has: ``ray start --no-monitor --include-log-monitor=False``
# sets the same). The autoscaler monitor (a Ray started here never scales; it took 0.5 CPU s to start and
# made ray.shutdown wait its 1 s SIGTERM grace) and the log monitor (it forwards the workers' logs to a
# driver, which log_to_driver=False turns off; 0.5-0.7 CPU s to start, 0.005-0.007 CPU s/s after).
RAY_NODE_PARAMS: dict[str, Any] = {"no_monitor": True, "include_log_monitor": False}
# Also only for a Ray instance heliturn starts: no dashboard head process. With include_dashboard=False Ray 2.61
# still starts it (dashboard.py, loading only its usage-stats module, which reports nothing here with usage stats
# off), and ray.init waits until it has registered its address before it starts the raylet: measured, ray.init
# 2.53-2.64 -> 1.79-1.88 s and 0.7 CPU s less (2 actors ready, 2 repeats each). Nothing here uses what it serves
# (job submission, the state API, the dashboard); Ray's own code has that case (a passive head: no dashboard
# address). The dashboard agent then finds no dashboard address to report events to and retries once a second
# (an ERROR line in its log each time, ~0.001 CPU s/s).
RAY_NO_DASHBOARD_HEAD = True
# Also only for a Ray instance heliturn starts: the raylet registers its node (and ray.init returns) only once
# its two agents have written their ports into the session folder, which the dashboard agent does after
# importing and starting all its modules (~0.7-1 s on the shared 2 cores). Written here instead, before the
# raylet starts: -1 ("not available", what the agent itself writes when it serves none) for the dashboard
# agent's metrics, metrics-export and HTTP ports (no metrics are collected, nothing here calls the agent), and
# for the runtime-env agent a port picked free here and handed to it as ``ray start --runtime-env-agent-port``
# does (the raylet would ask it to build a runtime env; heliturn's actors have none). The agents still start and
# run as before. Measured: ray.init 1.95-3.19 -> 1.34-1.43 s (2 repeats each, 2 actors ready 0.2-0.3 s later).
RAY_AGENT_PORTS_AHEAD = True
# Also only for a Ray instance heliturn starts, and only with RAY_AGENT_PORTS_AHEAD (a stand-in writes no ports): the
# raylet starts a stand-in (harness/ci/ray_agent_stub.py) in place of each of its two agents. It only stays alive
# while the raylet does (the raylet exits when an agent exits) and serves nothing. What the agents would serve:
# the dashboard agent, metrics (off, ports -1 above), the state API, logs and job submission for a dashboard (none);
# the runtime-env agent, the raylet's requests to build a runtime env, which it makes only for a task or actor
# with a non-empty runtime env (heliturn passes none; one would fail to start: its agent port refuses). Measured:
# the agents took ~1.6 CPU s in their first seconds (DashboardAgent 1.1, RuntimeEnvAgent 0.5), on the 2 cores the
# actors' warm-up and first runs need. A worker's crash is still reported (by the raylet and the GCS), and
# ray.shutdown leaves no process behind (tests/test_ray_signals.py).
RAY_AGENT_STUBS = True
# Tried and not kept: the warm-up run as each Ray worker starts (Ray's --worker-preload-modules), so that the raylet's
# first workers, started while ray.init still runs, warm up during it: parallel.py --runs 40, interleaved, the start
# gap stayed 1.0-1.2 s per actor and the wall moved 7.55 -> 7.37 s (within noise). The start is CPU-bound on 2 cores:
# ~2.9 CPU s (two workers' Python and Ray start and warm-up, ~1.3 s each, of which numba's kernels loading from its
# disk cache ~0.65 s; the GCS, raylet and driver) in init + gap ~1.6 s.
# Every Ray actor flies its runs in a plain child process of its own (harness/ci/ray_child.py: started once per
# actor, warmed up once, fed the actor's batches through a pipe), not in the Ray worker process itself. Measured:
# two actors at once, 24 runs each, three interleaved rounds, the runs' thread CPU: 243-259 ms a run in the
# actors, 230-240 ms in a clean child of each (a fork of an actor, or of the driver with Ray up, is not enough:
# what slows a run is the Ray worker's state, when both cores are busy). Where the actor is killed, its child dies
# with it (PR_SET_PDEATHSIG); where the child dies, the actor ends too, so that Ray reports it as a crash.
RAY_CLEAN_PROCESS = True
_AGENT_STUB = os.path.join(os.path.dirname(os.path.abspath(__file__)), "ray_agent_stub.py")
# An actor is recycled on RSS alone (run_jobs' recycle_rss_mb), not after a number of runs as a local pool worker
# is (executor.RECYCLE_AFTER_JOBS): a replacement on Ray is a new Ray worker process plus a full warm-up
# (~1.2-1.6 CPU s, against a fork of the pool), and memory stays flat (issue-16 scale benchmark: workers
# <= 334 MB, under the 600 MB limit). What regress/validate pass for --executor ray; an explicit count still works.
RAY_RECYCLE_AFTER_JOBS: int | None = None
# Per actor, so also on a cluster: its calls report no task events to the GCS (nobody reads them: no
# dashboard, no state API calls here).
RAY_ACTOR_OPTIONS: dict[str, Any] = {"num_cpus": 1, "max_restarts": 0, "enable_task_events": False}


class _Worker:
    """One Ray actor: warmed up once, then runs batches of jobs, in a plain child process of its own
    (:data:`RAY_CLEAN_PROCESS`, :mod:`harness.ci.ray_child`) or in itself."""

    def __init__(self, warm_up: Callable[[], None] | None, clean_process: bool = True) -> None:
        # as the CLI does for itself and its pool: before numpy loads (a Ray worker has not imported it yet)
        # and whatever environment the node was started with; the child inherits it
        one_blas_thread()
        self._child = None
        if not clean_process:
            from .ray_child import warm

            self._warm_up = warm(warm_up)  # (Ray's modules frozen too)
            return
        t0 = time.perf_counter()
        self._child = _start_child()  # (process, (connection from it, connection to it))
        got = self._child_call(warm_up)
        if isinstance(got, BaseException):  # the warm-up failed there: the same error as here
            raise got
        self._warm_up = (time.perf_counter() - t0, got[1])  # wall: the child's start included

    def _child_call(self, message: Any) -> Any:
        """Send ``message`` to the child and return its answer. If the child is gone (a crash in native code,
        the OOM killer), this actor ends too, so that Ray reports the actor's death as for a crash in the actor
        itself."""
        child, (answers, requests) = self._child
        try:
            requests.send(message)
            return answers.recv()
        except (EOFError, OSError):
            code = child.wait()
            print(f"heliturn: the actor's flight process (pid {child.pid}) ended with exit status {code}",
                  file=sys.stderr, flush=True)
            os._exit(1)

    def run(self, call: Callable, fn: Callable[[Any], Any], batch: list[tuple[int, Any]]
            ) -> tuple[list[tuple[int, Any]], dict[str, Any]]:
        """The batch's results, and what it cost: the wall and CPU seconds the process that flew it spent on it
        (all its threads; ``thread_cpu_s``: the runs' own thread only), its resident memory after it (MB), and
        the warm-up's wall and CPU seconds."""
        if self._child is not None:
            out, stats = self._child_call((call, fn, batch))
        else:
            from .ray_child import run_batch

            out, stats = run_batch(call, fn, batch)
        stats["warm_up"] = self._warm_up
        return out, stats


def _start_child() -> tuple[Any, tuple[Any, Any]]:
    """The actor's flight process (:mod:`harness.ci.ray_child`), started with the actor's interpreter and
    import path, and the connections to talk to it: (process, (from it, to it))."""
    import subprocess

    from .ray_child import pipes

    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    child = subprocess.Popen([sys.executable, "-m", "harness.ci.ray_child", str(os.getpid())],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, close_fds=True)
    conns = pipes(child.stdout.fileno(), child.stdin.fileno())
    child.stdin.close()  # the connections hold their own copies
    child.stdout.close()
    return child, conns


def _loopback_only(address: str | None) -> None:
    """A Ray instance started here: on 127.0.0.1 only. Takes effect when Ray is first imported by this process
    (a process that imported it before keeps Ray's default, the machine's address)."""
    if address is None and "RAY_ADDRESS" not in os.environ:
        os.environ.setdefault(_RAY_LOOPBACK_VAR, "0")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report to Ray's servers


def import_ray(address: str | None = None):
    _loopback_only(address)
    try:
        import ray
    except ImportError:
        raise ValueError("the ray executor needs Ray: pip install 'heliturn[ray]'") from None
    return ray


def _init(ray: Any, address: str | None, workers: int) -> bool:
    """Connect to ``address`` or start a Ray instance here; True if this call initialised Ray (and so must
    shut it down)."""
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"log_to_driver": False, "include_dashboard": False, "logging_level": logging.WARNING}
    if address:
        kw["address"] = address
    elif "RAY_ADDRESS" not in os.environ:  # with it, ray.init joins that cluster, which has its own CPUs
        kw["num_cpus"] = workers
        kw["_system_config"] = dict(RAY_SYSTEM_CONFIG)
    main = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main else None
    own = "_system_config" in kw
    try:
        with (_node_params(RAY_NODE_PARAMS if own else {}), _no_dashboard_head(own and RAY_NO_DASHBOARD_HEAD),
              _agent_ports_ahead(own and RAY_AGENT_PORTS_AHEAD, stubs=RAY_AGENT_STUBS)):
            ray.init(**kw)
    except BaseException:
        ray.shutdown()  # a start-up cut short (Ctrl-C) leaves no half-started node behind
        raise
    finally:
        if main and previous is not None:
            signal.signal(signal.SIGTERM, previous)  # ray.init's handler would exit without our clean-up
    return True


@contextlib.contextmanager
def _node_params(params: dict[str, Any]) -> Iterator[None]:
    """While ``ray.init`` starts a node: ``params`` as defaults of the node's ``RayParams`` (Ray's private
    class; ray.init passes neither of :data:`RAY_NODE_PARAMS`, so they reach the node as given). A Ray
    without that class, or whose class does not take them, starts as ray.init alone starts it."""
    try:
        from ray._private import parameter
        cls = parameter.RayParams
        known = set(inspect.signature(cls.__init__).parameters)
    except (ImportError, AttributeError, TypeError, ValueError):
        params, cls = {}, None
    params = {k: v for k, v in params.items() if k in known} if params else {}
    if not params:
        yield
        return
    original = cls.__init__

    @functools.wraps(original)
    def init(self, *args: Any, **kwargs: Any) -> None:
        for k, v in params.items():
            kwargs.setdefault(k, v)
        original(self, *args, **kwargs)

    with _swapped(cls, "__init__", init):
        yield


@contextlib.contextmanager
def _swapped(cls: Any, name: str, value: Any) -> Iterator[None]:
    """``cls.<name>`` (a class's or a module's) is ``value`` inside the block; afterwards what it was (an inherited
    attribute: by removing ours again)."""
    own = cls.__dict__.get(name, _MISSING)
    setattr(cls, name, value)
    try:
        yield
    finally:
        if own is _MISSING:
            delattr(cls, name)
        else:
            setattr(cls, name, own)


_MISSING = object()


@contextlib.contextmanager
def _no_dashboard_head(active: bool) -> Iterator[None]:
    """While ``ray.init`` starts a node: its head starts no dashboard process (:data:`RAY_NO_DASHBOARD_HEAD`).
    Ray's private ``Node.start_api_server`` is replaced by one that records no dashboard address; a Ray without
    that method starts as ray.init alone starts it."""
    try:
        from ray._private.node import Node
    except (ImportError, AttributeError):
        active = False
    else:
        active = active and "start_api_server" in Node.__dict__
    if not active:
        yield
        return

    def start_api_server(self: Any, *args: Any, **kwargs: Any) -> None:
        self._webui_url = None

    with _swapped(Node, "start_api_server", start_api_server):
        yield


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _stub_agents(command: list[str]) -> list[str] | None:
    """The raylet's command with both agents' commands replaced by the stand-in's (:data:`RAY_AGENT_STUBS`);
    None if it does not hold both of them as Ray 2.61 passes them."""
    import subprocess
    import sys

    stub = "=" + subprocess.list2cmdline([sys.executable, "-I", "-S", _AGENT_STUB])
    out = [c.split("=", 1)[0] + stub if c.startswith(_AGENT_COMMANDS) else c for c in command]
    found = {c.split("=", 1)[0] for c in command if c.startswith(_AGENT_COMMANDS)}
    return out if len(found) == len(_AGENT_COMMANDS) else None


_AGENT_COMMANDS = ("--dashboard_agent_command=", "--runtime_env_agent_command=")


def _no_dependency_error() -> None:
    return None


@contextlib.contextmanager
def _agent_ports_ahead(active: bool, stubs: bool = False) -> Iterator[None]:
    """While ``ray.init`` starts a node: the agents' ports written before its raylet starts
    (:data:`RAY_AGENT_PORTS_AHEAD`), through Ray's private ``Node.start_raylet`` and ``ray._raylet.persist_port``,
    and with ``stubs`` the raylet given the stand-in for its agents (:data:`RAY_AGENT_STUBS`), through
    ``services.start_ray_process``; a Ray without them starts as ray.init alone starts it."""
    try:
        from ray import _raylet
        from ray._private import ray_constants, services, utils
        from ray._private.node import Node
        original = Node.__dict__["start_raylet"]
        start_process = services.__dict__["start_ray_process"]
        raylet_type = ray_constants.PROCESS_TYPE_RAYLET
        unused = (_raylet.METRICS_AGENT_PORT_NAME, _raylet.METRICS_EXPORT_PORT_NAME,
                  _raylet.DASHBOARD_AGENT_LISTEN_PORT_NAME)
        runtime_env = _raylet.RUNTIME_ENV_AGENT_PORT_NAME
        persist = _raylet.persist_port
    except (ImportError, AttributeError, KeyError):
        active = False
    if not active:
        yield
        return

    def start_raylet(self: Any, *args: Any, **kwargs: Any) -> Any:
        params = self._ray_params
        if not params.runtime_env_agent_port:
            params.runtime_env_agent_port = _free_port()
        for name in unused:
            persist(self._session_dir, self._node_id, name, -1)
        persist(self._session_dir, self._node_id, runtime_env, params.runtime_env_agent_port)
        if not stubs:
            return original(self, *args, **kwargs)
        with contextlib.ExitStack() as stack:
            stack.enter_context(_swapped(services, "start_ray_process", start_ray_process))
            if "get_dashboard_dependency_error" in utils.__dict__:
                # asked only to give the dashboard agent --minimal, whose command the stand-in's replaces; it imports
                # the dashboard's dependencies (aiohttp, opentelemetry, pydantic...) to find out, in the driver before
                # the raylet starts: 0.26 s the first time in a process. heliturn[ray] installs them (ray[default]).
                stack.enter_context(_swapped(utils, "get_dashboard_dependency_error", _no_dependency_error))
            return original(self, *args, **kwargs)

    def start_ray_process(command: list[str], process_type: str, *args: Any, **kwargs: Any) -> Any:
        if process_type == raylet_type:
            command = _stub_agents(command) or command
        return start_process(command, process_type, *args, **kwargs)

    with _swapped(Node, "start_raylet", start_raylet):
        yield


def _batch_size(remaining: int | None, workers: int) -> int:
    if remaining is None:
        return 2
    return max(1, min(RAY_BATCH_MAX, remaining // (RAY_BATCHES_PER_WORKER * workers)))


@dataclass(eq=False)
class _Actor:
    """One of our actors, as the driver sees it: its handle, the runs sent to it, its RSS after its last batch."""

    handle: Any
    sent: int = 0
    rss_mb: float = 0.0
    warm_up: tuple[float, float] | None = None
    successor: "_Actor | None" = None  # its replacement, already started
    since: float = 0.0  # when it was needed (created, or its predecessor retired): perf_counter


def run_on_ray(call: Callable, fn: Callable[[Any], Any], jobs: Iterator[tuple[int, Any]], address: str | None,
               workers: int, done: Callable[[int, Any], None], warm_up: Callable[[], None] | None = None,
               total: int | None = None, recycle_after: int | None = None,
               recycle_rss_mb: float | None = None) -> None:
    """Run ``call(fn, i, job)`` for every ``(i, job)`` of ``jobs`` on ``workers`` actors; ``done(i, result)``
    in this process as results come back.

    Recycling, as the local pool's: an actor is sent at most ``recycle_after`` runs (its last batch is cut to
    fit), and once it has had them, or its RSS after a batch is above ``recycle_rss_mb``, it is killed
    between batches (none of its runs in flight: each run is flown once) and a fresh actor, warmed up
    again, takes the next batch (on a Ray started here, started when the actor it replaces was sent its last
    batch). None: no limit.

    Where the time went is logged at DEBUG on this module's logger when the work ends (the record's
    ``ray_phases``: ``init_s``, ``shutdown_s``, every actor's ``warm_up`` wall and CPU seconds, ``batches``,
    ``run_wall_s``, ``run_cpu_s`` and ``run_thread_cpu_s`` (the runs' thread alone) summed over the actors'
    batches, ``start_gap_s`` per actor (from when it was needed to its first results, less its first batch's
    time), ``prewarmed`` (replacements started ahead: :data:`RAY_PREWARM_REPLACEMENTS`), ``actors`` started, ``recycled``);
    benchmarks/parallel.py reads it."""
    ray = import_ray(address)
    t0 = time.perf_counter()
    started = _init(ray, address, workers)
    phases: dict[str, Any] = {"init_s": time.perf_counter() - t0, "started_ray": started, "batches": 0,
                              "run_wall_s": 0.0, "run_cpu_s": 0.0, "run_thread_cpu_s": 0.0, "actors": 0,
                              "recycled": 0, "prewarmed": 0, "warm_up": [], "start_gap_s": []}
    prewarm = started and RAY_PREWARM_REPLACEMENTS
    live: list[_Actor] = []
    finished = False
    try:
        actor_cls = ray.remote(**RAY_ACTOR_OPTIONS)(_Worker)

        def new_actor(prewarm: bool = False) -> _Actor:
            cls = actor_cls.options(num_cpus=0) if prewarm else actor_cls
            a = _Actor(cls.remote(warm_up, RAY_CLEAN_PROCESS), since=time.perf_counter())
            live.append(a)
            phases["actors"] += 1
            phases["prewarmed"] += prewarm
            return a

        def retire(a: _Actor) -> None:
            live.remove(a)
            ray.kill(a.handle, no_restart=True)
            phases["recycled"] += 1

        def used_up(a: _Actor) -> bool:
            return ((recycle_after is not None and a.sent >= recycle_after)
                    or (recycle_rss_mb is not None and a.rss_mb > recycle_rss_mb))

        pending: dict[Any, _Actor] = {}
        taken = 0

        def submit(a: _Actor) -> None:
            """The next batch to ``a``, or to a fresh actor in its place if ``a`` is used up (a replacement only
            when there is work for it)."""
            nonlocal taken
            fresh = used_up(a)
            n = _batch_size(None if total is None else total - taken, workers)
            if recycle_after is not None:
                n = min(n, recycle_after - (0 if fresh else a.sent))
            batch = list(itertools.islice(jobs, n))
            if not batch:
                return
            if fresh:
                nxt = a.successor
                retire(a)
                if nxt is None:
                    nxt = new_actor()
                else:
                    nxt.since = time.perf_counter()
                a = nxt
            taken += len(batch)
            a.sent += len(batch)
            pending[a.handle.run.remote(call, fn, batch)] = a
            # its replacement now, if there will be work for it: more runs left than the workers are likely to
            # take while this batch flies (a replacement not needed in the end costs a warm-up for nothing)
            if (prewarm and recycle_after is not None and a.sent >= recycle_after and a.successor is None
                    and (total is None or total - taken >= workers * len(batch))):
                a.successor = new_actor(prewarm=True)

        for _ in range(workers):
            new_actor()
        for a in list(live):
            submit(a)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                a = pending.pop(ref)
                results, stats = ray.get(ref)
                a.rss_mb = stats["rss_mb"]
                if a.warm_up is None:
                    a.warm_up = stats["warm_up"]
                    phases["warm_up"].append(a.warm_up)
                    # from when it was needed to its first results, less its first batch's own time
                    phases["start_gap_s"].append(time.perf_counter() - a.since - stats["wall_s"])
                submit(a)  # first, so that the actor works while the results are handled here
                phases["batches"] += 1
                phases["run_wall_s"] += stats["wall_s"]
                phases["run_cpu_s"] += stats["cpu_s"]
                phases["run_thread_cpu_s"] += stats["thread_cpu_s"]
                for i, r in results:
                    done(i, r)
        finished = True
    finally:
        for a in live:  # a given cluster keeps running; our actors (and their work) end here
            try:
                ray.kill(a.handle, no_restart=True)
            except Exception:  # already gone with the cluster
                pass
        if started:
            t1 = time.perf_counter()
            ray.shutdown()
            phases["shutdown_s"] = time.perf_counter() - t1
        if finished:
            log.debug("ray: init %.2f s, %d batches, %d actors (%d recycled), shutdown %.2f s", phases["init_s"],
                      phases["batches"], phases["actors"], phases["recycled"], phases.get("shutdown_s", 0.0),
                      extra={"ray_phases": phases})

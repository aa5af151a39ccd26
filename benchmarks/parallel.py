"""Parallel efficiency of a Monte Carlo suite: the local pool at 1 and 2 workers, and Ray at 2 workers.

    python benchmarks/parallel.py [--runs 200] [--repeat 1] [--scenario right90_70kt_calm]
                                  [--modes local1 local2 ray2 ray2-up] [--no-warm-up] [--no-probe] [--out FILE]
    python benchmarks/parallel.py --idle-ray 60 [--repeat 2] [--out FILE]

One shipped scenario dispersed into ``--runs`` samples (``with_monte_carlo``), flown through
``run_jobs(run_job, ...)`` in each mode; the modes run back to back and, with ``--repeat``, interleaved
(A B C A B C), so that they see the same load on a shared machine. Modes: ``localN`` the local pool (1:
in this process, which has warmed up before the first timing), ``rayN`` Ray started and stopped by
``run_jobs`` itself (what ``--executor ray`` does), ``rayN-up`` Ray already running (a cluster), so
that its start-up is out of the figure (started here the way ``run_jobs`` starts it, and timed once its
daemons have settled, as a running cluster's have), ``-raydefaults`` (``rayN-raydefaults``,
``rayN-raydefaults-up``) with Ray's own defaults where heliturn changes them
(:data:`harness.ci.ray_pool.RAY_SYSTEM_CONFIG`, the actors' task events), to see what those settings buy;
``-dashhead``: with Ray's dashboard head process (not :data:`harness.ci.ray_pool.RAY_NO_DASHBOARD_HEAD`),
``-agents``: with Ray's dashboard and runtime-env agents (not the stand-ins of
:data:`harness.ci.ray_pool.RAY_AGENT_STUBS`), ``-inactor``: the runs flown in the actors themselves (not in
the plain child process of :data:`harness.ci.ray_pool.RAY_CLEAN_PROCESS`), ``-recycle50``: actors recycled every 50 runs as the local pool's workers (not
:data:`harness.ci.ray_pool.RAY_RECYCLE_AFTER_JOBS`, what regress/validate use on Ray; the local modes use the pool's limits). Reports runs/s, the parallel efficiency
(runs/s at 2 workers / (2 x runs/s at 1)), Ray's overhead against the local pool at equal workers, the
busy fraction of the workers (sum of the runs' own wall times / (wall x workers)), the CPU time per run
(this process and its reaped children, the pool's workers; not for Ray, whose workers are not), which the
other load on a shared machine moves far less than wall time, the parent's CPU time, the load average,
and a fresh process's start-up (imports, warm-up, first run against a warm run).

Where Ray's time goes (second table): the CPU seconds of every process under this one during the mode,
sampled with psutil every 0.2 s and grouped by role (our actors, Ray's GCS, raylet, dashboard head,
dashboard and runtime-env agents, log monitor, autoscaler monitor, idle workers; the pool's workers), the
driver's own CPU (the sampler's excluded), and from :mod:`harness.ci.ray_pool`'s DEBUG record: ``ray.init``
and ``ray.shutdown`` wall time, the actors' warm-up (the slowest of them), and the wall and CPU time the
actors spent in their batches (per run: against the local pool's run, what Ray costs inside the worker
itself; ``its thread``: the runs' own thread, without Ray's threads in the actor), and how many actors
were started (more than the workers when actors were recycled: ``run_jobs``' ``recycle_after``). A process's CPU
after its last sample is missed (at most 0.2 s of it).
Results of every mode are checked identical (names, pass/fail, status, checks, every metric but the wall
clock ones).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import subprocess
import sys
import threading
import time

import psutil

from harness.sim.procs import one_blas_thread

one_blas_thread()  # as the heliturn CLI does, before numpy loads

from _common import ROOT, table, write_result

from harness.ci.executor import JobError, run_jobs
from harness.ci.regress import Job, load_scenarios, run_job, with_monte_carlo
from harness.ci.warm import warm_up
from scenarios import shipped_dir

_PROBE = r"""
import json, sys, time
t0 = time.perf_counter()
import harness.ci.regress as rg
from scenarios import shipped_dir
t1 = time.perf_counter()
warm = sys.argv[1] == "warm"
if warm:
    from harness.ci.warm import warm_up
    warm_up()
t2 = time.perf_counter()
sc = [s for s in rg.load_scenarios([shipped_dir()]) if s.path.stem == sys.argv[2]][0]
jobs = [rg.Job(sc, smp, None, False) for smp in rg.with_monte_carlo(sc, 3).samples()]
walls = []
for j in jobs:
    a = time.perf_counter(); rg.run_job(j); walls.append(time.perf_counter() - a)
print(json.dumps({"import_s": t1 - t0, "warm_up_s": t2 - t1, "run_s": walls}))
"""


def startup_probe(scenario: str) -> dict:
    """A fresh process's start-up: without warm-up (the first run pays the builds) and with it."""
    out = {}
    for kind in ("cold", "warm"):
        p = subprocess.run([sys.executable, "-c", _PROBE, kind, scenario], cwd=ROOT, capture_output=True, text=True,
                           env=dict(os.environ, PYTHONPATH=str(ROOT)))
        if p.returncode != 0:
            raise SystemExit(f"start-up probe failed: {p.stderr.strip().splitlines()[-1:]}")
        out[kind] = json.loads(p.stdout.strip().splitlines()[-1])
    cold, warm = out["cold"], out["warm"]
    return {"import_s": cold["import_s"], "warm_up_s": warm["warm_up_s"],
            "first_run_extra_s_without_warm_up": cold["run_s"][0] - min(cold["run_s"][1:]),
            "first_run_extra_s_with_warm_up": warm["run_s"][0] - min(warm["run_s"][1:]),
            "warm_run_s": min(cold["run_s"][1:] + warm["run_s"][1:]), "probes": out}


def _timing(metric: str) -> bool:
    return "wall" in metric or metric == "real_time_factor"  # how fast it ran, not what was flown


def _fingerprint(outcomes) -> list:
    return [(o.name, o.passed, o.status, o.seed, sorted((k, v) for k, v in o.metrics.items() if not _timing(k)),
             o.failures, o.checks) if not isinstance(o, JobError) else ("error", o.message) for o in outcomes]


_FLAGS = ("raydefaults", "up", "dashhead", "agents", "recycle50", "inactor")


def _mode(name: str) -> tuple[str, int, set[str]]:
    base, *flags = name.split("-")
    for ex in ("local", "ray"):
        if (base.startswith(ex) and base[len(ex):].isdigit() and set(flags) <= set(_FLAGS)
                and len(set(flags)) == len(flags) and (ex == "ray" or not flags)):
            return ex, int(base[len(ex):]), set(flags)
    raise SystemExit(f"unknown mode {name!r} (expected localN, rayN, rayN-up, rayN-raydefaults or "
                     "rayN-raydefaults-up, rayN-dashhead, rayN-agents, rayN-recycle50, rayN-inactor)")


def _role(p: psutil.Process) -> str:
    """What a process under this one is: Ray's process names and scripts as Ray 2.61 spells them."""
    name = p.name()
    if name.startswith("ray::"):
        kind = name[5:].split(".")[0]
        return {"_Worker": "actors", "IDLE": "idle workers"}.get(kind, kind)
    if name in ("gcs_server", "raylet"):
        return name
    cmd = " ".join(p.cmdline())
    for script, role in (("dashboard/dashboard.py", "dashboard head"), ("log_monitor.py", "log monitor"),
                         ("ray_agent_stub.py", "agent stand-ins"),
                         ("harness.ci.ray_child", "actors' flight processes"),
                         ("autoscaler/_private/monitor.py", "autoscaler monitor"), ("default_worker.py", "ray worker"),
                         ("ray_process_reaper", "reaper")):
        if script in cmd:
            return role
    return "pool workers" if "multiprocessing" in cmd or name.startswith("python") else name


class TreeCPU:
    """CPU seconds of every process under this one, sampled in a thread; each process's last sample counts."""

    def __init__(self, period_s: float = 1.0, active: bool = True) -> None:
        self.period_s, self.last, self.roles, self.active = period_s, {}, {}, active
        self._base: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self.sampler_cpu_s = 0.0

    def _sample(self) -> None:
        for p in psutil.Process().children(recursive=True):
            try:
                t = p.cpu_times()
                self.roles[p.pid] = _role(p)  # the latest: a Ray process renames itself once started
                self.last[p.pid] = t.user + t.system
            except psutil.Error:
                pass

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self._sample()
        self.sampler_cpu_s = time.thread_time()

    def __enter__(self) -> "TreeCPU":
        if not self.active:
            return self
        self._sample()
        self._base = dict(self.last)  # processes already there (a running Ray): count from now
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if not self.active:
            return
        self._sample()
        self._stop.set()
        self._thread.join()

    def by_role(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for pid, cpu in self.last.items():
            role = self.roles[pid]
            out[role] = out.get(role, 0.0) + cpu - self._base.get(pid, 0.0)
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))


class _Phases(logging.Handler):
    """Catches harness.ci.ray_pool's DEBUG record of where the time went."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.phases: dict | None = None

    def emit(self, record: logging.LogRecord) -> None:
        if hasattr(record, "ray_phases"):
            self.phases = record.ray_phases


def _settle(max_s: float = 30.0, quiet_cpu_s: float = 0.05, window_s: float = 1.0) -> float:
    """Wait until the processes under this one used under ``quiet_cpu_s`` CPU seconds in ``window_s``: a Ray
    just started has daemons still importing for a few seconds, which a running cluster's have done."""
    t0 = time.perf_counter()
    prev = None
    while time.perf_counter() - t0 < max_s:
        now = 0.0
        for p in psutil.Process().children(recursive=True):
            try:
                t = p.cpu_times()
                now += t.user + t.system
            except psutil.Error:
                pass
        if prev is not None and now - prev < quiet_cpu_s:
            break
        prev = now
        time.sleep(window_s)
    return time.perf_counter() - t0


def idle_ray(seconds: float, defaults: bool = False) -> dict:
    """Ray started as ``run_jobs`` starts it (``defaults``: without :data:`harness.ci.ray_pool.RAY_NODE_PARAMS`,
    so with Ray's autoscaler monitor and log monitor), then left idle: the CPU seconds of its processes by
    role at the end of ``ray.init`` and after ``seconds``, the rate of each after its first 10 s (what a
    running Ray takes from the runs once its start-up has settled), ``ray.init`` and ``ray.shutdown`` wall."""
    from harness.ci import ray_pool

    saved = dict(ray_pool.RAY_NODE_PARAMS)
    if defaults:
        ray_pool.RAY_NODE_PARAMS.clear()
    ray = ray_pool.import_ray(None)
    try:
        t0 = time.perf_counter()
        ray_pool._init(ray, None, 2)
        init_s = time.perf_counter() - t0
        tree = TreeCPU()
        tree._sample()
        at_init = tree.by_role()
        at_10 = None
        while time.perf_counter() - t0 < seconds:
            time.sleep(1.0)
            tree._sample()
            if at_10 is None and time.perf_counter() - t0 >= 10.0:
                at_10, t10 = tree.by_role(), time.perf_counter() - t0
        end, t_end = tree.by_role(), time.perf_counter() - t0
        t1 = time.perf_counter()
        ray.shutdown()
        shutdown_s = time.perf_counter() - t1
    finally:
        ray_pool.RAY_NODE_PARAMS.update(saved)
    rate = {k: (v - (at_10 or {}).get(k, 0.0)) / (t_end - t10) for k, v in end.items()} if at_10 else {}
    return {"ray_defaults_for_node": defaults, "init_s": init_s, "shutdown_s": shutdown_s, "seconds": t_end,
            "cpu_s_at_init": at_init, "cpu_s": end, "cpu_s_per_s_after_10s": rate,
            "load_before": os.getloadavg()[0]}


def measure(mode: str, jobs: list[Job], use_warm_up: bool) -> dict:
    from harness.ci import ray_pool

    executor, workers, flags = _mode(mode)
    ray, settle_s, saved = None, None, None
    if "raydefaults" in flags:
        saved = dict(ray_pool.RAY_SYSTEM_CONFIG), dict(ray_pool.RAY_ACTOR_OPTIONS)
        ray_pool.RAY_SYSTEM_CONFIG.clear()
        ray_pool.RAY_ACTOR_OPTIONS.pop("enable_task_events", None)
    saved_head = ray_pool.RAY_NO_DASHBOARD_HEAD
    if "dashhead" in flags:
        ray_pool.RAY_NO_DASHBOARD_HEAD = False
    saved_stubs = ray_pool.RAY_AGENT_STUBS
    if "agents" in flags:
        ray_pool.RAY_AGENT_STUBS = False
    saved_clean = ray_pool.RAY_CLEAN_PROCESS
    if "inactor" in flags:
        ray_pool.RAY_CLEAN_PROCESS = False
    if "up" in flags:
        ray = ray_pool.import_ray(None)
        ray_pool._init(ray, None, workers)  # as run_jobs would start it; run_jobs then finds it running
        settle_s = _settle()
    handler = _Phases()
    pool_log = logging.getLogger(ray_pool.__name__)
    pool_log.addHandler(handler)
    pool_log.setLevel(logging.DEBUG)
    load0 = os.getloadavg()[0]
    self0, kids0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    # Not when the runs fly in this process: there is nothing under it to sample, and the sampler thread's
    # scans of /proc take the GIL from the runs (measured: 0.44 -> 0.49-0.54 s a run).
    tree = TreeCPU(active=not (executor == "local" and workers == 1))
    t0 = time.perf_counter()
    try:
        with tree:
            # the recycling limits regress/validate use for this executor (run_suite)
            limits = {"recycle_after": 50 if "recycle50" in flags else ray_pool.RAY_RECYCLE_AFTER_JOBS} \
                if executor == "ray" else {}
            outcomes = run_jobs(run_job, jobs, executor=executor, workers=workers,
                                warm_up=warm_up if use_warm_up else None, **limits)
    finally:
        wall = time.perf_counter() - t0
        self1 = resource.getrusage(resource.RUSAGE_SELF)
        pool_log.removeHandler(handler)
        pool_log.setLevel(logging.NOTSET)
        if ray is not None:
            ray.shutdown()
        ray_pool.RAY_NO_DASHBOARD_HEAD = saved_head
        ray_pool.RAY_AGENT_STUBS = saved_stubs
        ray_pool.RAY_CLEAN_PROCESS = saved_clean
        if saved is not None:
            ray_pool.RAY_SYSTEM_CONFIG.update(saved[0])
            ray_pool.RAY_ACTOR_OPTIONS.update(saved[1])
    kids1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # workers (and Ray's processes) once reaped

    def cpu(a, b) -> float:
        return (b.ru_utime - a.ru_utime) + (b.ru_stime - a.ru_stime)

    busy = sum(o.wall_s for o in outcomes if not isinstance(o, JobError))
    # None: the runs ran here. The sampler thread's own CPU is not the driver's work.
    parent_cpu = None if executor == "local" and workers == 1 else cpu(self0, self1) - tree.sampler_cpu_s
    roles = tree.by_role()
    phases = handler.phases
    if executor == "ray":
        # Ray's workers are the raylet's children, killed at shutdown without being counted by rusage: the
        # psutil samples instead, everything under this process (actors with their warm-up, Ray's daemons)
        cpu_per_run = (parent_cpu + sum(roles.values())) / len(jobs)
    else:
        cpu_per_run = (cpu(self0, self1) - tree.sampler_cpu_s + cpu(kids0, kids1)) / len(jobs)
    return {"mode": mode, "executor": executor, "workers": workers, "ray_already_up": "up" in flags,
            "ray_defaults": "raydefaults" in flags, "settle_s": settle_s, "runs": len(jobs),
            "wall_s": wall, "runs_per_s": len(jobs) / wall, "busy_fraction": busy / (wall * workers),
            "mean_run_s": busy / len(jobs), "parent_cpu_s": parent_cpu, "cpu_s_per_run": cpu_per_run,
            "cpu_s_by_role": roles, "ray_phases": phases,
            "actor_cpu_s_per_run": phases["run_cpu_s"] / len(jobs) if phases else None,
            "load_before": load0, "load_after": os.getloadavg()[0], "fingerprint": _fingerprint(outcomes)}


def breakdown_table(res: list[dict]) -> str:
    """Per mode and repeat: CPU seconds by process role, the driver's, and Ray's phases."""
    roles = sorted({k for r in res for k in r["cpu_s_by_role"]},
                   key=lambda k: -max(r["cpu_s_by_role"].get(k, 0.0) for r in res))
    heads = ["mode", "rep", *[f"{k} cpu s" for k in roles], "driver cpu s", "init s", "warm-up s",
             "actor run s", "actor cpu s/run", "its thread", "actors", "shutdown s"]
    rows = []
    for r in res:
        ph = r["ray_phases"] or {}
        warm = ph.get("warm_up")
        rows.append([r["mode"], r["repeat"], *[r["cpu_s_by_role"].get(k, 0.0) for k in roles],
                     "-" if r["parent_cpu_s"] is None else r["parent_cpu_s"],
                     ph.get("init_s", "-") if ph.get("started_ray") else "-",
                     max(w for w, _ in warm) if warm else "-",
                     ph["run_wall_s"] / r["runs"] if ph else "-",
                     r["actor_cpu_s_per_run"] if ph else "-",
                     ph["run_thread_cpu_s"] / r["runs"] if ph else "-", ph.get("actors", "-") if ph else "-",
                     ph.get("shutdown_s", "-")])
    return table(heads, rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--scenario", default="right90_70kt_calm", help="a shipped scenario's file name (no .toml)")
    ap.add_argument("--modes", nargs="+", default=["local1", "local2", "ray2", "ray2-up"])
    ap.add_argument("--no-warm-up", action="store_true", help="run_jobs without warm_up (the start-up in run 1)")
    ap.add_argument("--no-probe", action="store_true", help="skip the fresh-process start-up probe")
    ap.add_argument("--idle-ray", type=float, metavar="S",
                    help="instead: Ray's processes' CPU in the S s after ray.init, idle, with heliturn's node "
                         "settings and with Ray's (autoscaler and log monitors), interleaved --repeat times")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if args.idle_ray:
        out = []
        for rep in range(args.repeat):
            for defaults in (False, True):
                r = idle_ray(args.idle_ray, defaults)
                out.append(r)
                tot = sum(v for k, v in r["cpu_s"].items() if k not in ("actors", "idle workers"))
                rate = sum(v for k, v in r["cpu_s_per_s_after_10s"].items() if k not in ("actors", "idle workers"))
                print(f"{'ray defaults' if defaults else 'heliturn':>12} rep {rep}: init {r['init_s']:.2f} s, "
                      f"daemons {tot:.2f} CPU s in {r['seconds']:.0f} s, {rate:.4f} CPU s/s after 10 s, "
                      f"shutdown {r['shutdown_s']:.2f} s, load {r['load_before']:.2f}; by role: "
                      + ", ".join(f"{k} {v:.2f}" for k, v in r["cpu_s"].items()), flush=True)
        write_result("parallel_idle_ray", {"seconds": args.idle_ray, "results": out}, args.out)
        return 0
    for m in args.modes:
        _mode(m)
    found = [s for s in load_scenarios([shipped_dir()]) if s.path.stem == args.scenario]
    if not found:
        print(f"parallel.py: no shipped scenario named {args.scenario!r}", file=sys.stderr)
        return 2
    sc = with_monte_carlo(found[0], args.runs)
    jobs = [Job(sc, smp, None, False) for smp in sc.samples()]
    probe = None if args.no_probe else startup_probe(args.scenario)
    warm_up()  # the 1-worker mode runs in this process: its start-up is paid here, before any timing
    rows, res = [], []
    for rep in range(args.repeat):
        for m in args.modes:
            r = measure(m, jobs, not args.no_warm_up)
            r["repeat"] = rep
            res.append(r)
            print(f"  {m} repeat {rep}: {r['wall_s']:.2f} s, {r['runs_per_s']:.3f} runs/s, load {r['load_before']:.2f}",
                  flush=True)
    ref = res[0]["fingerprint"]
    identical = all(r["fingerprint"] == ref for r in res)
    for r in res:
        del r["fingerprint"]

    def best(mode: str) -> dict:  # the least disturbed of the repeats
        return max((r for r in res if r["mode"] == mode), key=lambda r: r["runs_per_s"])

    summary: dict = {}
    by_rep = {}
    for rep in range(args.repeat):
        rr = {r["mode"]: r for r in res if r["repeat"] == rep}
        d = {}
        if "local1" in rr and "local2" in rr:
            d["efficiency_2"] = rr["local2"]["runs_per_s"] / (2 * rr["local1"]["runs_per_s"])
        if "local1" in rr:  # CPU a run costs in each mode against one worker: what the others' load does not move
            for m, r in rr.items():
                if m != "local1" and r["cpu_s_per_run"] is not None:
                    d[f"cpu_per_run_{m}_vs_local1"] = r["cpu_s_per_run"] / rr["local1"]["cpu_s_per_run"]
        for m, r in rr.items():
            ex, w, _ = _mode(m)
            if ex == "ray" and f"local{w}" in rr:
                d[f"overhead_{m}_vs_local{w}"] = r["wall_s"] / rr[f"local{w}"]["wall_s"] - 1.0
        by_rep[rep] = d
    for key in sorted({k for d in by_rep.values() for k in d}):
        vals = [d[key] for d in by_rep.values() if key in d]
        summary[key] = {"per_repeat": vals, "median": sorted(vals)[len(vals) // 2]}
    for r in res:
        rows.append([r["mode"], r["repeat"], r["runs"], r["wall_s"], r["runs_per_s"], r["busy_fraction"],
                     r["mean_run_s"], "-" if r["cpu_s_per_run"] is None else r["cpu_s_per_run"],
                     "-" if r["parent_cpu_s"] is None else r["parent_cpu_s"], r["load_before"]])
    print(table(["mode", "rep", "runs", "wall s", "runs/s", "busy", "run s", "cpu s/run", "parent cpu s", "load"],
                rows))
    print()
    print(breakdown_table(res))
    for k, v in summary.items():
        print(f"{k}: median {v['median']:.4f}  (per repeat: {', '.join(f'{x:.4f}' for x in v['per_repeat'])})")
    if probe:
        print(f"fresh process: imports {probe['import_s']:.2f} s, warm_up {probe['warm_up_s']:.2f} s; first run "
              f"+{probe['first_run_extra_s_without_warm_up']:.2f} s over a warm one without warm_up, "
              f"+{probe['first_run_extra_s_with_warm_up']:.2f} s with it (warm run {probe['warm_run_s']:.2f} s)")
    print(f"results identical across modes: {identical}")
    write_result("parallel", {"scenario": args.scenario, "runs": args.runs, "repeat": args.repeat,
                              "warm_up": not args.no_warm_up, "host": "shared 2-core machine (other engineers' "
                              "work ran at the same time; see load_before)", "results": res, "summary": summary,
                              "startup": probe, "results_identical": identical}, args.out)
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())

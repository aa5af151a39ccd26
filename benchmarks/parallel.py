"""Parallel efficiency of a Monte Carlo suite: the local pool at 1 and 2 workers, and Ray at 2 workers.

    python benchmarks/parallel.py [--runs 200] [--repeat 1] [--scenario right90_70kt_calm]
                                  [--modes local1 local2 ray2 ray2-up] [--no-warm-up] [--out FILE]

One shipped scenario dispersed into ``--runs`` samples (``with_monte_carlo``), flown through
``run_jobs(run_job, ...)`` in each mode; the modes run back to back and, with ``--repeat``, interleaved
(A B C A B C), so that they see the same load on a shared machine. Modes: ``localN`` the local pool (1:
in this process, which has warmed up before the first timing), ``rayN`` Ray started and stopped by
``run_jobs`` itself (what ``--executor ray`` does), ``rayN-up`` Ray already running (a cluster), so
that its start-up is out of the figure. Reports runs/s, the parallel efficiency
(runs/s at 2 workers / (2 x runs/s at 1)), Ray's overhead against the local pool at equal workers, the
busy fraction of the workers (sum of the runs' own wall times / (wall x workers)), the CPU time per run
(this process and its reaped children, the pool's workers; not for Ray, whose workers are not), which the
other load on a shared machine moves far less than wall time, the parent's CPU time, the load average,
and a fresh process's start-up (imports, warm-up, first run against a warm run).
Results of every mode are checked identical (names, pass/fail, status, checks, every metric but the wall
clock ones).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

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


def _mode(name: str) -> tuple[str, int, bool]:
    up = name.endswith("-up")
    base = name[:-3] if up else name
    for ex in ("local", "ray"):
        if base.startswith(ex) and base[len(ex):].isdigit():
            return ex, int(base[len(ex):]), up
    raise SystemExit(f"unknown mode {name!r} (expected localN, rayN or rayN-up)")


def measure(mode: str, jobs: list[Job], use_warm_up: bool) -> dict:
    executor, workers, up = _mode(mode)
    ray = None
    if up:
        from harness.ci.ray_pool import import_ray

        ray = import_ray(None)
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    load0 = os.getloadavg()[0]
    self0, kids0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    try:
        outcomes = run_jobs(run_job, jobs, executor=executor, workers=workers,
                            warm_up=warm_up if use_warm_up else None)
    finally:
        wall = time.perf_counter() - t0
        self1 = resource.getrusage(resource.RUSAGE_SELF)
        if ray is not None:
            ray.shutdown()
    kids1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # workers (and Ray's processes) once reaped

    def cpu(a, b) -> float:
        return (b.ru_utime - a.ru_utime) + (b.ru_stime - a.ru_stime)

    busy = sum(o.wall_s for o in outcomes if not isinstance(o, JobError))
    parent_cpu = None if executor == "local" and workers == 1 else cpu(self0, self1)  # None: the runs ran here
    # Ray's workers are the raylet's children, killed at shutdown without being counted here: not measured
    cpu_per_run = None if executor == "ray" else (cpu(self0, self1) + cpu(kids0, kids1)) / len(jobs)
    return {"mode": mode, "executor": executor, "workers": workers, "ray_already_up": up, "runs": len(jobs),
            "wall_s": wall, "runs_per_s": len(jobs) / wall, "busy_fraction": busy / (wall * workers),
            "mean_run_s": busy / len(jobs), "parent_cpu_s": parent_cpu, "cpu_s_per_run": cpu_per_run,
            "load_before": load0, "load_after": os.getloadavg()[0], "fingerprint": _fingerprint(outcomes)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--scenario", default="right90_70kt_calm", help="a shipped scenario's file name (no .toml)")
    ap.add_argument("--modes", nargs="+", default=["local1", "local2", "ray2", "ray2-up"])
    ap.add_argument("--no-warm-up", action="store_true", help="run_jobs without warm_up (the start-up in run 1)")
    ap.add_argument("--no-probe", action="store_true", help="skip the fresh-process start-up probe")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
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

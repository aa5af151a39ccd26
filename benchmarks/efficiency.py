"""Parallel efficiency of the local pool at 2 workers, measured so that the host's drift cannot fool it.

    python benchmarks/efficiency.py [--rounds 10] [--round-runs 20] [--scenario right90_70kt_calm]
                                    [--control-rounds 4] [--no-control] [--compare-no-total] [--out FILE]

Two :class:`harness.ci.executor.LocalPool` pools live through the whole benchmark: A, one forked worker
that is never recycled (what ``--workers 1`` does, in its own process so that this process stays in the
state of the CLI's: it imports what ``heliturn validate`` imports and nothing it would not) and B, two
workers with the pool's defaults (recycled after :data:`~harness.ci.executor.RECYCLE_AFTER_JOBS` runs or
above :data:`~harness.ci.executor.RECYCLE_ABOVE_RSS_MB`, each replacement warmed up again). Both are
warmed up once (``harness.ci.warm.warm_up``, as ``run_suite`` passes it, and a first untimed round), then
flown in short rounds, alternating in ABBA order (A B B A A B ...): ``--round-runs`` runs a round on A,
twice that on B (the same samples of a ``with_monte_carlo`` suite of the scenario, each flown twice), so
that both rounds of a pair take about the same wall time and do the same work. Each result goes through
what ``run_suite`` does with it in the parent (a :class:`~harness.ci.results.ResultsStore` append, with
its fsync).

The efficiency of a pair of adjacent rounds is (runs/s of B) / (2 x runs/s of A); its median over the
pairs, min and max, is what the drift (minutes) cannot move, as both rounds of a pair see the same host
(seconds apart). Per round: wall, runs/s, each run's own wall and CPU time (``time.process_time`` around
``run_job`` in the worker, and ``thread_time``), its minor page faults (memory it touched for the first
time), the parent's CPU per run, the workers' busy fraction (the runs' wall / (round wall x workers)), the
start gap (round start to all workers running) and the tail (the time at the end with fewer runs going
than workers). The efficiency splits into the pool's part (busy of B / busy of A: start, tail, the
recycled workers' warm-up, dispatch) and the runs' part (a run's wall on A / on B: two runs at once slow
each other, on shared cores, caches and memory bandwidth, or the parent takes a core from them). The
CPU time of everything (both pools' workers, reaped on close, and this process) against the runs' own
says what the pool costs in CPU.

Control (``--control-rounds``, 0 or ``--no-control`` to skip): the host's own 2-process scaling for plain
CPU-bound work, in the same ABBA rounds on two pools of their own (1 and 2 workers, never recycled, nothing
to warm up): ``jsbsim`` (JSBSim's own frames, straight flight after the air start, no Python around them),
``python`` (a pure-Python arithmetic loop) and ``numpy`` (memory streamed: a sum over three 16 MB arrays),
each job sized to about one run's CPU time. Their
``run part`` (a task's wall time alone against two at once) is the ceiling this machine allows two
processes, whatever the pool does; their efficiency adds the pool's dispatch and each round's tail.

``200-run`` columns: each B round starts and ends once per ``2 x --round-runs`` runs, where a 200-run suite
does so once; this figure counts the B round's start gap and tail at that rate (``efficiency_200``), the raw
one as measured.

``--compare-pinned``: a mode D, a 2-worker pool like B whose workers each pin themselves to a CPU of their own
(``os.sched_setaffinity``; a replacement takes the CPU its predecessor held), interleaved like C.

``--compare-no-total``: a third mode C, the same 2-worker pool not told how many jobs a round has (as for a
generator without ``total``: every job queued behind a running one as it comes, none held back for the first
free worker at the end), interleaved A B C C B A; C's efficiency is against the nearest round of A.

Results of A and B (and C) are checked identical (names, pass/fail, status, checks, every metric but the wall
clock ones). Prints tables and writes JSON (``benchmarks/results/efficiency.json`` or ``--out``). The
clock is wall time (``time.monotonic``, system-wide) for the rates, since a rate is what the target is
about; CPU time for the per-run costs.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import pickle
import resource
import statistics
import sys
import tempfile
import time

from harness.sim.procs import one_blas_thread

one_blas_thread()  # as the heliturn CLI does, before numpy loads

from _common import table, write_result

from harness.ci import executor as ex
from harness.ci.executor import JobError, LocalPool
from harness.ci.regress import Job, load_scenarios, run_job, with_monte_carlo
from harness.ci.results import ResultsStore, run_key
from harness.ci.warm import warm_up
from scenarios import shipped_dir

_VEHICLE = None  # the control's JSBSim instance, one per worker


def _jsbsim_frames(n: int) -> None:
    global _VEHICLE
    if _VEHICLE is None:
        from harness.sim.jsbsim_vehicle import JsbsimVehicle

        _VEHICLE = JsbsimVehicle.from_profile("ah1s")
        _VEHICLE.reset(70.0, 1000.0, 0.0)
    fdm = _VEHICLE._require()
    for _ in range(n):
        fdm.run()
    if fdm.get_sim_time() > 600.0:  # keep it in straight flight
        _VEHICLE.reset(70.0, 1000.0, 0.0)


def _python_loop(n: int) -> int:
    acc = 0
    for i in range(n):
        acc = (acc * 31 + i) % 1000003
    return acc


_ARRAYS = None  # the memory control's arrays, one set per worker


def _numpy_stream(n: int) -> None:
    """Stream memory: z = x + y over three 16 MB arrays (far more than a core's 2 MB L2), ``n`` times."""
    global _ARRAYS
    import numpy as np

    if _ARRAYS is None:
        _ARRAYS = [np.full(2_000_000, 1.0 + k) for k in range(3)]
    x, y, z = _ARRAYS
    for _ in range(n):
        np.add(x, y, out=z)


_SLOTS = None  # --compare-pinned: the pid pinned to each CPU (a shared array, made before the pinned pool forks)


def _pinned_warm_up() -> None:
    """The scenario warm-up, then pin this worker to a CPU no live worker of the pinned pool holds."""
    warm_up()
    with _SLOTS.get_lock():
        for cpu in range(len(_SLOTS)):
            pid = _SLOTS[cpu]
            try:
                if pid:
                    os.kill(pid, 0)
                    continue
            except ProcessLookupError:
                pass
            _SLOTS[cpu] = os.getpid()
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[cpu]})
            return


def work(task: tuple) -> tuple:
    """One task in a pool worker, with its own timing: ``(kind, payload)`` -> ``(result, stats)``."""
    kind, payload = task
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    t0, c0, th0 = time.monotonic(), time.process_time(), time.thread_time()
    if kind == "run":
        r = run_job(payload)
    elif kind == "jsbsim":
        r = _jsbsim_frames(payload)
    elif kind == "python":
        r = _python_loop(payload)
    elif kind == "numpy":
        r = _numpy_stream(payload)
    elif kind == "calibrate":  # units of each control a second of CPU, after one untimed go
        _jsbsim_frames(2000), _python_loop(100_000), _numpy_stream(5)
        a = time.thread_time(); _jsbsim_frames(20_000); jsb = 20_000 / (time.thread_time() - a)
        a = time.thread_time(); _python_loop(2_000_000); py = 2_000_000 / (time.thread_time() - a)
        a = time.thread_time(); _numpy_stream(100); npy = 100 / (time.thread_time() - a)
        r = {"jsbsim": jsb, "python": py, "numpy": npy}
    else:
        raise ValueError(kind)
    t1, c1, th1 = time.monotonic(), time.process_time(), time.thread_time()
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    return r, {"pid": os.getpid(), "t0": t0, "t1": t1, "cpu": c1 - c0, "thread_cpu": th1 - th0,
               "minflt": ru1.ru_minflt - ru0.ru_minflt, "sys": ru1.ru_stime - ru0.ru_stime,
               "ctx": (ru1.ru_nvcsw + ru1.ru_nivcsw) - (ru0.ru_nvcsw + ru0.ru_nivcsw)}


def _timing(metric: str) -> bool:
    return "wall" in metric or metric == "real_time_factor"


def _fingerprint(o) -> tuple:
    if isinstance(o, JobError):
        return ("error", o.message)
    return (o.name, o.passed, o.status, o.seed, sorted((k, v) for k, v in o.metrics.items() if not _timing(k)),
            o.failures, o.checks)


def _concurrency(stats: list[dict], start: float, end: float, workers: int) -> tuple[float, float]:
    """(start gap, tail): round start to the first moment ``workers`` tasks ran at once; the last such moment
    to the round's end (the whole round when they never did)."""
    ev = sorted([(s["t0"], 1) for s in stats] + [(s["t1"], -1) for s in stats], key=lambda e: (e[0], e[1]))
    n, first, last = 0, None, None
    for t, d in ev:
        if d < 0 and n == workers:
            last = t
        n += d
        if n == workers and first is None:
            first = t
    if first is None:
        return end - start, end - start
    return first - start, end - last


def _host_cpu() -> tuple[float, float]:
    """(busy, steal) CPU seconds of the whole machine so far, all processes (``/proc/stat``)."""
    try:
        with open("/proc/stat") as fh:
            f = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return 0.0, 0.0
    hz = os.sysconf("SC_CLK_TCK")
    user, nice, system, idle, iowait, irq, softirq, steal = (f + [0] * 8)[:8]
    return (user + nice + system + irq + softirq) / hz, steal / hz


def run_round(pool: LocalPool, tasks: list[tuple], on_result, pass_total: bool = True) -> dict:
    out: list = [None] * len(tasks)

    def done(i, r):
        if isinstance(r, JobError):
            raise SystemExit(f"a task failed: {r.message}\n{r.traceback}")
        out[i] = r
        on_result(i, r[0])

    h0 = _host_cpu()
    c0, t0 = time.process_time(), time.monotonic()
    started0 = pool.started
    pool.run(iter(enumerate(tasks)), done, len(tasks) if pass_total else None)  # run_jobs passes the total
    t1, c1 = time.monotonic(), time.process_time()
    h1 = _host_cpu()
    stats = [s for _, s in out]
    wall = t1 - t0
    gap, tail = _concurrency(stats, t0, t1, pool.workers)
    busy = sum(s["t1"] - s["t0"] for s in stats)
    n = len(tasks)
    return {"runs": n, "wall_s": wall, "runs_per_s": n / wall, "busy_fraction": busy / (wall * pool.workers),
            "run_wall_s": busy / n, "run_cpu_s": sum(s["cpu"] for s in stats) / n,
            "run_thread_cpu_s": sum(s["thread_cpu"] for s in stats) / n,
            "run_minflt": sum(s["minflt"] for s in stats) / n, "run_sys_s": sum(s["sys"] for s in stats) / n,
            "run_ctx_switches": sum(s["ctx"] for s in stats) / n, "parent_cpu_s_per_run": (c1 - c0) / n,
            "start_gap_s": gap, "tail_s": tail, "workers_started": pool.started - started0,
            # the machine's CPU in the round beyond the tasks' and this process's: other load (and the workers'
            # own work outside their tasks: replacements' start-up, pickling), in cores; the hypervisor's steal
            "other_cores": max(0.0, (h1[0] - h0[0]) - sum(s["cpu"] for s in stats) - (c1 - c0)) / wall,
            "steal_cores": (h1[1] - h0[1]) / wall,
            "load": os.getloadavg()[0], "results": [r for r, _ in out]}


def order(modes: list[str], rounds: int) -> list[str]:
    """A B B A A B ... (with a third mode: A B C C B A A B C ...): ``rounds`` of each, forwards then back."""
    seq = []
    for k in range(rounds):
        seq += modes if k % 2 == 0 else modes[::-1]
    return seq


def measure(label: str, modes: dict, make_tasks, rounds: int, on_result, suite: int = 200) -> dict:
    """Interleaved rounds of ``make_tasks(k, mode)`` (the k-th round of that mode) on ``modes``: name ->
    (pool, pass_total), "A" the 1-worker one, first. Each round of another mode is paired with the nearest
    round of A (the one just before or after it); its efficiency against that one, and ``efficiency_<suite>``:
    the same with the start gap and tail counted once per ``suite`` runs (a suite of that many runs starts and
    ends once), not once per round."""
    res = {m: [] for m in modes}
    seq = order(list(modes), rounds)
    done_rounds = []
    for mode in seq:
        k = len(res[mode])
        pool, pass_total = modes[mode]
        r = run_round(pool, make_tasks(k, mode), on_result, pass_total)
        r["round"], r["mode"] = k, mode
        res[mode].append(r)
        done_rounds.append(r)
        print(f"  {label} {mode}{k}: {r['runs']} in {r['wall_s']:.2f} s, {r['runs_per_s']:.3f}/s, busy "
              f"{r['busy_fraction']:.3f}, tail {r['tail_s']:.3f} s, run cpu {r['run_cpu_s']:.3f} s, "
              f"other {r['other_cores']:.2f} cores, steal {r['steal_cores']:.2f}, load {r['load']:.2f}", flush=True)
    pairs: dict[str, list] = {m: [] for m in modes if m != "A"}
    for j, b in enumerate(done_rounds):
        if b["mode"] == "A":
            continue
        a = min((r for r in done_rounds if r["mode"] == "A"),
                key=lambda r: (abs(done_rounds.index(r) - j), done_rounds.index(r)))
        once = (b["start_gap_s"] + b["tail_s"]) * (1.0 - b["runs"] / suite)
        pairs[b["mode"]].append({
            "efficiency": b["runs_per_s"] / (2 * a["runs_per_s"]),
            f"efficiency_{suite}": b["runs"] / (b["wall_s"] - once) / (2 * a["runs_per_s"]),
            "pool_part": b["busy_fraction"] / a["busy_fraction"], "run_part": a["run_wall_s"] / b["run_wall_s"],
            "cpu_per_run_b_over_a": b["run_cpu_s"] / a["run_cpu_s"]})
    tot = {m: sum(r["runs"] for r in rs) / sum(r["wall_s"] for r in rs) for m, rs in res.items()}
    summary = {}
    for m, ps in pairs.items():
        summary[m] = {k: _spread([p[k] for p in ps]) for k in ps[0]}
        summary[m]["efficiency_of_totals"] = tot[m] / (2 * tot["A"])
    return {"label": label, "rounds": res, "pairs": pairs, "summary": summary}


def _spread(v: list[float]) -> dict:
    q = statistics.quantiles(v, n=4) if len(v) >= 2 else [v[0]] * 3
    return {"median": statistics.median(v), "min": min(v), "max": max(v), "q1": q[0], "q3": q[2], "n": len(v)}


def _mean(rs: list[dict], key: str) -> float:
    return sum(r[key] for r in rs) / len(rs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10, help="rounds of each pool (default 10)")
    ap.add_argument("--round-runs", type=int, default=20, help="runs a round on A (B: twice that; default 20)")
    ap.add_argument("--scenario", default="right90_70kt_calm", help="a shipped scenario's file name (no .toml)")
    ap.add_argument("--control-rounds", type=int, default=4, help="rounds of each control on each pool (default 4)")
    ap.add_argument("--no-control", action="store_true")
    ap.add_argument("--compare-pinned", action="store_true",
                    help="a mode D, interleaved: a 2-worker pool whose workers pin themselves to one CPU each")
    ap.add_argument("--compare-no-total", action="store_true",
                    help="a third mode C, interleaved: the 2-worker pool not told the round's job count")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    found = [s for s in load_scenarios([shipped_dir()]) if s.path.stem == args.scenario]
    if not found:
        print(f"efficiency.py: no shipped scenario named {args.scenario!r}", file=sys.stderr)
        return 2
    n = args.round_runs
    sc = with_monte_carlo(found[0], args.rounds * n)
    samples = list(sc.samples())
    jobs = [Job(sc, smp, None, False) for smp in samples]
    tmp = tempfile.TemporaryDirectory(prefix="heliturn-efficiency-")
    store = ResultsStore(os.path.join(tmp.name, "results.jsonl"), "efficiency")
    order = [0]

    def on_result(i, r):  # what run_suite's on_result does with a finished run, the progress bar aside
        if hasattr(r, "passed"):
            store.append(run_key(str(sc.path), order[0], r.seed), order[0], r, order[0])
            order[0] += 1

    kids0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    self0 = time.process_time()
    t_start = time.monotonic()
    a = LocalPool(work, 1, warm_up, recycle_after=None, recycle_rss_mb=None)
    b = LocalPool(work, 2, warm_up, ex.RECYCLE_AFTER_JOBS, ex.RECYCLE_ABOVE_RSS_MB)
    modes = {"A": (a, True), "B": (b, True)}
    if args.compare_no_total:
        modes["C"] = (b, False)  # the same pool, not told how many jobs: every job queued as it comes
    d = None
    if args.compare_pinned:
        global _SLOTS
        import multiprocessing

        _SLOTS = multiprocessing.get_context("fork").Array("i", 2)
        d = LocalPool(work, 2, _pinned_warm_up, ex.RECYCLE_AFTER_JOBS, ex.RECYCLE_ABOVE_RSS_MB)
        modes["D"] = (d, True)
    with a, b, (contextlib.nullcontext() if d is None else d):
        tw = time.monotonic()
        run_round(a, [("run", jobs[0])], on_result)  # the untimed first round: start-up, warm-up, a first run
        run_round(b, [("run", jobs[0]), ("run", jobs[1])], on_result)
        if d is not None:
            run_round(d, [("run", jobs[0]), ("run", jobs[1])], on_result)
        warm_s = time.monotonic() - tw
        print(f"pools started and warmed up in {warm_s:.2f} s", flush=True)

        def run_tasks(k, mode):
            block = jobs[k * n:(k + 1) * n]
            return [("run", j) for j in (block if mode == "A" else block + block)]

        main_res = measure("runs", modes, run_tasks, args.rounds, on_result)
        controls = []
        cal = None
        if not args.no_control and args.control_rounds > 0:
            # the host's own scaling: pools of their own, never recycled and with nothing to warm up
            with LocalPool(work, 1, None, None, None) as ca, LocalPool(work, 2, None, None, None) as cb:
                cal = run_round(ca, [("calibrate", None)], lambda i, r: None)["results"][0]
                run_round(cb, [("calibrate", None)] * 2, lambda i, r: None)
                per_run_cpu = _mean(main_res["rounds"]["A"], "run_cpu_s")
                for kind in ("jsbsim", "python", "numpy"):
                    size = max(1, int(cal[kind] * per_run_cpu))
                    controls.append(measure(kind, {"A": (ca, True), "B": (cb, True)},
                                            lambda k, mode, kind=kind, size=size:
                                            [(kind, size)] * (n if mode == "A" else 2 * n), args.control_rounds,
                                            lambda i, r: None))
                    controls[-1]["task_size"] = size
        started = {"A": a.started, "B": b.started}
    total_wall = time.monotonic() - t_start
    self_cpu = time.process_time() - self0
    kids1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    kids_cpu = (kids1.ru_utime + kids1.ru_stime) - (kids0.ru_utime + kids0.ru_stime)
    store.close()

    # identical results: every run on B (each sample twice) against the same sample on A
    fa = [_fingerprint(o) for r in main_res["rounds"]["A"] for o in r["results"]]
    identical = True
    for m in modes:
        if m != "A":
            fb = [_fingerprint(o) for r in main_res["rounds"][m] for o in r["results"]]
            identical &= all(fb[2 * k * n + j] == fa[k * n + j] and fb[2 * k * n + n + j] == fa[k * n + j]
                             for k in range(args.rounds) for j in range(n))
    outcome_pickle_bytes = statistics.median(len(pickle.dumps(o)) for r in main_res["rounds"]["A"]
                                             for o in r["results"][:5])
    runs_cpu = sum(r["run_cpu_s"] * r["runs"] for res in [main_res, *controls] for rs in res["rounds"].values()
                   for r in rs)
    for res in [main_res, *controls]:
        for rs in res["rounds"].values():
            for r in rs:
                del r["results"]

    heads = ["work", "pool", "rounds", "runs/s", "busy", "start gap s", "tail s", "run wall s", "run cpu s",
             "thread cpu s", "sys s", "ctx sw/run", "minflt/run", "parent cpu ms/run", "workers started",
             "other cores"]
    rows = []
    for res in [main_res, *controls]:
        for m, rs in res["rounds"].items():
            rows.append([res["label"], m, len(rs), _mean(rs, "runs_per_s"), _mean(rs, "busy_fraction"),
                         _mean(rs, "start_gap_s"), _mean(rs, "tail_s"), _mean(rs, "run_wall_s"),
                         _mean(rs, "run_cpu_s"), _mean(rs, "run_thread_cpu_s"), _mean(rs, "run_sys_s"),
                         _mean(rs, "run_ctx_switches"), _mean(rs, "run_minflt"),
                         1e3 * _mean(rs, "parent_cpu_s_per_run"), sum(r["workers_started"] for r in rs),
                         _mean(rs, "other_cores")])
    print(table(heads, rows))
    print()
    heads = ["work", "pairs", "efficiency median", "min", "max", "q1", "q3", "of totals", "200-run median",
             "pool part", "run part", "cpu/run vs A"]
    rows = []
    for res in [main_res, *controls]:
        for m, sm in res["summary"].items():
            e = sm["efficiency"]
            rows.append([f"{res['label']} {m}/A", e["n"], e["median"], e["min"], e["max"], e["q1"], e["q3"],
                         sm["efficiency_of_totals"], sm["efficiency_200"]["median"], sm["pool_part"]["median"],
                         sm["run_part"]["median"], sm["cpu_per_run_b_over_a"]["median"]])
    print(table(heads, rows))
    print(f"\nCPU: everything {self_cpu + kids_cpu:.1f} s (this process {self_cpu:.1f} s, the pools' workers "
          f"{kids_cpu:.1f} s) for {runs_cpu:.1f} s in the tasks themselves; workers started: A {started['A']}, "
          f"B {started['B']}; an outcome pickles to {outcome_pickle_bytes:.0f} bytes; wall {total_wall:.0f} s")
    print(f"results identical on A and B: {identical}")
    write_result("efficiency", {
        "scenario": args.scenario, "rounds": args.rounds, "round_runs": n, "control_rounds": args.control_rounds,
        "recycle_after": ex.RECYCLE_AFTER_JOBS, "recycle_rss_mb": ex.RECYCLE_ABOVE_RSS_MB,
        "in_flight_per_worker": ex.IN_FLIGHT_PER_WORKER, "warm_s": warm_s, "calibration": cal,
        "runs": main_res, "controls": controls, "identical": identical, "cpu_s": {
            "this_process": self_cpu, "workers": kids_cpu, "in_tasks": runs_cpu},
        "workers_started": started, "outcome_pickle_bytes": outcome_pickle_bytes, "wall_s": total_wall},
        args.out)
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())

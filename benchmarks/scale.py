"""Scale of ``heliturn validate``: wall time, peak memory and disk use against the number of runs.

    python benchmarks/scale.py [--monte-carlo N [N ...]] [--workers W] [--repeat R] [--recycle on off]
                               [--executor local ray] [--out FILE]

Each N runs ``heliturn validate WEIGHTS --demos DEMOS --monte-carlo N`` over the shipped 4-scenario
validation suite (4 N flights) as a subprocess, sampling every 0.2 s the resident memory of the command
and of its whole process tree (psutil), and measures the report folder's size afterwards. The weights and
demonstrations are made once, from the bundled pilot logs (``extract`` + ``tune``, planned turns), into a
work folder. With several N and ``--repeat``, the runs are interleaved (N1, N2, N1, N2, ...) so that a
changing machine load falls on every N alike. Memory flat in N: the parent's peak does not grow with N.
Each sample also reads how many runs ``results.jsonl`` holds, so that every worker's RSS is known against
the runs done: ``worker_rss_by_decile`` is the largest worker's RSS over each tenth of the runs (the first
tenth against the last one is the growth in N), ``workers`` each worker process's first and peak RSS and
the runs done while it lived, ``timeline`` a sample every ~2 s. ``--recycle off`` runs the same command
with the local pool's worker recycling switched off (``harness.ci.executor.RECYCLE_AFTER_JOBS`` and
``RECYCLE_ABOVE_RSS_MB`` set to None in the command's process), for an A/B in one sitting. ``--executor local
ray`` runs each measurement with each executor in turn (``--executor ray``: Ray started and stopped by the
command itself, as a user without a cluster runs it) and gives Ray's overhead against the local pool as the
command's wall time, start-up and shut-down of each included, per repeat: the figure a user sees, where
``benchmarks/parallel.py`` times ``run_jobs`` inside a process that has warmed up already.
``--report-runs`` then measures the reports alone (validate's report and plots, ``--json``, JUnit) over
results files of 20, 100 and 1,000 runs made from the first measurement's, without flying them.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, table, write_result

SAMPLE_S = 0.2


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT), CI="true", RERUN_ANALYTICS="0", MPLBACKEND="Agg")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "harness.cli", *args]


_NO_RECYCLE = ("import sys; from harness.cli import main; import harness.ci.executor as e; "  # the CLI first: BLAS
               "e.RECYCLE_AFTER_JOBS = None; e.RECYCLE_ABOVE_RSS_MB = None; sys.exit(main(sys.argv[1:]))")


def _cli_no_recycle(*args: str) -> list[str]:
    return [sys.executable, "-c", _NO_RECYCLE, *args]


class _LineCounter:
    """Complete lines in a growing file (results.jsonl, header excluded), read incrementally."""

    def __init__(self, path: Path) -> None:
        self.path, self.offset, self.lines = path, 0, 0

    def __call__(self) -> int:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                chunk = fh.read()
        except OSError:
            return max(0, self.lines - 1)
        self.lines += chunk.count(b"\n")
        self.offset += len(chunk)
        return max(0, self.lines - 1)


def prepare(work: Path) -> tuple[Path, Path]:
    from harness.demo import bundled_demo_logs

    demos, weights = work / "demos.json", work / "weights.toml"
    subprocess.run(_cli("extract", *map(str, bundled_demo_logs()), "-o", str(demos)), env=_env(), check=True,
                   stdout=subprocess.DEVNULL)
    subprocess.run(_cli("tune", str(demos), "-o", str(weights)), env=_env(), check=True, stdout=subprocess.DEVNULL)
    return weights, demos


def _tree_rss(proc) -> tuple[int, int, int, dict[int, int]]:
    """(RSS of the process, of it and all its descendants, of the largest descendant, RSS per descendant
    pid) in bytes; vanished processes count 0."""
    import psutil

    try:
        own = proc.memory_info().rss
        kids = proc.children(recursive=True)
    except psutil.Error:
        return 0, 0, 0, {}
    total, largest, per = own, 0, {}
    for k in kids:
        try:
            rss = k.memory_info().rss
        except psutil.Error:
            continue
        total += rss
        largest = max(largest, rss)
        per[k.pid] = rss
    return own, total, largest, per


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def measure(weights: Path, demos: Path, n: int, workers: int, report: Path, recycle: bool = True,
            executor: str = "local") -> dict:
    import psutil

    cli = _cli if recycle else _cli_no_recycle
    argv = cli("validate", str(weights), "--demos", str(demos), "--monte-carlo", str(n), "--report", str(report),
               "--workers", str(workers), "--executor", executor, "--quiet",
               "--json", str(report.parent / f"{report.name}.json"))
    t0 = time.perf_counter()
    p = subprocess.Popen(argv, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ps = psutil.Process(p.pid)
    runs_done = _LineCounter(report / "runs" / "results.jsonl")
    peak_own = peak_tree = peak_child = 0
    workers_seen: dict[int, dict] = {}
    deciles = [0.0] * 10  # the largest worker's RSS while runs [k N/10, (k+1) N/10) were being flown
    timeline, last_t = [], -1e9
    while p.poll() is None:
        own, tree, child, per = _tree_rss(ps)
        peak_own, peak_tree, peak_child = max(peak_own, own), max(peak_tree, tree), max(peak_child, child)
        done = runs_done()
        for pid, rss in per.items():
            w = workers_seen.setdefault(pid, {"pid": pid, "first_rss_mb": rss / 2**20, "peak_rss_mb": 0.0,
                                              "runs_done_from": done})
            w["peak_rss_mb"], w["runs_done_to"] = max(w["peak_rss_mb"], rss / 2**20), done
        if per:
            d = min(9, done * 10 // (4 * n))
            deciles[d] = max(deciles[d], child / 2**20)
        now = time.perf_counter() - t0
        if now - last_t >= 2.0:
            timeline.append([round(now, 1), done, round(child / 2**20, 1), round(tree / 2**20, 1)])
            last_t = now
        time.sleep(SAMPLE_S)
    err = p.stderr.read()
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        raise SystemExit(f"validate --monte-carlo {n} failed (exit {p.returncode}): {err.strip()[-500:]}")
    results = report / "runs" / "results.jsonl"
    # the pool's workers: processes that lived through at least one run (a short-lived helper is not one)
    pool = [w for w in workers_seen.values() if w.get("runs_done_to", 0) > w["runs_done_from"]]
    return {"monte_carlo": n, "runs": 4 * n, "recycle": recycle, "executor": executor, "exit": p.returncode,
            "wall_s": wall,
            "peak_rss_parent_mb": peak_own / 2**20, "peak_rss_tree_mb": peak_tree / 2**20,
            "peak_rss_worker_mb": peak_child / 2**20,
            "worker_rss_by_decile_mb": [round(x, 1) for x in deciles],
            "worker_processes": len(pool), "workers": pool, "timeline": timeline,
            "disk_report_mb": du(report) / 2**20,
            "disk_results_jsonl_mb": results.stat().st_size / 2**20 if results.exists() else 0.0,
            "kept_rrd": len(list((report / "runs").glob("*.rrd")))}


def ray_overhead(res: list[dict]) -> dict[str, list[float]]:
    """Per (N, recycling): the ray command's wall time over the local one's, less 1, for each repeat that has
    both."""
    walls = {(r["monte_carlo"], r["recycle"], r["repeat"], r["executor"]): r["wall_s"] for r in res}
    out: dict[str, list[float]] = {}
    for (n, rc, rep, ex), wall in walls.items():
        local = walls.get((n, rc, rep, "local"))
        if ex == "ray" and local:
            out.setdefault(f"N={n} recycle {'on' if rc else 'off'}", []).append(wall / local - 1.0)
    return out


def probe_reports(src: Path, n: int, out: Path) -> dict:
    """Peak RSS of the reporting side alone: a results file of ``n`` runs (the lines of ``src`` repeated,
    renumbered; profiles kept as a suite keeps them) read back into validate's report, JSON and JUnit, in a
    fresh process (``ru_maxrss``)."""
    code = f"""
import json, resource, sys
from pathlib import Path
src, n, out = Path({str(src)!r}), {n}, Path({str(out)!r})
out.mkdir(parents=True, exist_ok=True)
head, *lines = src.read_bytes().splitlines(keepends=True)
path = out / "results.jsonl"
with open(path, "wb") as fh:
    fh.write(head)
    for i in range(n):
        rec = json.loads(lines[i % len(lines)])
        o = rec["outcome"]
        rec["order"], rec["key"], o["name"] = i, f"k{{i}}", o["name"].split("#")[0] + f"#{{i}}"
        if i >= 40 and o["passed"]:
            o["profiles"] = {{}}
        fh.write(json.dumps(rec).encode() + b"\\n")
from harness.ci.results import ResultsStore
from harness.ci.report import write_validation_report
from harness.ci.reporting import write_junit
from harness.ci.validate import ValidationResult
from planner import Weights
outs = ResultsStore(path, json.loads(head)["fingerprint"], resume=True).outcomes()
seeds = {{}}
for o in outs:
    seeds.setdefault(o.name.split("#")[0], []).append(o.seed)
res = ValidationResult(go=False, reasons=[], outcomes=outs, agreement=None, report=out / "report.md", seeds=seeds)
write_validation_report(out, res, weights=Weights(10, 1), weights_file=Path("w.toml"),
                        demo_upsilons_deg_s=[13.0, 14.0], demos=None, demos_path=None)
res.write_json(out / "v.json")
write_junit(outs, out / "j.xml")
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""
    p = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, text=True, check=True)
    return {"runs": n, "peak_rss_mb": int(p.stdout.split()[-1]) / 1024}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report-runs", type=int, nargs="*", default=[20, 100, 1000], metavar="N",
                    help="also measure the reports alone over a results file of N runs, made from the first "
                         "measurement's (default: 20 100 1000)")
    ap.add_argument("--monte-carlo", type=int, nargs="+", default=[2], metavar="N",
                    help="dispersed runs per scenario, one measurement each (default: 2)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1, help="measurements of each N, interleaved")
    ap.add_argument("--recycle", nargs="+", choices=["on", "off"], default=["on"],
                    help="worker recycling of the local pool, one measurement each, interleaved (default: on)")
    ap.add_argument("--executor", nargs="+", choices=["local", "ray"], default=["local"],
                    help="executor of the command, one measurement each, interleaved (default: local)")
    ap.add_argument("--work", help="work folder (default: a temporary one, removed)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if any(n < 1 for n in args.monte_carlo) or args.repeat < 1 or args.workers < 1:
        ap.error("--monte-carlo, --repeat and --workers take counts >= 1")
    with tempfile.TemporaryDirectory(prefix="heliturn-scale-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        weights, demos = prepare(work)
        res = []
        for r in range(args.repeat):
            for n in args.monte_carlo:
                for rc in args.recycle:
                    for ex in args.executor:
                        row = measure(weights, demos, n, args.workers, work / f"report_mc{n}_r{r}_{rc}_{ex}",
                                      recycle=rc == "on", executor=ex) | {"repeat": r}
                        res.append(row)
                        print(f"N={n} recycle {rc} {ex} repeat {r}: {row['wall_s']:.1f} s, parent peak "
                              f"{row['peak_rss_parent_mb']:.0f} MB, largest worker by tenth of the runs "
                              f"{row['worker_rss_by_decile_mb']} MB", file=sys.stderr)
        src = (work / f"report_mc{args.monte_carlo[0]}_r0_{args.recycle[0]}_{args.executor[0]}" / "runs"
               / "results.jsonl")
        reports = [probe_reports(src, n, work / f"reports_only_{n}") for n in args.report_runs]
    cols = ["monte_carlo", "runs", "recycle", "executor", "repeat", "exit", "wall_s", "peak_rss_parent_mb",
            "peak_rss_tree_mb", "peak_rss_worker_mb", "worker_processes", "disk_report_mb", "disk_results_jsonl_mb",
            "kept_rrd"]
    print(table(["N", "runs", "recycle", "executor", "rep", "exit", "wall s", "peak RSS parent MB", "peak RSS tree MB",
                 "peak RSS 1 worker MB", "worker procs", "report MB",
                 "results.jsonl MB", "kept .rrd"], [[r[c] for c in cols] for r in res]))
    print(table(["N", "recycle", "executor", "rep"] + [f"worker MB, runs {10 * k}-{10 * k + 10} %" for k in range(10)],
                [[r["monte_carlo"], r["recycle"], r["executor"], r["repeat"], *r["worker_rss_by_decile_mb"]]
                 for r in res]))
    overhead = ray_overhead(res)
    for key, per in overhead.items():
        print(f"{key}: command wall time, --executor ray against local at {args.workers} workers, per repeat: "
              + ", ".join(f"{x:+.1%}" for x in per))
    if reports:
        print(table(["runs in results.jsonl", "reports alone: peak RSS MB"],
                    [[r["runs"], r["peak_rss_mb"]] for r in reports]))
    write_result("scale", {"workers": args.workers, "suite": "shipped validation suite (4 scenarios)",
                           "sample_interval_s": SAMPLE_S, "results": res, "reports_only": reports,
                           "ray_overhead_vs_local": overhead,
                           "note": "host shared with other engineers' work: compare rows of one run"}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

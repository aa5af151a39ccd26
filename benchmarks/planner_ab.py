"""End-to-end A/B of ``TurnPlanner.plan``: this checkout against the planner package of a git revision.

The revision's ``planner/`` is extracted with ``git show`` into a temporary
folder and imported as ``planner_ref`` (its imports are package-relative),
so both run in one process, interleaved: every repeat plans every weight
ratio of the sweep with each variant, in an order rotated per repeat, cold
(``warm=False``) and warm (0.1 decade on, from the variant's own previous
solution). Variants: ``ref`` (the revision), ``new`` (this checkout,
default options), ``new_codegen`` (this checkout, ``codegen=True``; left out
without a compiler). Each variant's time is paired with ``ref``'s on the
same (repeat, ratio); the table gives median and 10th/90th percentile of
that ratio, and the largest difference to ``ref`` in upsilon, duration,
final heading and cost over the sweep.

    python benchmarks/planner_ab.py [--ref decef32] [--N 100] [--repeats 20] [--out FILE]
"""

from __future__ import annotations

import argparse
import importlib
import math
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from _common import ROOT, table, write_result  # noqa: E402  (puts the repository on sys.path)

from planner import TurnPlanner, TurnRequest, Weights, load_envelope  # noqa: E402
from planner.codegen import CodegenFallback, find_compiler  # noqa: E402

REQ = TurnRequest(airspeed_kt=70, heading_change_deg=90)
SWEEP = (-3.0, -1.0, 0.0, 1.0, 2.0, 3.0)


def import_ref(rev: str, folder: Path):
    """The ``planner`` package of git revision ``rev``, importable as ``planner_ref``."""
    names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", f"{rev}:planner"], check=True,
                           capture_output=True, text=True).stdout.split()
    pkg = folder / "planner_ref"
    pkg.mkdir()
    for n in names:
        if n.endswith(".py"):
            src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:planner/{n}"], check=True,
                                 capture_output=True, text=True).stdout
            (pkg / n).write_text(src)
    sys.path.insert(0, str(folder))
    return importlib.import_module("planner_ref")


def _m(res) -> np.ndarray:
    tr = res.trajectory
    return np.array([tr.upsilon, tr.duration, tr.delta_psi, res.cost])


def run(ref_mod, N: int, repeats: int) -> dict:
    variants = {"ref": ref_mod.TurnPlanner(ref_mod.load_envelope(), N), "new": TurnPlanner(load_envelope(), N,
                                                                                           codegen=False)}
    if find_compiler() is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("error", CodegenFallback)
            variants["new_codegen"] = TurnPlanner(load_envelope(), N, codegen=True)
    mods = {"ref": ref_mod}
    names = list(variants)
    t = {n: {"cold": [], "warm": []} for n in names}
    first: dict[str, dict] = {n: {} for n in names}
    for rep in range(repeats):
        order = names[rep % len(names):] + names[:rep % len(names)]
        for lr in SWEEP:
            for n in order:
                mod = mods.get(n)
                W = mod.Weights if mod else Weights
                R = mod.TurnRequest(REQ.airspeed_kt, REQ.heading_change_deg) if mod else REQ
                p = variants[n]
                t0 = time.perf_counter()
                r = p.plan(R, W.from_log10_ratio(lr), warm=False)
                t[n]["cold"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                p.plan(R, W.from_log10_ratio(lr + 0.1), warm=True)
                t[n]["warm"].append(time.perf_counter() - t0)
                if rep == 0:
                    first[n][lr] = _m(r)
    out = {}
    for n in names:
        row = {}
        for mode in ("cold", "warm"):
            a, b = np.array(t[n][mode]), np.array(t["ref"][mode])
            row[f"{mode}_median_ms"] = 1e3 * float(np.median(a))
            row[f"{mode}_ratio_median"] = float(np.median(a / b))
            row[f"{mode}_ratio_p10_p90"] = [float(np.percentile(a / b, 10)), float(np.percentile(a / b, 90))]
        d = np.max([np.abs(first[n][lr] - first["ref"][lr]) for lr in SWEEP], axis=0)
        row["max_diff_vs_ref"] = {"upsilon_deg_s": math.degrees(d[0]), "duration_s": float(d[1]),
                                  "delta_psi_deg": math.degrees(d[2]), "cost": float(d[3])}
        out[n] = row
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="decef32")
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="heliturn-ref-") as tmp:
        ref_mod = import_ref(args.ref, Path(tmp))
        res = run(ref_mod, args.N, args.repeats)
    rows = []
    for n, r in res.items():
        d = r["max_diff_vs_ref"]
        rows.append([n, r["cold_median_ms"], f"{r['cold_ratio_median']:.3f} [{r['cold_ratio_p10_p90'][0]:.2f}, "
                     f"{r['cold_ratio_p10_p90'][1]:.2f}]", r["warm_median_ms"],
                     f"{r['warm_ratio_median']:.3f} [{r['warm_ratio_p10_p90'][0]:.2f}, {r['warm_ratio_p10_p90'][1]:.2f}]",
                     f"{d['upsilon_deg_s']:.1e}", f"{d['duration_s']:.1e}", f"{d['delta_psi_deg']:.1e}",
                     f"{d['cost']:.1e}"])
    print(f"plan() end to end, N = {args.N}, {args.repeats} repeats x {len(SWEEP)} ratios, interleaved; ratio = "
          f"variant / ref ({args.ref}) on the same solve, median [p10, p90]")
    print(table(["variant", "cold ms", "cold ratio", "warm ms", "warm ratio", "d ups deg/s", "d T s", "d psi deg",
                 "d cost"], rows))
    write_result("planner_ab", {"ref": args.ref, "N": args.N, "repeats": args.repeats, "sweep": list(SWEEP),
                                "variants": res}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

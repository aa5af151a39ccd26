"""Wall time of the shipped scenario suite with 1 and 2 workers (and that the summaries agree).

    python benchmarks/regress.py [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import table, write_result

from harness.ci import reporting
from harness.ci.regress import load_scenarios, run_suite
from scenarios import shipped_dir


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    scen = load_scenarios([shipped_dir()])
    rows, res, summaries = [], [], []
    for w in args.workers:
        t0 = time.perf_counter()
        outcomes = run_suite(scen, workers=w, progress=False)
        wall = time.perf_counter() - t0
        s = reporting.summary_dict(outcomes)
        summaries.append(s)
        rows.append([w, len(scen), s["total"], s["passed"], s["failed"], wall])
        res.append({"workers": w, "scenarios": len(scen), "runs": s["total"], "passed": s["passed"],
                    "failed": s["failed"], "wall_s": wall})
    same = all(s == summaries[0] for s in summaries)
    print(table(["workers", "scenarios", "runs", "passed", "failed", "wall s"], rows))
    print(f"summaries identical across worker counts: {same}")
    write_result("regress", {"results": res, "summaries_identical": same}, args.out)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

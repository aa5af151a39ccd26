"""Table 1 with both tuners: planner solves, wall time and percentage error per set.

    python benchmarks/tuning.py [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import table, write_result

from tuning.table1 import run_table1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    rows, payload = [], {}
    for method in ("bracket", "algorithm1"):
        t0 = time.perf_counter()
        out = run_table1(method=method)
        total = time.perf_counter() - t0
        payload[method] = {"total_wall_s": total, "sets": [{k: v for k, v in s.items() if k != "trajectories"}
                                                          for s in out["sets"]]}
        for s in out["sets"]:
            rows.append([method, s["name"], s["planner_solves"], s["wall_s"], s["percentage_error"],
                         s["paper_percentage_error"], s["identifiable"], s["learned_wt"], s["learned_ws"]])
        rows.append([method, "total (incl. generating the sets)", "", total, "", "", "", "", ""])
    print(table(["method", "set", "solves", "wall s", "error %", "paper error %", "identifiable", "learned wt",
                 "learned ws"], rows))
    write_result("tuning", payload, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

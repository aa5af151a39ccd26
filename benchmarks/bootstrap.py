"""Bootstrap intervals of the learned ratio on Table 1's sets, for both matchers.

For each set (60 kt, 90 deg, N = 100, default smoothness term): the full-set
answer, the 95 % percentile interval of log10(w_t/w_s) and of the learned
upsilon over ``--n`` resamples (tuning.method.bootstrap), whether it is
identifiable, the demonstrations' upsilon standard deviation, planner solves
and wall time.

    python benchmarks/bootstrap.py [--n 200] [--n-profile 50] [--seed 0] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import table, write_result  # noqa: E402  (puts the repository on sys.path)

from planner import TurnPlanner, TurnRequest, load_envelope  # noqa: E402
from tuning.demos import TABLE1_SETS, generate_self_set  # noqa: E402
from tuning.method import bootstrap, fit_once  # noqa: E402

REQ = TurnRequest(airspeed_kt=60, heading_change_deg=90)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="resamples for the upsilon matcher")
    ap.add_argument("--n-profile", type=int, default=50, help="resamples for the profile matcher")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    planner = TurnPlanner(load_envelope(), 100)
    rows, payload = [], {"seed": args.seed, "sets": {}}
    for name, weights in TABLE1_SETS.items():
        demos = list(generate_self_set(list(weights), REQ, planner, name=name).demonstrations)
        payload["sets"][name] = {}
        for match, n in (("upsilon", args.n), ("profile", args.n_profile)):
            full = fit_once(demos, planner, REQ, match=match)
            t0 = time.perf_counter()
            b = bootstrap(demos, planner, REQ, n, seed=args.seed, match=match, start=full.weights)
            wall = time.perf_counter() - t0
            payload["sets"][name][match] = {"full_log10_ratio": full.weights.log10_ratio, "wall_s": wall, **b}
            rows.append([name, match, n, full.weights.log10_ratio,
                         f"[{b['log10_ratio_lo']:.3f}, {b['log10_ratio_hi']:.3f}]",
                         f"[{b['upsilon_lo_deg_s']:.3f}, {b['upsilon_hi_deg_s']:.3f}]", b["demos_upsilon_std_deg_s"],
                         b["identifiable"], b["saturated_end"] or "-", b["planner_solves"], wall])
    print(table(["set", "match", "resamples", "log10 ratio", "95 % interval", "upsilon interval deg/s",
                 "demos upsilon std", "identifiable", "saturated end", "solves", "wall s"], rows))
    write_result("bootstrap", payload, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Tuning on flown turns: how many seeds per iteration give a stable answer, and where flown and planned
tuning disagree.

    python benchmarks/flown_tuning.py [--cases calm brisk] [--seed-counts 1 2 4] [--replicas 3] [--out FILE]

For each case (a target upsilon for a turn) the bracketing tuner runs on planned turns once, then on flown
turns with K seeds per iteration, ``--replicas`` times with disjoint seed sets. Reported: the spread
(std) of the learned log10(w_t/w_s) across replicas, flights used, and the error of the flown upsilon
against the target on 4 held-out seeds for the planned-tuned and the flown-tuned weights.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

from _common import table, write_result

from harness.flown import FlownSource
from harness.sim.flight import FlightConfig, run_flight
from planner import TurnPlanner, TurnRequest, load_envelope
from tuning.tuners import PlannerSource, bracket

CASES = {
    "calm": (TurnRequest(70.0, 90.0), 8.0),  # a gentle pilot: ~27 deg of bank
    "brisk": (TurnRequest(90.0, 90.0), 25.0),  # ~40 deg of bank, fast roll-in
}
HELD_OUT = (901, 902, 903, 904)


def held_out_error(req: TurnRequest, weights, target_deg: float) -> tuple[float, float]:
    ups = [run_flight(FlightConfig(airspeed_kt=req.airspeed_kt, heading_change_deg=req.heading_change_deg,
                                   weights=weights, seed=s)).metrics["upsilon_flown_deg_s"] for s in HELD_OUT]
    mean = statistics.mean(ups)
    return mean, 100.0 * (mean - target_deg) / target_deg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--seed-counts", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--replicas", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    planner = TurnPlanner(load_envelope(), 100)
    rows, res = [], []
    for case in args.cases:
        req, target_deg = CASES[case]
        target = math.radians(target_deg)
        p = bracket(target, PlannerSource(planner, req))
        mean_p, err_p = held_out_error(req, p.weights, target_deg)
        rows.append([case, "planned", "-", p.weights.log10_ratio, 0.0, p.solves, 0, mean_p, err_p, 0.0])
        res.append({"case": case, "source": "planned", "log10_ratio": p.weights.log10_ratio, "solves": p.solves,
                    "held_out_upsilon_deg_s": mean_p, "held_out_error_pct": err_p})
        for k in args.seed_counts:
            ratios, flights, walls = [], 0, []
            for rep in range(args.replicas):
                t0 = time.perf_counter()
                with FlownSource(req, FlightConfig(), seeds=k, workers=min(k, args.workers),
                                 first_seed=1 + 100 * rep) as src:
                    f = bracket(target, src, initial=p.weights, rtol=5e-3)
                    flights += src.flights
                walls.append(time.perf_counter() - t0)
                ratios.append(f.weights.log10_ratio)
            mean_ratio = statistics.mean(ratios)
            std = statistics.stdev(ratios) if len(ratios) > 1 else 0.0
            from planner import Weights

            mean_f, err_f = held_out_error(req, Weights.from_log10_ratio(mean_ratio), target_deg)
            rows.append([case, "flown", k, mean_ratio, std, flights // args.replicas, statistics.mean(walls), mean_f,
                         err_f, max(ratios) - min(ratios)])
            res.append({"case": case, "source": "flown", "seeds": k, "log10_ratio_mean": mean_ratio,
                        "log10_ratio_std": std, "log10_ratios": ratios, "flights_per_tuning": flights / args.replicas,
                        "wall_s_per_tuning": statistics.mean(walls), "held_out_upsilon_deg_s": mean_f,
                        "held_out_error_pct": err_f})
    print(table(["case", "source", "seeds", "log10 ratio", "std across replicas", "flights/solves", "wall s",
                 "held-out flown upsilon", "error % vs target", "range"], rows))
    write_result("flown_tuning", {"targets_deg_s": {c: CASES[c][1] for c in args.cases}, "replicas": args.replicas,
                                  "results": res}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

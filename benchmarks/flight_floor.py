"""The flight floor: how much roll-rate activity (upsilon) the closed loop adds to a planned turn.

    python benchmarks/flight_floor.py [--seeds 3] [--aircraft ah1s] [--out FILE]

For each condition (calm air, light and moderate turbulence, sensor noise x3)
it flies a 90 deg turn at 70 kt for a ladder of weight ratios, over
``--seeds`` seeds, and records upsilon planned, flown (reconstructed by the
offline smoother, then smoothed like the demonstrations) and true (JSBSim's
own, smoothed the same way). The *floor* of a condition is the mean flown
upsilon of the smoothest plan on the ladder: what a flown turn shows when the
plan asks for almost no roll-rate change. Below it, flown upsilon cannot tell
plans apart. ``resolvable_above_deg_s`` is the floor that heliturn uses (the
profile's ``[flight_floor]``): the lowest planned upsilon on the ladder from
which two consecutive rungs are flown within 25 % of the plan. (Near the
roll-rate limit, turbulence drives the flown value off the plan again: that is
saturation, not the floor, hence "two consecutive" from the bottom.)
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from _common import table, write_result

from harness.sim.flight import FlightConfig, run_flight
from planner import Weights

RATIOS = (-4.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
CONDITIONS = {"calm": {}, "turbulence light": {"turbulence": "light"},
              "turbulence moderate": {"turbulence": "moderate"}, "sensor noise x3": {"sensor_noise_scale": 3.0}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--aircraft", default="ah1s")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    rows, cases = [], {}
    t0 = time.perf_counter()
    for name, kw in CONDITIONS.items():
        ladder = []
        for lr in RATIOS:
            runs = []
            for seed in range(1, args.seeds + 1):
                cfg = FlightConfig(airspeed_kt=70.0, heading_change_deg=90.0, aircraft=args.aircraft,
                                   weights=Weights.from_log10_ratio(lr), seed=seed, **kw)
                r = run_flight(cfg)
                m = r.metrics
                runs.append({"seed": seed, "status": r.status.value,
                             "upsilon_planned_deg_s": m.get("upsilon_planned_deg_s"),
                             "upsilon_flown_deg_s": m.get("upsilon_flown_deg_s"),
                             "upsilon_true_deg_s": m.get("upsilon_true_deg_s")})
            ok = [x for x in runs if x["status"] == "completed" and x["upsilon_flown_deg_s"] is not None]
            step = {"log10_ratio": lr, "runs": runs}
            for key in ("upsilon_planned_deg_s", "upsilon_flown_deg_s", "upsilon_true_deg_s"):
                vals = [x[key] for x in ok if x[key] is not None and math.isfinite(x[key])]
                step[key] = float(np.mean(vals)) if vals else None
                step[key.replace("_deg_s", "_std_deg_s")] = float(np.std(vals, ddof=1)) if len(vals) > 1 else None
            ladder.append(step)
            rows.append([name, lr, step["upsilon_planned_deg_s"], step["upsilon_flown_deg_s"],
                         step["upsilon_flown_std_deg_s"], step["upsilon_true_deg_s"],
                         100 * (step["upsilon_flown_deg_s"] / step["upsilon_planned_deg_s"] - 1)])
        floor = ladder[0]["upsilon_flown_deg_s"]
        def tracks(step: dict) -> bool:
            return abs(step["upsilon_flown_deg_s"] / step["upsilon_planned_deg_s"] - 1) <= 0.25

        resolvable = next((a["upsilon_planned_deg_s"] for a, b in zip(ladder, ladder[1:]) if tracks(a) and tracks(b)),
                          None)
        cases[name] = {"floor_flown_deg_s": floor, "floor_true_deg_s": ladder[0]["upsilon_true_deg_s"],
                       "resolvable_above_deg_s": resolvable, "ladder": ladder}
    print(table(["condition", "log10 wt/ws", "ups planned", "ups flown", "flown std", "ups true", "flown vs plan %"],
                [[r[0], r[1]] + [round(x, 3) if isinstance(x, float) else x for x in r[2:]] for r in rows]))
    print()
    print(table(["condition", "floor flown deg/s", "floor true deg/s", "resolvable above deg/s (planned)"],
                [[k, round(v["floor_flown_deg_s"], 3), round(v["floor_true_deg_s"], 3), v["resolvable_above_deg_s"]
                  and round(v["resolvable_above_deg_s"], 3)] for k, v in cases.items()]))
    write_result("flight_floor", {"aircraft": args.aircraft, "seeds": args.seeds, "turn": "90 deg at 70 kt",
                                  "wall_s": time.perf_counter() - t0, "conditions": cases})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

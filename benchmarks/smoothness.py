"""The three smoothness terms of the planner's cost, measured side by side.

For each term (planner.nlp.SMOOTHNESS_TERMS), at 60 kt and 90 deg:

* identifiable range of log10(w_t/w_s): the scan -8 .. 8 in steps of 0.25
  (cold starts, N = 100) where the optimum is on neither the roll-rate nor
  the duration bound;
* monotonicity: how often upsilon decreases from one scan point to the next
  inside that range;
* mesh convergence: upsilon at N = 50 / 100 / 200 at the range's quartiles
  (relative difference to N = 200), and the answer's dependence on N: the
  ratio learned at N = 50 and 100 for the upsilon planned at N = 200;
* solve time: median cold solve over the scan, and failed solves;
* abs_phi_dot only: upsilon across its range with the smoothing eps / 3, eps,
  3 eps (does the range come from the term or from its smoothing?);
* Table 1 (bracket, sets generated and learned with the term): percentage
  error, planner solves, identifiable.

Prints tables and writes JSON (default benchmarks/results/smoothness.json).

    python benchmarks/smoothness.py [--out FILE]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys

import numpy as np

from _common import table, write_result  # noqa: E402  (puts the repository on sys.path)

from planner import SMOOTHNESS_TERMS, PlannerInfeasible, TurnPlanner, TurnRequest, Weights, load_envelope  # noqa: E402
from tuning.table1 import run_table1  # noqa: E402
from tuning.tuners import PlannerSource, bracket  # noqa: E402

REQ = TurnRequest(airspeed_kt=60, heading_change_deg=90)
SCAN = np.arange(-8.0, 8.0 + 1e-9, 0.25)


def scan(term: str) -> dict:
    p = TurnPlanner(load_envelope(), 100, smoothness=term)
    rows, times, failed = [], [], 0
    for lr in SCAN:
        try:
            r = p.plan(REQ, Weights.from_log10_ratio(float(lr)), warm=False)
        except PlannerInfeasible:
            failed += 1
            rows.append({"log10_ratio": float(lr), "upsilon_deg_s": None, "saturation": "failed"})
            continue
        times.append(r.solve_time_s)
        rows.append({"log10_ratio": float(lr), "upsilon_deg_s": math.degrees(r.trajectory.upsilon),
                     "saturation": r.saturation, "max_bank_deg": math.degrees(r.trajectory.max_bank),
                     "duration_s": r.trajectory.duration})
    free = [r for r in rows if r["saturation"] is None]
    # the longest run of consecutive unsaturated scan points
    best: list[dict] = []
    run: list[dict] = []
    for r in rows:
        run = run + [r] if r["saturation"] is None else []
        if len(run) > len(best):
            best = run
    lo = best[0]["log10_ratio"] if best else math.nan
    hi = best[-1]["log10_ratio"] if best else math.nan
    ups = [r["upsilon_deg_s"] for r in best]
    decreases = sum(1 for a, b in zip(ups, ups[1:]) if b < a * (1 - 1e-9))
    return {"term": term, "scan": rows, "identifiable_lo": lo, "identifiable_hi": hi,
            "identifiable_decades": hi - lo if best else 0.0, "unsaturated_points": len(free),
            "decreases_in_range": decreases, "failed_solves": failed,
            "cold_solve_median_ms": 1e3 * statistics.median(times) if times else math.nan,
            "upsilon_range_deg_s": [min(ups), max(ups)] if ups else None}


def mesh(term: str, lo: float, hi: float) -> dict:
    planners = {N: TurnPlanner(load_envelope(), N, smoothness=term) for N in (50, 100, 200)}
    points = [lo + f * (hi - lo) for f in (0.25, 0.5, 0.75)]
    rows = []
    for lr in points:
        u = {N: planners[N].plan(REQ, Weights.from_log10_ratio(lr), warm=False).trajectory.upsilon
             for N in planners}
        row = {"log10_ratio": lr, **{f"upsilon_N{N}_deg_s": math.degrees(v) for N, v in u.items()},
               "rel_diff_N50": abs(u[50] - u[200]) / u[200], "rel_diff_N100": abs(u[100] - u[200]) / u[200]}
        for N in (50, 100):  # the ratio that N would learn from the N = 200 turn
            res = bracket(u[200], PlannerSource(planners[N], REQ))
            row[f"learned_lr_N{N}_error_decades"] = (abs(res.weights.log10_ratio - lr) if res.identifiable
                                                     else math.inf)
        rows.append(row)
    return {"points": rows,
            "max_rel_diff_N50": max(r["rel_diff_N50"] for r in rows),
            "max_rel_diff_N100": max(r["rel_diff_N100"] for r in rows),
            "max_lr_error_N50": max(r["learned_lr_N50_error_decades"] for r in rows),
            "max_lr_error_N100": max(r["learned_lr_N100_error_decades"] for r in rows)}


def eps_sensitivity(lo: float, hi: float) -> list[dict]:
    """abs_phi_dot only: upsilon across its range for the smoothing eps / 3, eps, 3 eps. If upsilon moves with
    eps, its identifiable range is the smoothing's doing, not the paper's term's."""
    import planner.nlp as nlp

    eps0 = nlp.ABS_EPS_RAD_S
    out = []
    try:
        for eps in (eps0 / 3, eps0, 3 * eps0):
            nlp.ABS_EPS_RAD_S = eps
            p = TurnPlanner(load_envelope(), 100, smoothness="abs_phi_dot")
            row: dict = {"eps_rad_s": eps}
            for lr in (lo, (lo + hi) / 2, hi):
                try:
                    r = p.plan(REQ, Weights.from_log10_ratio(lr), warm=False)
                    row[f"upsilon_at_{lr:g}_deg_s"] = math.degrees(r.trajectory.upsilon)
                except PlannerInfeasible as exc:
                    row[f"upsilon_at_{lr:g}_deg_s"] = f"failed ({exc.status})"
            out.append(row)
    finally:
        nlp.ABS_EPS_RAD_S = eps0
    return out


def table1(term: str) -> dict:
    out = run_table1(method="bracket", smoothness=term)
    return {"sets": [{k: s[k] for k in ("name", "percentage_error", "planner_solves", "identifiable", "converged",
                                        "learned_wt", "learned_ws", "message")}
                     | {"saturated_demos": sum(bool(t["saturation"]) for t in s["trajectories"])}
                     for s in out["sets"]]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    payload: dict = {"request": {"airspeed_kt": REQ.airspeed_kt, "heading_change_deg": REQ.heading_change_deg},
                     "terms": {}}
    rows, mrows, trows = [], [], []
    for term in SMOOTHNESS_TERMS:
        sc = scan(term)
        me = mesh(term, sc["identifiable_lo"], sc["identifiable_hi"]) if sc["identifiable_decades"] > 0 else None
        t1 = table1(term)
        payload["terms"][term] = {"scan": sc, "mesh": me, "table1": t1}
        ur = sc["upsilon_range_deg_s"]
        rows.append([term, f"{sc['identifiable_lo']:g} .. {sc['identifiable_hi']:g}", sc["identifiable_decades"],
                     f"{ur[0]:.3g} .. {ur[1]:.3g}" if ur else "-", sc["decreases_in_range"], sc["failed_solves"],
                     sc["cold_solve_median_ms"]])
        if me:
            mrows.append([term, me["max_rel_diff_N50"], me["max_rel_diff_N100"], me["max_lr_error_N50"],
                          me["max_lr_error_N100"]])
        for s in t1["sets"]:
            trows.append([term, s["name"], s["percentage_error"], s["planner_solves"], s["identifiable"],
                          s["saturated_demos"], s["learned_wt"], s["learned_ws"]])
    print(table(["term", "identifiable log10(wt/ws)", "decades", "upsilon deg/s", "decreases", "failed solves",
                 "cold ms (N=100)"], rows))
    print()
    print(table(["term", "max rel diff N50 vs N200", "N100 vs N200", "learned lr err N50 [dec]",
                 "N100 [dec]"], mrows))
    print()
    ab = payload["terms"]["abs_phi_dot"]["scan"]
    eps_rows = eps_sensitivity(ab["identifiable_lo"], ab["identifiable_hi"])
    payload["abs_phi_dot_eps_sensitivity"] = eps_rows
    print(table(list(eps_rows[0]), [list(r.values()) for r in eps_rows]))
    print()
    print(table(["term", "Table 1 set", "error %", "solves", "identifiable", "saturated demos", "learned wt",
                 "learned ws"], trows))
    write_result("smoothness", payload, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

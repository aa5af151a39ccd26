"""Reproduction of the paper's Table 1: learning weights from self-generated demonstrations."""

from __future__ import annotations

import math
import time
from typing import Any

from aircraft import DEFAULT_AIRCRAFT
from planner import DEFAULT_SMOOTHNESS, TurnPlanner, TurnRequest, load_envelope

from .tuners import PlannerSource, tune

DEFINITION = (
    "percentage_error = 100 * |upsilon(turn planned with the learned weights) - mean(upsilon(demonstrations))| "
    "/ mean(upsilon(demonstrations)), upsilon = max(roll rate) - min(roll rate) (the paper's 'roll rate profile "
    "difference'); the learned weights are compared with the per-trajectory weights only for reference, since only "
    "the ratio w_t/w_s is identifiable and the mean upsilon of ten turns is not the upsilon of the mean weights"
)


def run_table1(method: str = "bracket", airspeed_kt: float = 60.0, heading_change_deg: float = 90.0,
               nodes: int = 100, envelope_name: str = DEFAULT_AIRCRAFT,
               smoothness: str = DEFAULT_SMOOTHNESS) -> dict[str, Any]:
    """Three sets of ten self-generated turns (Table 1's per-trajectory weights) -> learned weights.

    The sets are generated and learned with the same smoothness term (``smoothness``)."""
    from .demos import TABLE1_LEARNED, TABLE1_PERCENT_ERROR, TABLE1_SETS, generate_self_set

    env = load_envelope(envelope_name)
    planner = TurnPlanner(env, nodes, smoothness=smoothness)
    req = TurnRequest(airspeed_kt=airspeed_kt, heading_change_deg=heading_change_deg)
    sets = []
    for name, weights in TABLE1_SETS.items():
        demos = generate_self_set(list(weights), req, planner, name=name)
        trajs = [{"wt": d.meta["w_t"], "ws": d.meta["w_s"], "upsilon_deg_s": math.degrees(d.upsilon),
                  "saturation": d.meta.get("saturation")} for d in demos.demonstrations]
        target = demos.mean_upsilon
        t0 = time.perf_counter()
        res = tune(target, PlannerSource(planner, req), method)
        wall = time.perf_counter() - t0
        mean_wt = sum(w.w_t for w in weights) / len(weights)
        mean_ws = sum(w.w_s for w in weights) / len(weights)
        sets.append({
            "name": name,
            "true_wt": mean_wt,
            "true_ws": mean_ws,
            "learned_wt": res.weights.w_t,
            "learned_ws": res.weights.w_s,
            "percentage_error": res.error_pct,
            "planner_solves": res.solves,
            "wall_s": wall,
            "identifiable": res.identifiable,
            "converged": res.converged,
            "message": res.message,
            "paper_learned_wt": TABLE1_LEARNED[name].w_t,
            "paper_learned_ws": TABLE1_LEARNED[name].w_s,
            "paper_percentage_error": TABLE1_PERCENT_ERROR[name],
            "upsilon_target_deg_s": math.degrees(target),
            "upsilon_learned_deg_s": math.degrees(res.upsilon_learned),
            "trajectories": trajs,
        })
    return {"definition": DEFINITION, "method": method, "smoothness": smoothness, "airspeed_kt": airspeed_kt,
            "heading_change_deg": heading_change_deg, "sets": sets}


def format_table1(out: dict[str, Any]) -> str:
    """The paper's layout: rows Traj 1..10, Learned, Percentage Error; a (wt, ws) column pair per set."""
    sets = out["sets"]
    head = "            " + "".join(f"{s['name']:^26}" for s in sets)
    sub = "            " + "".join(f"{'wt':>12} {'ws':>12} " for _ in sets)
    term = out.get("smoothness", DEFAULT_SMOOTHNESS)
    lines = [f"Table 1 ({out['method']}, smoothness {term}, {out['heading_change_deg']:g} deg at "
             f"{out['airspeed_kt']:g} kt)", head, sub]
    n = max(len(s["trajectories"]) for s in sets)
    for i in range(n):
        row = f"Traj {i + 1:<6} "
        for s in sets:
            t = s["trajectories"][i]
            mark = "*" if t["saturation"] else " "
            row += f"{t['wt']:12.4f} {t['ws']:12.4f}{mark}"
        lines.append(row)
    lines.append("Learned     " + "".join(f"{s['learned_wt']:12.4f} {s['learned_ws']:12.4f} " for s in sets))
    lines.append("Pct error   " + "".join(f"{s['percentage_error']:^26.3g}" for s in sets))
    lines.append("Paper learn " + "".join(f"{s['paper_learned_wt']:12.4f} {s['paper_learned_ws']:12.4f} " for s in sets))
    lines.append("Paper error " + "".join(f"{s['paper_percentage_error']:^26.3g}" for s in sets))
    lines.append("Solves      " + "".join(f"{s['planner_solves']:^26d}" for s in sets))
    lines.append("Wall [s]    " + "".join(f"{s['wall_s']:^26.3f}" for s in sets))
    lines.append("Identifiable" + "".join(f"{str(s['identifiable']):^26}" for s in sets))
    if any(t["saturation"] for s in sets for t in s["trajectories"]):
        lines.append("* this demonstration sits on an envelope bound (planner saturation)")
    return "\n".join(lines)

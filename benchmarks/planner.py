"""Planner benchmark: IPOPT cold and warm solves for N in 50/100/200, and SLSQP at N=50.

Prints a table and writes JSON (default benchmarks/results/planner.json).

    python benchmarks/planner.py [--repeats 20] [--out FILE]

Cold: a fresh initial guess for each solve (the planner object, i.e. the
compiled NLP, is reused: weights are parameters). Warm: a re-solve after a
weight change of 0.1 decade, warm-started from the previous solution. SLSQP:
scipy.optimize.minimize(method="SLSQP") on the same transcription with the
same CasADi derivatives, variables scaled to O(1) (unscaled, it fails or
stops at a wrong optimum), checked against IPOPT's optimum.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import numpy as np

from _common import write_result  # noqa: E402  (puts the repository on sys.path)

from planner import TurnPlanner, TurnRequest, Weights, load_envelope  # noqa: E402

REQ = TurnRequest(airspeed_kt=70, heading_change_deg=90)


def bench_ipopt(N: int, repeats: int) -> dict:
    p = TurnPlanner(load_envelope(), N)
    cold, warm, iters_c, iters_w = [], [], [], []
    for i in range(repeats):
        lr = 1.0 + 0.05 * (i % 5)
        r = p.plan(REQ, Weights.from_log10_ratio(lr), warm=False)
        cold.append(r.solve_time_s)
        iters_c.append(r.iterations)
        r2 = p.plan(REQ, Weights.from_log10_ratio(lr + 0.1), warm=True)
        warm.append(r2.solve_time_s)
        iters_w.append(r2.iterations)
    return {
        "N": N,
        "cold_median_ms": 1e3 * statistics.median(cold),
        "warm_median_ms": 1e3 * statistics.median(warm),
        "cold_iterations_median": statistics.median(iters_c),
        "warm_iterations_median": statistics.median(iters_w),
        "repeats": repeats,
        "upsilon_deg_s": math.degrees(r2.trajectory.upsilon),
        "cost": r2.cost,
    }


def bench_slsqp(N: int, repeats: int) -> dict:
    from scipy.optimize import minimize

    p = TurnPlanner(load_envelope(), N)
    w = Weights.from_log10_ratio(1.1)
    ref = p.plan(REQ, w, warm=False)
    tx = p._transcription(False)
    fns = tx.functions()
    lbx, ubx = p._bounds(REQ, tx)
    z0 = p._initial_guess(REQ, tx)
    wn = w.normalized(1.0)
    par = np.array([wn.w_t, wn.w_s, REQ.airspeed_mps])
    # scaling: psi ~1 rad, phi ~0.5 rad, phi_dot ~0.2 rad/s, phi_ddot ~0.1 rad/s^2, T ~ 20 s
    n1 = N + 1
    D = np.concatenate([np.tile([1.0, 0.5, 0.2], n1), np.full(N, 0.1), [20.0]])
    bounds = list(zip(lbx / D, ubx / D))
    lbg, ubg = tx.lbg, tx.ubg
    eq = lbg == ubg
    f = lambda s: float(fns["f"](s * D, par))  # noqa: E731
    df = lambda s: np.asarray(fns["grad_f"](s * D, par)).ravel() * D  # noqa: E731

    def g(s):
        return np.asarray(fns["g"](s * D, par)).ravel()

    def jg(s):
        return np.asarray(fns["jac_g"](s * D, par).full()) * D

    cons = [
        {"type": "eq", "fun": lambda s: g(s)[eq], "jac": lambda s: jg(s)[eq]},
        {"type": "ineq", "fun": lambda s: np.concatenate([g(s)[~eq] - lbg[~eq], ubg[~eq] - g(s)[~eq]]),
         "jac": lambda s: np.vstack([jg(s)[~eq], -jg(s)[~eq]])},
    ]
    times, results = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = minimize(f, np.clip(z0 / D, lbx / D, ubx / D), jac=df, bounds=bounds, constraints=cons,
                       method="SLSQP", options={"maxiter": 2000, "ftol": 1e-10})
        times.append(time.perf_counter() - t0)
        results.append(res)
    res = results[-1]
    z = res.x * D
    X, _U, _T = tx.split(z, REQ.airspeed_mps)
    ups = float(X[:, 3].max() - X[:, 3].min())
    return {
        "N": N,
        "median_ms": 1e3 * statistics.median(times),
        "repeats": repeats,
        "success": bool(res.success),
        "message": str(res.message),
        "iterations": int(res.nit),
        "cost": float(res.fun),
        "ipopt_cost": ref.cost,
        "cost_rel_diff": abs(float(res.fun) - ref.cost) / abs(ref.cost),
        "upsilon_deg_s": math.degrees(ups),
        "ipopt_upsilon_deg_s": math.degrees(ref.trajectory.upsilon),
        "ipopt_cold_ms": 1e3 * ref.solve_time_s,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--slsqp-repeats", type=int, default=3)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    rows = [bench_ipopt(N, args.repeats) for N in (50, 100, 200)]
    sl = bench_slsqp(50, args.slsqp_repeats)
    print(f"{'solver':<8} {'N':>4} {'cold ms':>9} {'warm ms':>9} {'iters c/w':>10} {'upsilon deg/s':>14}")
    for r in rows:
        print(f"{'IPOPT':<8} {r['N']:>4} {r['cold_median_ms']:9.2f} {r['warm_median_ms']:9.2f} "
              f"{r['cold_iterations_median']:>4.0f}/{r['warm_iterations_median']:<5.0f} {r['upsilon_deg_s']:14.5f}")
    print(f"{'SLSQP':<8} {sl['N']:>4} {sl['median_ms']:9.1f} {'-':>9} {sl['iterations']:>10} {sl['upsilon_deg_s']:14.5f}")
    ratio = sl["median_ms"] / rows[0]["cold_median_ms"]
    print(f"SLSQP/IPOPT at N=50 (cold): {ratio:.0f}x; SLSQP success={sl['success']}, "
          f"cost rel. diff vs IPOPT {sl['cost_rel_diff']:.2e}, upsilon {sl['upsilon_deg_s']:.5f} vs "
          f"{sl['ipopt_upsilon_deg_s']:.5f} deg/s")
    write_result("planner", {"ipopt": rows, "slsqp": sl, "slsqp_over_ipopt_cold_n50": ratio}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

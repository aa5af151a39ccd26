"""Planner benchmark: IPOPT cold and warm solves for N in 50/100/200, where a solve's time goes, and SLSQP.

Prints tables and writes JSON (default benchmarks/results/planner.json).

    python benchmarks/planner.py [--repeats 20] [--slsqp-repeats 3] [--slsqp-n100-repeats 1] [--out FILE]

Cold: a fresh initial guess for each solve (the planner object, i.e. the
compiled NLP, is reused: weights are parameters). Warm: a re-solve after a
weight change of 0.1 decade, warm-started from the previous solution. SLSQP:
scipy.optimize.minimize(method="SLSQP") on the same transcription with the
same CasADi derivatives, variables scaled to O(1) (unscaled, it fails or
stops at a wrong optimum), checked against IPOPT's optimum; at N=50 and N=100,
timed against 20 IPOPT cold solves right before and 20 right after it (wall
and process CPU time), since the load on a shared host changes by the minute.

Profile (per N, cold and warm, medians over the repeats), from the wall
clock around ``TurnPlanner.plan`` and the solver's ``stats()``:

* ``evals``: CasADi evaluations of the NLP functions IPOPT asks for
  (``t_wall_nlp_f``, ``_g``, ``_grad_f``, ``_jac_g``, ``_hess_l``);
* ``ipopt``: the rest of the solver's own time (``t_wall_total`` minus the
  evaluations): IPOPT's iterations, MUMPS and its BLAS; ``setup`` is that
  part at ``max_iter=0`` (problem structure, initial point, least-squares
  multipliers, the first factorisation), paid once per solve, and
  ``per iter`` the rest divided by the iterations;
* ``call``: the solver call minus ``t_wall_total``: CasADi's argument and
  result handling (the argument dict, conversion to DM);
* ``python``: ``plan`` minus the solver call: validation, bounds and initial
  guess, results to numpy, the Trajectory and the PlanResult.
"""

from __future__ import annotations

import os

# one BLAS thread (unless the caller says otherwise), set before numpy loads: with two OpenBLAS threads on a
# shared 2-core host, SLSQP at N=50 took anywhere from 1.4 s to 42 s wall (and up to 3,500x IPOPT's CPU time)
# as other processes came and went; IPOPT's time did not change with the setting (measured)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from _common import table, write_result  # noqa: E402  (puts the repository on sys.path)

from planner import TurnPlanner, TurnRequest, Weights, load_envelope  # noqa: E402
from planner.nlp import solver_options  # noqa: E402

EVALS = ("f", "g", "grad_f", "jac_g", "hess_l")

REQ = TurnRequest(airspeed_kt=70, heading_change_deg=90)


def bench_ipopt(N: int, repeats: int, codegen: bool = False) -> dict:
    p = TurnPlanner(load_envelope(), N, codegen=codegen)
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


def profile(N: int, repeats: int, codegen: bool = False) -> dict:
    """Where a cold and a warm solve's wall time goes (see the module docstring), medians in ms."""
    p = TurnPlanner(load_envelope(), N, codegen=codegen)
    tx = p._transcription(False)
    out = {}
    for mode in ("cold", "warm"):
        solver = tx.cold if mode == "cold" else tx.warm
        rows: dict[str, list[float]] = {k: [] for k in ("plan", "call", "total", "iters", *EVALS)}
        for i in range(repeats):
            lr = 1.0 + 0.05 * (i % 5)
            if mode == "warm":
                p.plan(REQ, Weights.from_log10_ratio(lr), warm=False)
                lr += 0.1
            t0 = time.perf_counter()
            r = p.plan(REQ, Weights.from_log10_ratio(lr), warm=mode == "warm")
            rows["plan"].append(time.perf_counter() - t0)
            st = solver.stats()
            rows["call"].append(r.solve_time_s)
            rows["total"].append(st["t_wall_total"])
            rows["iters"].append(st["iter_count"])
            for k in EVALS:
                rows[k].append(st.get(f"t_wall_nlp_{k}", 0.0))
        med = {k: statistics.median(v) for k, v in rows.items()}
        evals = {k: 1e3 * med[k] for k in EVALS}
        ev = sum(evals.values())
        ipopt = 1e3 * med["total"] - ev
        out[mode] = {"plan_ms": 1e3 * med["plan"], "python_ms": 1e3 * (med["plan"] - med["call"]),
                     "call_overhead_ms": 1e3 * (med["call"] - med["total"]), "solver_total_ms": 1e3 * med["total"],
                     "evals_ms": ev, "evals_by_function_ms": evals, "ipopt_ms": ipopt, "iterations": med["iters"]}
    # IPOPT's once-per-solve part: the same call stopped before the first iteration
    base, _ = solver_options(0)
    s0 = ca.nlpsol("setup", "ipopt", tx._nlp, base)
    lbx, ubx = p._bounds(REQ, tx)
    wn = Weights.from_log10_ratio(1.0).normalized(1.0)
    setup = []
    for _ in range(repeats):
        s0(x0=p._initial_guess(REQ, tx), p=[wn.w_t, wn.w_s, REQ.airspeed_mps], lbx=lbx, ubx=ubx, lbg=tx.lbg,
           ubg=tx.ubg)
        st = s0.stats()
        setup.append(st["t_wall_total"] - sum(st.get(f"t_wall_nlp_{k}", 0.0) for k in EVALS))
    setup_ms = 1e3 * statistics.median(setup)
    for mode in ("cold", "warm"):
        o = out[mode]
        o["ipopt_setup_ms"] = setup_ms
        o["ipopt_per_iteration_ms"] = (o["ipopt_ms"] - setup_ms) / max(o["iterations"], 1)
        o["evals_per_iteration_ms"] = o["evals_ms"] / max(o["iterations"], 1)
    return {"N": N, "repeats": repeats, "codegen_library": str(p.codegen_library), **out}


def profile_table(profs: list[dict]) -> str:
    rows = []
    for pr in profs:
        for mode in ("cold", "warm"):
            o = pr[mode]
            e = o["evals_by_function_ms"]
            rows.append([pr["N"], mode, o["plan_ms"], o["python_ms"], o["call_overhead_ms"], o["evals_ms"],
                         " ".join(f"{e[k]:.2f}" for k in EVALS), o["ipopt_ms"], o["ipopt_setup_ms"],
                         o["ipopt_per_iteration_ms"], o["evals_per_iteration_ms"], f"{o['iterations']:.0f}"])
    return table(["N", "solve", "plan ms", "python", "call", "evals", "f g grad_f jac_g hess_l", "ipopt",
                  "setup", "ipopt/iter", "evals/iter", "iters"], rows)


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
    def ipopt_cold(n=20):  # wall and CPU ms, medians: measured right beside SLSQP, so both see the same load
        wall, cpu = [], []
        for _ in range(n):
            t0, c0 = time.perf_counter(), time.process_time()
            p.plan(REQ, w, warm=False)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        return 1e3 * statistics.median(wall), 1e3 * statistics.median(cpu)

    before = ipopt_cold()
    times, cpus, results = [], [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = minimize(f, np.clip(z0 / D, lbx / D, ubx / D), jac=df, bounds=bounds, constraints=cons,
                       method="SLSQP", options={"maxiter": 2000, "ftol": 1e-10})
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        results.append(res)
    after = ipopt_cold()
    ipopt_wall = (before[0] + after[0]) / 2
    ipopt_cpu = (before[1] + after[1]) / 2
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
        "cpu_median_ms": 1e3 * statistics.median(cpus),
        "ipopt_cold_beside_ms": {"wall_before": before[0], "wall_after": after[0], "cpu_before": before[1],
                                 "cpu_after": after[1]},
        "over_ipopt_wall": 1e3 * statistics.median(times) / ipopt_wall,
        "over_ipopt_cpu": 1e3 * statistics.median(cpus) / ipopt_cpu,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--slsqp-repeats", type=int, default=3)
    ap.add_argument("--slsqp-n100-repeats", type=int, default=1)
    ap.add_argument("--codegen", action="store_true", help="IPOPT rows and profile with TurnPlanner(codegen=True)")
    ap.add_argument("--no-slsqp", action="store_true")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    rows = [bench_ipopt(N, args.repeats, args.codegen) for N in (50, 100, 200)]
    profs = [profile(N, args.repeats, args.codegen) for N in (50, 100, 200)]
    sls = [] if args.no_slsqp else [bench_slsqp(50, args.slsqp_repeats), bench_slsqp(100, args.slsqp_n100_repeats)]
    print(f"{'solver':<8} {'N':>4} {'cold ms':>9} {'warm ms':>9} {'iters c/w':>10} {'upsilon deg/s':>14}")
    for r in rows:
        print(f"{'IPOPT':<8} {r['N']:>4} {r['cold_median_ms']:9.2f} {r['warm_median_ms']:9.2f} "
              f"{r['cold_iterations_median']:>4.0f}/{r['warm_iterations_median']:<5.0f} {r['upsilon_deg_s']:14.5f}")
    for sl in sls:
        print(f"{'SLSQP':<8} {sl['N']:>4} {sl['median_ms']:9.1f} {'-':>9} {sl['iterations']:>10} "
              f"{sl['upsilon_deg_s']:14.5f}")
    ratios = {}
    for sl in sls:
        # against IPOPT cold solves timed just before and after SLSQP: the host's load varies by minutes
        ratios[f"slsqp_over_ipopt_cold_n{sl['N']}"] = sl["over_ipopt_wall"]
        b = sl["ipopt_cold_beside_ms"]
        print(f"SLSQP/IPOPT at N={sl['N']} (cold, {sl['repeats']} SLSQP repeat(s)): {sl['over_ipopt_wall']:.0f}x "
              f"wall, {sl['over_ipopt_cpu']:.0f}x CPU (IPOPT {b['wall_before']:.2f}/{b['wall_after']:.2f} ms wall "
              f"before/after); SLSQP success={sl['success']} ({sl['iterations']} iterations), "
              f"cost rel. diff vs IPOPT {sl['cost_rel_diff']:.2e}, upsilon {sl['upsilon_deg_s']:.5f} vs "
              f"{sl['ipopt_upsilon_deg_s']:.5f} deg/s")
    print("\nwhere a solve's wall time goes (ms, medians; see the module docstring)")
    print(profile_table(profs))
    slsqp = {"slsqp": sls[0], "slsqp_n100": sls[1]} if sls else {}
    blas = {v: os.environ.get(v) for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    write_result("planner", {"codegen": args.codegen, "blas_threads": blas, "ipopt": rows, "profile": profs, **slsqp, **ratios}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

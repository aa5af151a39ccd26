"""What CasADi and IPOPT offer against the planner's per-solve overhead, measured A/B against the shipped setup.

Each variant is an ``nlpsol`` of the planner's own NLP (``_Transcription``,
constant speed) with one thing changed. All variants solve the same inputs,
interleaved (every repeat runs every variant at every weight ratio, in an
order rotated per repeat), so that load from other processes on the host
hits them alike:

* cold: the planner's initial guess at log10(w_t/w_s) in ``SWEEP``;
* warm: from the shipped setup's cold solution at a ratio, a re-solve 0.1
  decade further (the planner's warm solver and options).

Variants: ``numpy`` (the shipped options, but numpy arguments converted per
call, as the planner did before), ``dm`` (the reference: constant arguments converted to
DM once, what the planner now does), ``twin`` (a second solver built exactly
like ``dm``: the noise floor of a paired ratio on this host), ``expand``
(``expand=True``; the NLP is already SX), ``codegen`` (C generated
and compiled with gcc -O1, loaded as a library: ``planner.codegen``), IPOPT's
``mu_strategy=monotone``, ``mu_oracle=loqo``, ``mumps_pivot_order`` 7 (MUMPS
chooses: IPOPT's default, and the planner's before it took 6, QAMD) and 0
(AMD), ``nlp_scaling_method=none``, ``calc_lam_p=False``; and, once,
``hessian_approximation=limited-memory`` (L-BFGS, far slower).

Exactness: per variant, the largest difference to ``dm`` over the sweep in
upsilon, duration, final heading, cost and in the decision vector. Speed:
the ratio of each solve's wall time to ``dm``'s on the same (repeat, ratio),
median and 10th/90th percentiles.

Prints tables and writes JSON (default benchmarks/results/planner_options.json).

    python benchmarks/planner_options.py [--N 100 ...] [--repeats 15] [--only VARIANT ...] [--no-lbfgs] [--out FILE]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import casadi as ca
import numpy as np

from _common import table, write_result  # noqa: E402  (puts the repository on sys.path)

from planner import TurnPlanner, TurnRequest, Weights, load_envelope  # noqa: E402
from planner.codegen import compiled_nlp  # noqa: E402

REQ = TurnRequest(airspeed_kt=70, heading_change_deg=90)
SWEEP = (-3.0, -1.0, 0.0, 1.0, 2.0, 3.0)
REF = "dm"

IPOPT_VARIANTS = {
    "mu_monotone": {"ipopt.mu_strategy": "monotone"},
    "mu_oracle_loqo": {"ipopt.mu_oracle": "loqo"},
    "pivot_auto": {"ipopt.mumps_pivot_order": 7},  # IPOPT's default, the planner's before QAMD
    "pivot_amd": {"ipopt.mumps_pivot_order": 0},
    "no_nlp_scaling": {"ipopt.nlp_scaling_method": "none"},
    "no_lam_p": {"calc_lam_p": False},
    "expand": {"expand": True},
}


def build_variants(p: TurnPlanner, only: list[str] | None = None) -> tuple[dict, dict]:
    """name -> (cold solver, warm solver, takes_dm); and build seconds per variant."""
    from planner import nlp as nlp_mod

    tx = p._transcription(False)
    base_opts, warm_opts = nlp_mod.solver_options(p.max_iter)
    # every variant has solvers of its own: two variants sharing one solver, run back to back, favour the
    # second (hot caches; 4-6 % here, measured)
    def fresh():
        return ca.nlpsol("c", "ipopt", tx._nlp, base_opts), ca.nlpsol("w", "ipopt", tx._nlp, warm_opts)

    variants = {"numpy": (*fresh(), False), "dm": (*fresh(), True), "twin": (*fresh(), True)}
    build_s = {"numpy": 0.0, "dm": 0.0, "twin": 0.0}
    t0 = time.perf_counter()
    lib = compiled_nlp(tx.cold, tx._nlp) if not only or "codegen" in only else None
    if lib is not None:
        variants["codegen"] = (ca.nlpsol("c", "ipopt", str(lib), base_opts),
                               ca.nlpsol("w", "ipopt", str(lib), warm_opts), True)
        build_s["codegen"] = time.perf_counter() - t0
    for name, extra in IPOPT_VARIANTS.items():
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        variants[name] = (ca.nlpsol("c", "ipopt", tx._nlp, {**base_opts, **extra}),
                          ca.nlpsol("w", "ipopt", tx._nlp, {**warm_opts, **extra}), True)
        build_s[name] = time.perf_counter() - t0
    return variants, build_s


def _metrics(p: TurnPlanner, tx, sol) -> dict:
    z = np.asarray(sol["x"]).ravel()
    X, _U, T = tx.split(z, REQ.airspeed_mps)
    return {"z": z, "cost": float(sol["f"]), "upsilon": float(X[:, 3].max() - X[:, 3].min()), "duration": T,
            "delta_psi": float(X[-1, 0] - X[0, 0])}


def run(N: int, repeats: int, only: list[str] | None = None) -> dict:
    p = TurnPlanner(load_envelope(), N)
    tx = p._transcription(False)
    variants, build_s = build_variants(p, only)
    lbx, ubx = p._bounds(REQ, tx)
    x0 = p._initial_guess(REQ, tx)
    lbx_dm, ubx_dm, lbg_dm, ubg_dm = ca.DM(lbx), ca.DM(ubx), ca.DM(tx.lbg), ca.DM(tx.ubg)

    def par(lr):
        wn = Weights.from_log10_ratio(lr).normalized(1.0)
        return np.array([wn.w_t, wn.w_s, REQ.airspeed_mps])

    # warm-start points: the shipped cold solution at each ratio
    starts = {}
    for lr in SWEEP:
        s = tx.cold(x0=x0, p=par(lr), lbx=lbx, ubx=ubx, lbg=tx.lbg, ubg=tx.ubg)
        starts[lr] = (s["x"], s["lam_x"], s["lam_g"])
    names = list(variants)
    rec = {n: {"cold": [], "warm": [], "cold_it": [], "warm_it": [], "evals": [], "status": set()} for n in names}
    sols: dict[str, dict] = {n: {} for n in names}
    for rep in range(repeats):
        order = names[rep % len(names):] + names[:rep % len(names)]
        for lr in SWEEP:
            for n in order:
                cold, warm, takes_dm = variants[n]
                bnd = (lbx_dm, ubx_dm, lbg_dm, ubg_dm) if takes_dm else (lbx, ubx, tx.lbg, tx.ubg)
                args = {"p": par(lr), "lbx": bnd[0], "ubx": bnd[1], "lbg": bnd[2], "ubg": bnd[3]}
                t0 = time.perf_counter()
                s = cold(x0=x0, **args)
                rec[n]["cold"].append(time.perf_counter() - t0)
                st = cold.stats()
                rec[n]["cold_it"].append(st["iter_count"])
                rec[n]["status"].add(st["return_status"])
                rec[n]["evals"].append(sum(st.get(f"t_wall_nlp_{k}", 0.0)
                                           for k in ("f", "g", "grad_f", "jac_g", "hess_l", "grad")))
                if rep == 0:
                    sols[n][lr] = _metrics(p, tx, s)
                zx, lx, lg = starts[lr]
                args["p"] = par(lr + 0.1)
                t0 = time.perf_counter()
                warm(x0=zx, lam_x0=lx, lam_g0=lg, **args)
                rec[n]["warm"].append(time.perf_counter() - t0)
                rec[n]["warm_it"].append(warm.stats()["iter_count"])
                rec[n]["status"].add(warm.stats()["return_status"])
    out = {}
    base_cold = np.array(rec[REF]["cold"])
    base_warm = np.array(rec[REF]["warm"])
    for n in names:
        r = rec[n]
        cold, warm = np.array(r["cold"]), np.array(r["warm"])
        diffs = {k: max(abs(sols[n][lr][k] - sols[REF][lr][k]) for lr in SWEEP)
                 for k in ("upsilon", "duration", "delta_psi", "cost")}
        diffs["z_max_abs"] = max(float(np.max(np.abs(sols[n][lr]["z"] - sols[REF][lr]["z"]))) for lr in SWEEP)
        out[n] = {
            "cold_median_ms": 1e3 * float(np.median(cold)),
            "cold_p10_p90_ms": [1e3 * float(np.percentile(cold, 10)), 1e3 * float(np.percentile(cold, 90))],
            # paired: the same (repeat, ratio) for this variant and the reference, so load cancels in part
            "cold_paired_ratio_median": float(np.median(cold / base_cold)),
            "cold_paired_ratio_p10_p90": [float(np.percentile(cold / base_cold, 10)),
                                          float(np.percentile(cold / base_cold, 90))],
            "warm_median_ms": 1e3 * float(np.median(warm)),
            "warm_paired_ratio_median": float(np.median(warm / base_warm)),
            "warm_paired_ratio_p10_p90": [float(np.percentile(warm / base_warm, 10)),
                                          float(np.percentile(warm / base_warm, 90))],
            "cold_iterations_total": int(sum(r["cold_it"][:len(SWEEP)])),
            "warm_iterations_total": int(sum(r["warm_it"][:len(SWEEP)])),
            "evals_cold_median_ms": 1e3 * float(np.median(r["evals"])),
            "statuses": sorted(r["status"]),
            "build_s": build_s[n],
            "max_diff_vs_ref": {**{k: float(v) for k, v in diffs.items()},
                                 "upsilon_deg_s": math.degrees(diffs["upsilon"])},
        }
    return out


def lbfgs_once(N: int) -> dict:
    """hessian_approximation=limited-memory, one cold solve at ratio 1: too slow to interleave."""
    from planner import nlp as nlp_mod

    p = TurnPlanner(load_envelope(), N)
    tx = p._transcription(False)
    base_opts, _ = nlp_mod.solver_options(p.max_iter)
    s = ca.nlpsol("l", "ipopt", tx._nlp, {**base_opts, "ipopt.hessian_approximation": "limited-memory"})
    wn = Weights.from_log10_ratio(1.0).normalized(1.0)
    lbx, ubx = p._bounds(REQ, tx)
    t0 = time.perf_counter()
    sol = s(x0=p._initial_guess(REQ, tx), p=[wn.w_t, wn.w_s, REQ.airspeed_mps], lbx=lbx, ubx=ubx, lbg=tx.lbg,
            ubg=tx.ubg)
    dt = time.perf_counter() - t0
    ref = p.plan(REQ, Weights.from_log10_ratio(1.0), warm=False)
    return {"N": N, "cold_ms": 1e3 * dt, "iterations": s.stats()["iter_count"],
            "status": s.stats()["return_status"], "cost": float(sol["f"]), "exact_hessian_cost": ref.cost,
            "exact_hessian_cold_ms": 1e3 * ref.solve_time_s, "exact_hessian_iterations": ref.iterations}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, action="append")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--only", action="append", help="besides numpy, dm and twin, only these variants")
    ap.add_argument("--no-lbfgs", action="store_true")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    payload = {"reference": REF, "request": {"airspeed_kt": REQ.airspeed_kt, "heading_change_deg": REQ.heading_change_deg},
               "sweep_log10_ratio": list(SWEEP), "repeats": args.repeats, "by_N": {}}
    for N in args.N or [100]:
        res = run(N, args.repeats, args.only)
        payload["by_N"][str(N)] = res
        rows = []
        for n, r in res.items():
            d = r["max_diff_vs_ref"]
            rows.append([n, r["cold_median_ms"], f"{r['cold_paired_ratio_median']:.3f} "
                         f"[{r['cold_paired_ratio_p10_p90'][0]:.2f}, {r['cold_paired_ratio_p10_p90'][1]:.2f}]",
                         r["warm_median_ms"], f"{r['warm_paired_ratio_median']:.3f} "
                         f"[{r['warm_paired_ratio_p10_p90'][0]:.2f}, {r['warm_paired_ratio_p10_p90'][1]:.2f}]",
                         f"{r['cold_iterations_total']}/{r['warm_iterations_total']}", r["evals_cold_median_ms"],
                         f"{d['upsilon_deg_s']:.1e}", f"{d['cost']:.1e}", f"{d['z_max_abs']:.1e}", r["build_s"]])
        print(f"N = {N}, {args.repeats} repeats x {len(SWEEP)} ratios, interleaved; ratio = variant / {REF} on "
              "the same solve, median [p10, p90]; d = largest difference to it over the sweep")
        print(table(["variant", "cold ms", "cold ratio", "warm ms", "warm ratio", "iters c/w", "evals ms",
                     "d ups deg/s", "d cost", "d z", "build s"], rows))
    if not args.no_lbfgs:
        lb = lbfgs_once(args.N[0] if args.N else 100)
        payload["lbfgs_once"] = lb
        print(f"L-BFGS Hessian (one cold solve, N={lb['N']}): {lb['cold_ms']:.0f} ms, {lb['iterations']} iterations, "
              f"{lb['status']}; exact Hessian {lb['exact_hessian_cold_ms']:.1f} ms, "
              f"{lb['exact_hessian_iterations']} iterations")
    write_result("planner_options", payload, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

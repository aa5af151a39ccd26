"""Which matcher recovers the generating ratio better from noisy demonstrations: upsilon or the profile?

For each of Table 1's three self-generated sets (planned at 60 kt, 90 deg,
N = 100, default smoothness term), ``--replicas`` noisy copies are made with
the noise model of the tuners' noise test (tests/test_tuners.py,
``test_learned_weights_stable_under_noise``): white Gaussian noise of
``sigma`` on the bank angle at every sample, then the section 3.3 smoothing
(a degree-11 polynomial fit of bank, roll rate its derivative;
tuning.postprocess.fit_profiles). Each replica is tuned twice:

* ``upsilon``: the bracketing search on the mean smoothed upsilon (the paper's
  objective);
* ``profile``: tuning.profile.match_profile on the mean time-aligned profile.

The error is |log10(w_t/w_s) learned - true| in decades, the true ratio being
the mean log10(w_t/w_s) of the set's ten generating weight pairs. Both figures
(upsilon error %, profile RMS) are kept for every run.

Prints a table and writes JSON (default benchmarks/results/matchers.json).

    python benchmarks/matchers.py [--replicas 20] [--sigmas 0.2 1.0] [--seed 0] [--smoothness TERM] [--out FILE]

With ``--smoothness`` the sets are generated and learned under that term
(default output then benchmarks/results/matchers_<term>.json).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from _common import table, write_result  # noqa: E402  (puts the repository on sys.path)

from planner import (  # noqa: E402
    DEFAULT_SMOOTHNESS, SMOOTHNESS_TERMS, Trajectory, TurnPlanner, TurnRequest, load_envelope)
from tuning.demos import TABLE1_SETS, generate_self_set  # noqa: E402
from tuning.method import fit_once  # noqa: E402
from tuning.postprocess import fit_profiles  # noqa: E402

REQ = TurnRequest(airspeed_kt=60, heading_change_deg=90)
MATCHES = ("upsilon", "profile")


def noisy(demo: Trajectory, sigma_rad: float, rng: np.random.Generator) -> Trajectory:
    """The demonstration with white bank noise, smoothed as section 3.3 step 2.1 does."""
    raw = Trajectory(demo.t, demo.x, demo.y, demo.z, demo.psi, demo.phi + sigma_rad * rng.standard_normal(demo.t.size),
                     demo.phi_dot, demo.v, dict(demo.meta))
    smoothed, _ = fit_profiles(raw)
    return smoothed


def run_one(demos: list[Trajectory], planner: TurnPlanner, true_lr: float, match: str) -> dict:
    t0 = time.perf_counter()
    r = fit_once(demos, planner, REQ, match=match)
    return {"match": match, "log10_ratio": r.weights.log10_ratio, "error_decades": abs(r.weights.log10_ratio - true_lr),
            "identifiable": r.identifiable, "converged": r.converged, "saturation": r.saturation,
            "upsilon_error_pct": r.error_pct, "profile_rms": r.profile_rms, "solves": r.solves,
            "wall_s": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--replicas", type=int, default=20)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.2, 1.0], help="bank noise [deg]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--smoothness", choices=list(SMOOTHNESS_TERMS), default=DEFAULT_SMOOTHNESS)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    planner = TurnPlanner(load_envelope(), 100, smoothness=args.smoothness)
    payload: dict = {"request": {"airspeed_kt": REQ.airspeed_kt, "heading_change_deg": REQ.heading_change_deg},
                     "replicas": args.replicas, "seed": args.seed, "sigmas_deg": args.sigmas,
                     "smoothness": args.smoothness,
                     "noise_model": "white Gaussian bank noise at each of the 101 samples, then a degree-11 "
                                    "polynomial fit (tuning.postprocess.fit_profiles)", "sets": {}}
    rows = []
    for name, weights in TABLE1_SETS.items():
        clean = list(generate_self_set(list(weights), REQ, planner, name=name).demonstrations)
        true_lr = float(np.mean([w.log10_ratio for w in weights]))
        entry: dict = {"true_log10_ratio": true_lr, "clean": {m: run_one(clean, planner, true_lr, m) for m in MATCHES},
                       "noisy": {}}
        for m in MATCHES:
            c = entry["clean"][m]
            rows.append([name, f"{true_lr:.3f}", "0 (clean)", m, c["error_decades"], c["error_decades"], "",
                         float(c["identifiable"]),
                         c["upsilon_error_pct"], c["profile_rms"], c["solves"]])
        for k, sigma in enumerate(args.sigmas):
            rng = np.random.default_rng([args.seed, k, list(TABLE1_SETS).index(name)])
            runs: dict[str, list[dict]] = {m: [] for m in MATCHES}
            for _ in range(args.replicas):
                demos = [noisy(d, math.radians(sigma), rng) for d in clean]
                for m in MATCHES:
                    runs[m].append(run_one(demos, planner, true_lr, m))
            entry["noisy"][f"{sigma:g}"] = runs
            for m in MATCHES:
                err = np.array([r["error_decades"] for r in runs[m]])
                rows.append([name, f"{true_lr:.3f}", f"{sigma:g}", m, float(np.median(err)), float(np.max(err)),
                             float(np.mean(err)), float(np.mean([r["identifiable"] for r in runs[m]])),
                             float(np.median([r["upsilon_error_pct"] for r in runs[m]])),
                             float(np.median([r["profile_rms"] for r in runs[m]])),
                             float(np.median([r["solves"] for r in runs[m]]))])
        payload["sets"][name] = entry
    print(table(["set", "true lr", "sigma deg", "match", "median err [dec]", "max err [dec]", "mean err [dec]",
                 "identifiable", "median upsilon err %", "median profile RMS", "median solves"], rows))
    name = "matchers" if args.smoothness == DEFAULT_SMOOTHNESS else f"matchers_{args.smoothness}"
    write_result(name, payload, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

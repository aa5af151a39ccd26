"""The online filter's and the offline reconstruction's cost, this checkout against an earlier commit, in one process.

    python benchmarks/estimator_ab.py [--baseline REF] [--current REF] [--repeats 15] [--clock cpu|wall] [--out FILE]

One default run (``FlightConfig(control_hz=HZ)``: a 90 deg turn at 70 kt, MAVLink link, the online filter)
is flown at 50 and 100 Hz and the sensor frames its flight computer received are kept. Then the parts
this benchmark is about are timed on those frames, the baseline's code (``harness/sim/estimator.py`` and
``smoother.py`` as they are at ``REF``, loaded from git under other module names) and this checkout's
taking turns, ``--repeats`` times each (``--current REF``: that commit's two files instead of this checkout's,
to measure one step between two commits):

* online filter: ``OnlineEstimator.update`` on every frame (what the loop's flight computer runs);
* offline pass: the reconstruction's second causal pass (from the first pass's biases: ``_advance`` per frame,
  or ``_run_pass`` on the packed frames where the filter is compiled, packing included);
* smoother: ``smooth_channels`` as ``reconstruct`` calls it;
* reconstruct: the whole of ``reconstruct(frames, ..., online=filter)``, as ``evaluate`` calls it.

``ratio`` is the median of the per-repeat ratios (current / baseline): on a shared host that figure is
steadier than either time. ``--clock cpu`` (default) times with this thread's CPU time, ``wall`` with the
wall clock. ``max rel diff`` compares every output of the two (estimates, the reconstructed trajectory) as
``max |a - b| / max |a|`` per series: 0 means bit for bit.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _common import ROOT, table, write_result

from harness.sim import estimator as est_now
from harness.sim import flight
from harness.sim import smoother as sm_now
from harness.sim.flight import FlightConfig, run_flight, warm_up

_TRAJ = ("t", "x", "y", "z", "psi", "phi", "phi_dot", "v")


def _modules_at(ref: str, tmp: Path, tag: str):
    """``harness.sim.estimator`` and ``.smoother`` as they are at ``ref``, as new modules of the same package."""
    mods = {}
    for name in ("estimator", "smoother"):
        path = tmp / f"{tag}_{name}.py"
        path.write_text(subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:harness/sim/{name}.py"],
                                       check=True, capture_output=True, text=True).stdout)
        spec = importlib.util.spec_from_file_location(f"harness.sim._{tag}_{name}", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        mods[name] = mod
    mods["smoother"].OnlineEstimator = mods["estimator"].OnlineEstimator  # its reconstruct runs that filter
    return mods["estimator"], mods["smoother"]


def _recorded_frames(control_hz: float):
    got = {}
    evaluate = flight.evaluate

    def keep(flown, plan, cfg):
        got.update(frames=flown.frames, config=cfg, dt_s=flown.dt_s)
        return evaluate(flown, plan, cfg)

    flight.evaluate = keep
    try:
        r = run_flight(FlightConfig(control_hz=control_hz))
    finally:
        flight.evaluate = evaluate
    assert r.ok, r.message
    return got["frames"], got["config"], got["dt_s"]


def _estimate_row(s) -> list[float]:
    return [*s.p_ned_m, *s.v_ned_mps, *s.euler_rad, *s.omega_b_rps, s.phi_dot_rps, s.airspeed_mps, s.ay_mps2]


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if np.array_equal(a, b):
        return 0.0
    scale = np.maximum(np.abs(a).max(axis=0), 1e-300)
    return float((np.abs(a - b).max(axis=0) / scale).max())


class _Parts:
    """The four timed parts for one implementation (estimator module, smoother module) on one recording."""

    def __init__(self, est_mod, sm_mod, frames, config, dt_s):
        self.est_mod, self.sm_mod, self.frames, self.config, self.dt_s = est_mod, sm_mod, frames, config, dt_s
        self.sc_args = None

    def online(self):
        e = self.est_mod.OnlineEstimator(self.config, self.dt_s)
        rows = [e.update(f) for f in self.frames]
        return e, rows

    def offline_pass(self, first):
        p = self.est_mod.OnlineEstimator(self.config, self.dt_s, initial_gyro_bias_rps=first.bg,
                                         initial_accel_bias_mps2=first.ba)
        if hasattr(p, "_run_pass"):  # the compiled filter: the frames as arrays, one kernel call (as reconstruct)
            p._run_pass(self.est_mod._pack(self.frames))
        else:
            for f in self.frames:
                p._advance(f, f.gyro_rps.tolist(), f.accel_mps2.tolist())
        return p

    def reconstruct(self, first):
        sm = self.sm_mod
        inner = sm.smooth_channels

        def keep(*a, **k):
            self.sc_args = (a, k)
            return inner(*a, **k)

        sm.smooth_channels = keep
        try:
            return sm.reconstruct(self.frames, self.config, self.dt_s, online=first)
        finally:
            sm.smooth_channels = inner

    def smoother(self):
        a, k = self.sc_args
        return self.sm_mod.smooth_channels(*a, **k)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="main", help="git commit or branch to compare with (default main)")
    ap.add_argument("--current", help="git commit to measure instead of this checkout's files")
    ap.add_argument("--repeats", type=int, default=15, help="timed repeats of each part and implementation (default 15)")
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        print("estimator_ab: --repeats must be >= 1", file=sys.stderr)
        return 2
    refs = {}
    for opt, name in (("--baseline", args.baseline), ("--current", args.current)):
        if name is None:
            continue
        ok = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet", f"{name}^{{commit}}"],
                            capture_output=True, text=True)
        if ok.returncode != 0:
            print(f"estimator_ab: {opt} {name!r} is not a commit of {ROOT}", file=sys.stderr)
            return 2
        refs[opt] = ok.stdout.strip()
    ref = refs["--baseline"]
    clock = time.thread_time if args.clock == "cpu" else time.perf_counter
    warm_up()
    rows, res = [], []
    with tempfile.TemporaryDirectory() as d:
        est_base, sm_base = _modules_at(ref, Path(d), "baseline")
        est_cur, sm_cur = _modules_at(refs["--current"], Path(d), "current") if args.current else (est_now, sm_now)
        for hz in (50.0, 100.0):
            frames, config, dt_s = _recorded_frames(hz)
            impl = {"baseline": _Parts(est_base, sm_base, frames, config, dt_s),
                    "current": _Parts(est_cur, sm_cur, frames, config, dt_s)}
            out = {}
            for name, p in impl.items():  # outputs, and a first untimed round of each
                first, est = p.online()
                out[name] = (np.array([_estimate_row(s) for s in est]), p.reconstruct(first))
            diff_est = _rel(out["baseline"][0], out["current"][0])
            diff_rec = max(_rel(getattr(out["baseline"][1], k), getattr(out["current"][1], k)) for k in _TRAJ)
            times = {name: {part: [] for part in ("online", "offline", "smoother", "reconstruct")} for name in impl}
            for _ in range(args.repeats):
                for name, p in impl.items():
                    t = times[name]
                    t0 = clock()
                    first, _ = p.online()
                    t1 = clock()
                    p.offline_pass(first)
                    t2 = clock()
                    p.smoother()
                    t3 = clock()
                    p.reconstruct(first)
                    t4 = clock()
                    for part, v in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                        t[part].append(v)
            for part, label in (("online", "online filter (update per frame)"), ("offline", "offline pass (_advance)"),
                                ("smoother", "smoother (smooth_channels)"), ("reconstruct", "reconstruct (whole)")):
                b, c = times["baseline"][part], times["current"][part]
                ratio = statistics.median(x / y for x, y in zip(c, b))
                diff = diff_est if part == "online" else diff_rec if part == "reconstruct" else ""
                rows.append([f"{hz:g}", label, statistics.median(b) * 1e3, statistics.median(c) * 1e3, ratio,
                             f"{diff:.1e}" if diff != "" else ""])
                res.append({"control_hz": hz, "part": part, "steps": len(frames), "baseline_ms": statistics.median(b) * 1e3,
                            "current_ms": statistics.median(c) * 1e3, "ratio": ratio, "baseline_runs_s": b,
                            "current_runs_s": c, **({"max_rel_diff": diff} if diff != "" else {})})
    unit = "CPU ms" if args.clock == "cpu" else "wall ms"
    current = f"{args.current} ({refs['--current'][:10]})" if args.current else "this checkout"
    print(f"baseline {args.baseline} ({ref[:10]}), current {current}, {args.repeats} repeats, {args.clock} clock")
    print(table(["control Hz", "part", f"baseline {unit}", f"current {unit}", "ratio", "max rel diff"], rows))
    write_result("estimator_ab", {"baseline": args.baseline, "baseline_commit": ref,
                                  "current": args.current or "checkout", "current_commit": refs.get("--current"),
                                  "repeats": args.repeats,
                                  "clock": args.clock, "results": res}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

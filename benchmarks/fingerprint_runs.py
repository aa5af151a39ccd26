"""Fingerprint a fixed set of flown runs: every metric and an exact sum of every series, as JSON.

Written before the harness restructuring (issue 12) and run after each
structural step: a step that only moves code must leave every number
bit-identical (sums are written with ``float.hex``). Values where the
geodetic origin enters (tlog bytes, latitudes/longitudes) are kept apart
under ``"origin"`` so that a comparison can tell the two kinds of change
apart.

Runs:

* ``right90_calm``: +90 deg at 70 kt, calm, seed 3, over MAVLink with the filter;
* ``left45_lossy``: -45 deg at 70 kt, 5 % link loss, light turbulence,
  10 kt wind from 300 deg, seed 5;
* ``accept_truth``: the controller's acceptance turn (+90 deg at 70 kt,
  log10(w_t/w_s) = 1, 5 s lead-in, 8 s lead-out) on truth feedback;
* ``pilot``: one pilot-model flight (two ~90 deg turns and a cut turn) with its tlog.

Usage::

    python benchmarks/fingerprint_runs.py -o /tmp/fp_before.json
    python benchmarks/fingerprint_runs.py -o /tmp/fp_after.json --compare /tmp/fp_before.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from _common import ROOT  # noqa: F401  (puts the repository on sys.path)


def _sum(a: np.ndarray) -> dict:
    a = np.asarray(a, dtype=float).ravel()
    fin = a[np.isfinite(a)]
    return {"n": int(a.size), "nan": int(a.size - fin.size), "sum": float(math.fsum(fin.tolist())).hex()}


def _series(d: dict) -> dict:
    return {k: _sum(v) for k, v in sorted(d.items())}


def _metrics(m: dict) -> dict:
    out = {}
    for k, v in sorted(m.items()):
        if k.endswith("_wall_s") or k == "real_time_factor":
            continue
        if isinstance(v, (float, np.floating)):
            out[k] = float(v).hex()
        elif isinstance(v, (int, bool, str)) or v is None:
            out[k] = v
        else:
            out[k] = repr(v)
    return out


def _tlog_origin(path: Path) -> dict:
    """sha256 of a tlog and the first position of each geodetic message in it."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    first: dict[str, list[float]] = {}
    while (m := conn.recv_msg()) is not None:
        t = m.get_type()
        if t in ("HIL_GPS", "HIL_STATE_QUATERNION", "GLOBAL_POSITION_INT") and t not in first:
            first[t] = [m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3]
    conn.close()
    return {"sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "first_position": first}


def _run_result(res) -> dict:
    out = {"status": res.status.value, "metrics": _metrics(res.metrics), "truth": _series(res.truth),
           "estimate": _series(res.estimate), "sensors": _series(res.sensors)}
    rec = res.reconstructed
    if rec is not None:
        out["reconstructed"] = {k: _sum(getattr(rec, k)) for k in ("t", "x", "y", "z", "psi", "phi", "phi_dot", "v")}
    return out


def closed_loop_runs(tmp: Path) -> tuple[dict, dict]:
    from planner import Weights
    try:
        from harness.sim.flight import FlightConfig, run_flight
    except ImportError:
        try:
            from harness.sim.flight import FlightConfig, run_flight
        except ImportError:  # before the loop was split
            from harness.sim.loop import FlightConfig, run_flight

    runs = {
        "right90_calm": dict(heading_change_deg=90.0, airspeed_kt=70.0, seed=3),
        "left45_lossy": dict(heading_change_deg=-45.0, airspeed_kt=70.0, seed=5, link_loss_pct=5.0,
                             turbulence="light", wind_kt=10.0, wind_from_deg=300.0),
    }
    fp, origin = {}, {}
    for name, kw in runs.items():
        tlog = tmp / f"{name}.tlog"
        res = run_flight(FlightConfig(weights=Weights.from_log10_ratio(1.0), tlog_path=str(tlog), **kw))
        fp[name] = _run_result(res)
        origin[name] = _tlog_origin(tlog)
    return fp, origin


def acceptance_truth_run() -> dict:
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope

    planner = TurnPlanner(load_envelope("ah1s"), 100)
    plan = planner.plan(TurnRequest(airspeed_kt=70.0, heading_change_deg=90.0), Weights.from_log10_ratio(1.0)).trajectory
    fly_on_truth = turn_metrics = None
    for where in ("harness.sim.truth_feedback", "harness.sim.truth_feedback"):
        try:
            mod = __import__(where, fromlist=["fly_on_truth"])
            ev = __import__(where.replace("truth_feedback", "evaluation"), fromlist=["turn_metrics"])
            fly_on_truth, turn_metrics = mod.fly_on_truth, ev.turn_metrics
            break
        except ImportError:
            continue
    if fly_on_truth is not None:  # the one loop, with truth-feedback parts
        res = fly_on_truth(plan, control_hz=50, lead_in_s=5, lead_out_s=8)
        return {"metrics": _metrics(turn_metrics(res.truth, 1000.0, 70.0, 90.0)), "truth": _series(res.truth)}
    from harness.sim.control import fly_direct, turn_metrics
    from harness.sim.jsbsim_vehicle import JsbsimVehicle

    s = fly_direct(plan, JsbsimVehicle(), control_hz=50, lead_in_s=5, lead_out_s=8)
    return {"metrics": _metrics(turn_metrics(s, 1000.0, 70.0, 90.0)), "truth": _series(s)}


def pilot_run(tmp: Path) -> tuple[dict, dict]:
    try:
        from harness.pilot.demos import DemoSettings, generate_demo_logs
    except ImportError:
        from harness.pilot import DemoSettings, generate_demo_logs
    small = DemoSettings(turns_per_flight=2, odd_turns_per_flight=0, rebank_every=0, airspeed_kt=(68.0, 72.0),
                         straight_s=(10.0, 11.0), first_straight_s=(8.0, 9.0), wind_max_kt=0.0)
    out = tmp / "demos"
    paths = generate_demo_logs(out, seed=7, n_flights=1, turns_per_flight=2, settings=small)
    manifest = json.loads((out / "manifest.json").read_text())
    for f in manifest["flights"]:  # the file hash depends on the origin: kept apart
        f.pop("sha256")
    return {"manifest": manifest}, {"flight_0": _tlog_origin(paths[0])}


def compare(a: dict, b: dict, path: str = "") -> list[str]:
    diffs = []
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                diffs.append(f"{path}/{k}: only in {'new' if k not in a else 'old'}")
            else:
                diffs.extend(compare(a[k], b[k], f"{path}/{k}"))
    elif a != b:
        diffs.append(f"{path}: {a!r} -> {b!r}")
    return diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", required=True)
    ap.add_argument("--compare", help="an earlier fingerprint: print every difference (exit 1 if any)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        loop, origin_loop = closed_loop_runs(tmp)
        pilot, origin_pilot = pilot_run(tmp)
        fp = {"runs": {**loop, "accept_truth": acceptance_truth_run(), "pilot": pilot},
              "origin": {**origin_loop, **origin_pilot}}
    Path(args.out).write_text(json.dumps(fp, indent=1, sort_keys=True) + "\n")
    print(f"written {args.out}")
    if args.compare:
        old = json.loads(Path(args.compare).read_text())
        runs = compare(old["runs"], fp["runs"], "runs")
        orig = compare(old["origin"], fp["origin"], "origin")
        print(f"runs: {len(runs)} differences; origin-dependent: {len(orig)} differences")
        for line in runs + orig:
            print("  " + line)
        return 1 if runs else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())

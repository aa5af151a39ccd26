"""The flight floor: how much roll-rate activity (upsilon) the closed loop adds to a planned turn.

    python benchmarks/flight_floor.py [--seeds 3] [--aircraft ah1s] [--set NAME:KEY=VALUE,...]...
                                      [--conditions calm,...] [--no-issue-table] [--out FILE]

For each condition (calm air, light and moderate turbulence, sensor noise x3)
it flies a 90 deg turn at 70 kt for a ladder of weight ratios, over
``--seeds`` seeds, and records upsilon planned, flown (reconstructed by the
offline smoother, then smoothed like the demonstrations) and true (JSBSim's
own roll rate, max minus min, not smoothed) and how well the turn was tracked
(bank error RMS and max, cross-track max, heading-change error; truth against
the plan). The *floor* of a condition is the mean flown upsilon of the
smoothest plan on the ladder: what a flown turn shows when the plan asks for
almost no roll-rate change. Below it, flown upsilon cannot tell plans apart.
``resolvable_above_deg_s`` is the floor that heliturn uses (the profile's
``[flight_floor]``): the lowest planned upsilon on the ladder from which two
consecutive rungs are flown within 25 % of the plan. (Near the roll-rate
limit, turbulence drives the flown value off the plan again: that is
saturation, not the floor, hence "two consecutive" from the bottom.)

Gain sets: the profile's own ``[control]`` is always flown (as ``profile``);
each ``--set NAME:KEY=VALUE,...`` flies the same runs with those ``[control]``
keys changed (through a copy of the profile in a temporary folder), so that a
before/after comparison comes out of one run, side by side, on the same seeds.
Then the issue-14 table: calm air, seed 1, the w_t/w_s pairs of
:data:`ISSUE_PAIRS`, planned / flown / true upsilon per gain set.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import table, write_result

from aircraft import ProfileError, profile_path
from harness.sim.control import load_gains
from harness.sim.flight import FlightConfig, run_flight
from planner import Weights

RATIOS = (-4.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
CONDITIONS = {"calm": {}, "turbulence light": {"turbulence": "light"},
              "turbulence moderate": {"turbulence": "moderate"}, "sensor noise x3": {"sensor_noise_scale": 3.0}}
ISSUE_PAIRS = ((1, 999), (10, 990), (100, 900), (300, 700), (700, 300), (990, 10))  # issue 14, section 4
TRACKING = ("bank_rms_err_deg", "bank_max_err_deg", "cross_track_max_m", "heading_change_error_deg")


def parse_set(text: str) -> tuple[str, dict[str, float]]:
    """``NAME:KEY=VALUE,KEY=VALUE`` -> (NAME, {KEY: VALUE}); ValueError in one line otherwise."""
    name, sep, body = text.partition(":")
    if not sep or not name or name == "profile" or not body:
        raise ValueError(f"--set {text!r}: expected NAME:KEY=VALUE[,KEY=VALUE...] with a NAME other than 'profile'")
    out = {}
    for item in body.split(","):
        key, eq, value = item.partition("=")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--set {text!r}: {item!r} is not KEY=NUMBER") from None
        if not eq:
            raise ValueError(f"--set {text!r}: {item!r} is not KEY=NUMBER")
    return name, out


def profile_with_gains(aircraft: str, overrides: dict[str, float], folder: Path, name: str) -> str:
    """A copy of ``aircraft``'s profile in ``folder`` with ``overrides`` written into its ``[control]`` table;
    checked by the controller's own loader (an unknown key or a bad value is a ProfileError)."""
    src = profile_path(aircraft)
    text = src.read_text(encoding="utf-8")
    if re.search(r"^\s*aircraft_dir\s*=", text, flags=re.M):
        raise ProfileError(f"{src}: --set needs a profile without a relative [jsbsim] aircraft_dir")
    head, sep, rest = text.partition("\n[control]\n")
    if not sep:
        raise ProfileError(f"{src}: missing [control] table")
    body, nxt, tail = rest.partition("\n[")
    for key, value in overrides.items():
        body, n = re.subn(rf"^{re.escape(key)}\s*=.*$", f"{key} = {value!r}", body, flags=re.M)
        if n != 1:
            raise ProfileError(f"{src}: [control] has no key {key!r} (from --set {name})")
    (folder / name).mkdir()
    out = folder / name / f"{src.stem}.toml"  # the same stem: notes and floors name the aircraft as before
    out.write_text(head + sep + body + nxt + tail, encoding="utf-8")
    load_gains(out)
    return str(out)


def fly_ladder(aircraft: str, seeds: int, kw: dict) -> dict:
    ladder = []
    for lr in RATIOS:
        runs = []
        for seed in range(1, seeds + 1):
            cfg = FlightConfig(airspeed_kt=70.0, heading_change_deg=90.0, aircraft=aircraft,
                               weights=Weights.from_log10_ratio(lr), seed=seed, **kw)
            r = run_flight(cfg)
            m = r.metrics
            runs.append({"seed": seed, "status": r.status.value,
                         **{k: m.get(k) for k in ("upsilon_planned_deg_s", "upsilon_flown_deg_s", "upsilon_true_deg_s")
                            + TRACKING}})
        ok = [x for x in runs if x["status"] == "completed" and x["upsilon_flown_deg_s"] is not None]
        step = {"log10_ratio": lr, "runs": runs}
        for key in ("upsilon_planned_deg_s", "upsilon_flown_deg_s", "upsilon_true_deg_s"):
            vals = [x[key] for x in ok if x[key] is not None and math.isfinite(x[key])]
            step[key] = float(np.mean(vals)) if vals else None
            step[key.replace("_deg_s", "_std_deg_s")] = float(np.std(vals, ddof=1)) if len(vals) > 1 else None
        ladder.append(step)

    def tracks(step: dict) -> bool:
        return abs(step["upsilon_flown_deg_s"] / step["upsilon_planned_deg_s"] - 1) <= 0.25

    resolvable = next((a["upsilon_planned_deg_s"] for a, b in zip(ladder, ladder[1:]) if tracks(a) and tracks(b)), None)
    every = [x for s in ladder for x in s["runs"] if x["status"] == "completed"]
    tracking = {"bank_rms_err_mean_deg": float(np.mean([x["bank_rms_err_deg"] for x in every])),
                "bank_max_err_max_deg": float(np.max([x["bank_max_err_deg"] for x in every])),
                "cross_track_max_m": float(np.max([x["cross_track_max_m"] for x in every])),
                "heading_change_error_max_deg": float(np.max([abs(x["heading_change_error_deg"]) for x in every])),
                "runs": len(every), "failed": sum(s_["status"] != "completed" for s in ladder for s_ in s["runs"])}
    return {"floor_flown_deg_s": ladder[0]["upsilon_flown_deg_s"], "floor_true_deg_s": ladder[0]["upsilon_true_deg_s"],
            "resolvable_above_deg_s": resolvable, "tracking": tracking, "ladder": ladder}


def issue_table(aircraft: str) -> list[dict]:
    rows = []
    for wt, ws in ISSUE_PAIRS:
        r = run_flight(FlightConfig(airspeed_kt=70.0, heading_change_deg=90.0, aircraft=aircraft,
                                    weights=Weights(wt, ws), seed=1))
        m = r.metrics
        rows.append({"wt": wt, "ws": ws, "status": r.status.value,
                     **{k: m.get(k) for k in ("upsilon_planned_deg_s", "upsilon_flown_deg_s", "upsilon_true_deg_s")}})
    return rows


def _r(x, nd=3):
    return round(x, nd) if isinstance(x, float) else x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--aircraft", default="ah1s")
    ap.add_argument("--set", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                    help="also fly with these [control] keys changed (repeatable)")
    ap.add_argument("--conditions", help=f"comma-separated subset of: {', '.join(CONDITIONS)}")
    ap.add_argument("--no-issue-table", action="store_true", help="skip the issue-14 w_t/w_s table")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    try:
        sets = dict(parse_set(s) for s in args.set)
        conditions = CONDITIONS
        if args.conditions:
            names = [c.strip() for c in args.conditions.split(",")]
            bad = [c for c in names if c not in CONDITIONS]
            if bad:
                raise ValueError(f"--conditions: unknown {', '.join(map(repr, bad))} (expected {', '.join(CONDITIONS)})")
            conditions = {c: CONDITIONS[c] for c in names}
        if args.seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
        tmp = tempfile.TemporaryDirectory(prefix="flight_floor_")
        profiles = {"profile": args.aircraft}
        profile_path(args.aircraft)
        for name, overrides in sets.items():
            profiles[name] = profile_with_gains(args.aircraft, overrides, Path(tmp.name), name)
    except (ValueError, ProfileError) as exc:
        print(f"flight_floor.py: error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    results: dict[str, dict] = {}
    with tmp:
        for cond, kw in conditions.items():  # gain sets side by side per condition
            for name, prof in profiles.items():
                results.setdefault(name, {"gains": sets.get(name, {}), "conditions": {}})
                results[name]["conditions"][cond] = fly_ladder(prof, args.seeds, kw)
        if not args.no_issue_table:
            for name, prof in profiles.items():
                results[name]["issue_table"] = issue_table(prof)
    rows = []
    for cond in conditions:
        for i, lr in enumerate(RATIOS):
            for name in profiles:
                s = results[name]["conditions"][cond]["ladder"][i]
                rows.append([cond, name, lr, s["upsilon_planned_deg_s"], s["upsilon_flown_deg_s"],
                             s["upsilon_flown_std_deg_s"], s["upsilon_true_deg_s"],
                             100 * (s["upsilon_flown_deg_s"] / s["upsilon_planned_deg_s"] - 1)])
    print(table(["condition", "gains", "log10 wt/ws", "ups planned", "ups flown", "flown std", "ups true",
                 "flown vs plan %"], [r[:3] + [_r(x) for x in r[3:]] for r in rows]))
    print()
    summary = []
    for cond in conditions:
        for name in profiles:
            c = results[name]["conditions"][cond]
            tr = c["tracking"]
            summary.append([cond, name, _r(c["floor_flown_deg_s"]), _r(c["floor_true_deg_s"]),
                            _r(c["resolvable_above_deg_s"]), _r(tr["bank_rms_err_mean_deg"]),
                            _r(tr["bank_max_err_max_deg"]), _r(tr["cross_track_max_m"], 2),
                            _r(tr["heading_change_error_max_deg"]), f"{tr['failed']}/{tr['runs'] + tr['failed']}"])
    print(table(["condition", "gains", "floor flown", "floor true", "resolvable above (planned)",
                 "bank err rms mean", "bank err max", "cross-track max m", "heading err max", "failed"], summary))
    if not args.no_issue_table:
        print()
        issue = []
        for i, (wt, ws) in enumerate(ISSUE_PAIRS):
            for name in profiles:
                x = results[name]["issue_table"][i]
                p, f = x["upsilon_planned_deg_s"], x["upsilon_flown_deg_s"]
                issue.append([f"{wt} / {ws}", name, _r(p), _r(f), _r(x["upsilon_true_deg_s"]),
                              round(100 * (f / p - 1)) if p and f is not None else None])
        print("issue 14 table: 70 kt, 90 deg, calm air, seed 1 (deg/s)")
        print(table(["w_t / w_s", "gains", "ups planned", "ups flown smoothed", "ups true", "flown vs planned %"],
                    issue))
    payload = {"aircraft": args.aircraft, "seeds": args.seeds, "turn": "90 deg at 70 kt",
               "wall_s": time.perf_counter() - t0, "sets": results}
    write_result("flight_floor", payload, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

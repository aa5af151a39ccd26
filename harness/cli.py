"""The ``heliturn`` command line. Parses arguments and calls functions that tests call directly.

Every user-facing failure (bad argument, bad file, infeasible turn, lost
link, diverged simulation) is one line on stderr and a non-zero exit code
(2 for usage and input errors), never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Sequence

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_USAGE = 2


class UsageError(ValueError):
    """A bad combination of arguments."""


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage dump) and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _quiet_rerun_analytics() -> None:
    # the Rerun SDK/CLI would otherwise print a notice and phone home
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")


def _add_rerun_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--save", metavar="FILE.rrd", help="write a Rerun recording to this file")
    p.add_argument("--connect", nargs="?", const=True, default=False, metavar="URL",
                   help="stream to a running Rerun viewer (default address if no URL)")


def _emit(obj: dict[str, Any]) -> None:
    print(json.dumps(obj, indent=None, default=_json_default))


def _json_default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, (np.floating, np.integer, np.bool_)):
            return o.item()
    except ImportError:  # pragma: no cover
        pass
    if hasattr(o, "value"):
        return o.value
    return str(o)


# ---------------------------------------------------------------------------- plan
def cmd_plan(args: argparse.Namespace) -> int:
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope

    env = load_envelope(args.aircraft)
    req = TurnRequest(airspeed_kt=args.airspeed_kt, heading_change_deg=args.heading_change_deg,
                      altitude_ft=args.altitude_ft)
    req.validate(env)
    w = Weights(args.wt, args.ws)
    res = TurnPlanner(env, args.nodes).plan(req, w)
    summary = res.summary()
    if args.output:
        out = {"request": {"airspeed_kt": req.airspeed_kt, "heading_change_deg": req.heading_change_deg,
                           "altitude_ft": req.altitude_ft, "aircraft": args.aircraft, "nodes": args.nodes},
               "summary": summary, "trajectory": res.trajectory.to_dict()}
        Path(args.output).write_text(json.dumps(out, default=_json_default))
    if args.save or args.connect:
        from harness.recording import Recorder

        with Recorder.open(save_path=args.save, connect=args.connect) as rec:
            rec.send_default_blueprint("plan")
            rec.log_plan(res.trajectory)
    if args.json:
        _emit(summary)
    else:
        sat = f" (saturated: {res.saturation} bound)" if res.saturation else ""
        print(f"planned {req.heading_change_deg:+g} deg turn at {req.airspeed_kt:g} kt, "
              f"w_t={w.w_t:g} w_s={w.w_s:g} (log10 ratio {w.log10_ratio:.3f}){sat}")
        print(f"  upsilon      {summary['upsilon_deg_s']:8.3f} deg/s")
        print(f"  max bank     {summary['max_bank_deg']:8.2f} deg")
        print(f"  max roll rate{summary['max_roll_rate_deg_s']:8.2f} deg/s")
        print(f"  duration     {summary['duration_s']:8.2f} s")
        print(f"  length       {summary['length_m']:8.1f} m")
        print(f"  heading chg  {summary['delta_psi_deg']:8.3f} deg")
        print(f"  solve        {summary['solve_time_ms']:8.1f} ms, {res.iterations} IPOPT iterations ({res.solver_status})")
        for label, path in (("trajectory", args.output), ("recording", args.save)):
            if path:
                print(f"  {label} written to {path}")
    return EXIT_OK


# ---------------------------------------------------------------------------- table1
def cmd_table1(args: argparse.Namespace) -> int:
    from tuning.table1 import DEFINITION, format_table1, run_table1

    out = run_table1(method=args.method, airspeed_kt=args.airspeed_kt, heading_change_deg=args.heading_change_deg)
    if args.json:
        _emit(out)
    else:
        print(format_table1(out))
        print(f"\nPercentage error: {DEFINITION}")
    return EXIT_OK


# ---------------------------------------------------------------------------- entry
def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="heliturn", description="Learn, plan and fly coordinated helicopter turns.")
    sub = ap.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("plan", help="plan one coordinated turn with given weights")
    p.add_argument("--heading-change-deg", type=float, required=True, help="signed: + right, - left; (-180, 180]")
    p.add_argument("--airspeed-kt", type=float, required=True)
    p.add_argument("--altitude-ft", type=float, default=1000.0)
    p.add_argument("--wt", type=float, required=True, help="length weight w_t")
    p.add_argument("--ws", type=float, required=True, help="smoothness weight w_s")
    p.add_argument("--aircraft", default="ah1s", help="bundled profile name or TOML path")
    p.add_argument("--nodes", type=int, default=100, help="shooting intervals N")
    p.add_argument("-o", "--output", metavar="plan.json", help="write trajectory arrays and metrics as JSON")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _add_rerun_args(p)
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("table1", help="reproduce the paper's Table 1 on self-generated demonstrations")
    p.add_argument("--method", choices=["algorithm1", "bracket"], default="bracket")
    p.add_argument("--airspeed-kt", type=float, default=60.0)
    p.add_argument("--heading-change-deg", type=float, default=90.0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_table1)

    return ap


def _user_errors() -> tuple[type[BaseException], ...]:
    from planner import PlannerInfeasible

    errs: list[type[BaseException]] = [ValueError, PlannerInfeasible, OSError, UsageError]
    try:
        from harness.types import LinkTimeout, SimulationDiverged

        errs += [LinkTimeout, SimulationDiverged]
    except ImportError:  # pragma: no cover
        pass
    return tuple(errs)


def main(argv: Sequence[str] | None = None) -> int:
    _quiet_rerun_analytics()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("heliturn: interrupted; files written so far are kept", file=sys.stderr)
        return 130
    except _user_errors() as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"heliturn {args.command}: error: {msg}", file=sys.stderr)
        return int(getattr(exc, "exit_code", EXIT_USAGE))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

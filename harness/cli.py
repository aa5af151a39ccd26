"""The ``heliturn`` command line. Parses arguments and calls functions that tests call directly.

Every user-facing failure (bad argument, bad file, infeasible turn, lost
link, diverged simulation) is one line on stderr and a non-zero exit code
(2 for usage and input errors), never a traceback. Anything else is a bug:
its traceback is shown and the exit code is 3 (:func:`_is_user_error` says
which is which).

Size (~1,050 lines): argument parsers (with units, defaults and bounds in
every help) and one thin ``cmd_*`` function per subcommand (eleven), each
calling library functions that tests call directly; no logic of its own
beyond wiring, interrupt handling and error reporting. DESIGN.md wants only
this module to parse arguments, so the parsers stay together.
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from harness.sim.procs import one_blas_thread

one_blas_thread()  # before anything imports numpy

from aircraft import DEFAULT_AIRCRAFT  # noqa: E402

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_USAGE = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports it
DEFAULT_FLY_LOG10_RATIO = 1.0  # the weights fly flies when none are given
DEFAULT_FLY_SEED = 1
VALIDATE_MONTE_CARLO = 5  # = harness.ci.validate.DEFAULT_MONTE_CARLO (importing it here would load JSBSim)


class UsageError(ValueError):
    """A bad combination of arguments."""


# option-name suffix -> unit shown in --help (the unit is in every such option's name already)
_UNIT_SUFFIXES = (("_deg_s", "deg/s"), ("_deg", "deg"), ("_kt", "kt"), ("_ft", "ft"), ("_hz", "Hz"), ("_ms", "ms"),
                  ("_pct", "%"), ("_s", "s"))


class _HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its unit (from its name: ``--airspeed-kt`` -> [kt]) and its default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.help is argparse.SUPPRESS or not action.option_strings:
            return text
        unit = next((u for suffix, u in _UNIT_SUFFIXES if action.dest.endswith(suffix)), None)
        if unit is not None and f"[{unit}]" not in text:
            text += f" [{unit}]".replace("%", "%%")  # the help is a %-format string
        if "default" in text or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
            return text
        if action.required:
            return text + " (required)"
        if isinstance(action, argparse._StoreTrueAction):
            return text + " (default: off)"
        if action.default is None:
            return text + " (default: not set)"
        return text + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage dump) and exit code 2."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        action = super().add_argument(*args, **kwargs)
        if action.option_strings and not action.help:  # argparse shows nothing for an option without help
            name = action.dest
            for suffix, _ in _UNIT_SUFFIXES:
                if name.endswith(suffix):
                    name = name[: -len(suffix)]
                    break
            action.help = name.replace("_", " ")
        return action

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _add_rerun_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--save", metavar="FILE.rrd", help="write a Rerun recording to this file (default: none)")
    p.add_argument("--connect", nargs="?", const=True, default=False, metavar="URL",
                   help="stream to a running Rerun viewer, which must be listening (default: off; without URL: "
                        "rerun+http://127.0.0.1:9876/proxy)")


def _add_signing_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--signing-key", metavar="FILE",
                   help="sign the MAVLink link with this fixed key (32 bytes raw or 64 hex digits), for an external "
                        "peer; by default every run is signed with a fresh random key")
    g.add_argument("--no-signing", action="store_true",
                   help="fly an unsigned link (debugging only: any local process could then steer a run)")


def _signing(args: argparse.Namespace) -> dict[str, Any]:
    """FlightConfig's signing fields from the flags; a bad key file is an error before any work."""
    key_file = getattr(args, "signing_key", None)
    if key_file:
        from harness.sim.mavlink_adapter import load_signing_key

        load_signing_key(key_file)
    return {"signing_key_file": key_file, "signing": not getattr(args, "no_signing", False)}


def _add_smoothness_arg(p: argparse.ArgumentParser) -> None:
    from planner import DEFAULT_SMOOTHNESS, SMOOTHNESS_TERMS

    p.add_argument("--smoothness", choices=list(SMOOTHNESS_TERMS), default=DEFAULT_SMOOTHNESS,
                   help="smoothness term of the cost: " + "; ".join(f"{k}: {v}" for k, v in SMOOTHNESS_TERMS.items()))


def _emit(obj: dict[str, Any]) -> None:
    """One JSON object on stdout (numpy values converted, non-finite numbers as null/"inf")."""
    from planner.types import jsonable

    print(json.dumps(jsonable(obj), default=_json_default))


def _json_default(o: Any) -> Any:
    return o.value if hasattr(o, "value") else str(o)  # enums (ExitStatus) by value, anything else as text


# ---------------------------------------------------------------------------- plan
def cmd_plan(args: argparse.Namespace) -> int:
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope

    env = load_envelope(args.aircraft)
    req = TurnRequest(airspeed_kt=args.airspeed_kt, heading_change_deg=args.heading_change_deg,
                      altitude_ft=args.altitude_ft)
    req.validate(env)
    w = Weights(args.wt, args.ws)
    res = TurnPlanner(env, args.nodes, smoothness=args.smoothness).plan(req, w)
    summary = res.summary()
    if args.output:
        out = {"request": {"airspeed_kt": req.airspeed_kt, "heading_change_deg": req.heading_change_deg,
                           "altitude_ft": req.altitude_ft, "aircraft": args.aircraft, "nodes": args.nodes,
                           "smoothness": args.smoothness},
               "summary": summary, "trajectory": res.trajectory.to_dict()}
        from planner.types import jsonable

        from planner.atomic import write_text

        write_text(args.output, json.dumps(jsonable(out), default=_json_default))
    if args.save or args.connect:
        from harness.recording import Recorder

        with Recorder.open(save_path=args.save, connect=args.connect) as rec:
            rec.log_plan(res.trajectory)
    if args.json:
        _emit(summary | {"smoothness": args.smoothness})
    else:
        sat = f" (saturated: {res.saturation} bound)" if res.saturation else ""
        print(f"planned {req.heading_change_deg:+g} deg turn at {req.airspeed_kt:g} kt, "
              f"w_t={w.w_t:g} w_s={w.w_s:g} (log10 ratio {w.log10_ratio:.3f}, smoothness {args.smoothness}){sat}")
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

    out = run_table1(method=args.method, airspeed_kt=args.airspeed_kt, heading_change_deg=args.heading_change_deg,
                     smoothness=args.smoothness)
    if args.json:
        _emit(out)
    else:
        print(format_table1(out))
        print(f"\nPercentage error: {DEFINITION}")
    return EXIT_OK


# ---------------------------------------------------------------------------- fly
def _weights_from_args(args: argparse.Namespace):
    from planner import Weights

    if args.weights and (args.wt is not None or args.ws is not None):
        raise UsageError("give either --weights FILE or --wt/--ws, not both")
    if args.weights:
        from tuning.weights_file import check_aircraft, check_smoothness, load_weights

        check_smoothness(args.weights)  # fly plans with the default smoothness term
        if not args.allow_aircraft_mismatch:
            check_aircraft(args.weights, args.aircraft)
        return load_weights(args.weights, heading_change_deg=getattr(args, "heading_change_deg", None))
    if (args.wt is None) != (args.ws is None):
        raise UsageError("--wt and --ws go together")
    if args.wt is None:
        return Weights.from_log10_ratio(DEFAULT_FLY_LOG10_RATIO)
    return Weights(args.wt, args.ws)


def _weights_source(args: argparse.Namespace) -> str:
    """Where fly's weights came from, in words (printed with the result)."""
    if args.weights:
        return str(args.weights)
    if args.wt is not None:
        return "--wt/--ws"
    return "the default (no --weights or --wt/--ws given)"


def cmd_fly(args: argparse.Namespace) -> int:
    from harness.sim.flight import FlightConfig, result_to_json, run_flight, write_recording

    if args.scenario:
        return _fly_scenario(args)
    if args.sample is not None or args.demos:
        raise UsageError("--sample and --demos go with --scenario FILE")
    if args.heading_change_deg is None or args.airspeed_kt is None:
        raise UsageError("give --heading-change-deg and --airspeed-kt, or --scenario FILE")

    cfg = FlightConfig(
        airspeed_kt=args.airspeed_kt, altitude_ft=args.altitude_ft, heading_deg=args.heading_deg,
        heading_change_deg=args.heading_change_deg, weights=_weights_from_args(args), aircraft=args.aircraft,
        control_hz=args.control_hz, seed=DEFAULT_FLY_SEED if args.seed is None else args.seed,
        wind_kt=args.wind_kt, wind_from_deg=args.wind_from_deg,
        turbulence=args.turbulence, link_loss_pct=args.link_loss_pct, link_latency_ms=args.link_latency_ms,
        gcs_url=args.gcs, tlog_path=args.tlog, watchdog_s=args.watchdog_s, fc_process=args.fc_process,
        realtime_factor=args.realtime, **_signing(args),
    )
    from harness.sim.types import RunInterrupted

    try:
        result = run_flight(cfg)
    except RunInterrupted as exc:  # keep what was flown: the tlog (closed by run_flight) and a recording of it
        if exc.result is not None:
            write_recording(exc.result, args.save, args.connect, name="fly")
        kept = ", ".join(exc.result.files.values()) if exc.result is not None else (args.tlog or "")
        print("heliturn fly: interrupted" + (f"; the run so far is kept in {kept}" if kept else ""),
              file=sys.stderr)
        return EXIT_INTERRUPTED
    write_recording(result, args.save, args.connect, name="fly")
    out = result_to_json(result)
    w = cfg.weights
    out["weights"] = {"w_t": w.w_t, "w_s": w.w_s, "log10_ratio": w.log10_ratio, "source": _weights_source(args)}
    planned = result.metrics.get("upsilon_planned_deg_s")
    floor_note = None
    if planned is not None and math.isfinite(planned):
        from harness.sim.airframe import flight_floor_note, load_flight_floor

        out["flight_floor_deg_s"] = load_flight_floor(cfg.aircraft).get(
            "calm" if cfg.turbulence == "none" else cfg.turbulence)
        floor_note = flight_floor_note(cfg.aircraft, cfg.turbulence, planned)
        out["flight_floor_note"] = floor_note
    if not result.ok:  # the run ended early: say why on stderr, in one line; its files are kept
        kept = ", ".join(result.files.values())
        print(f"heliturn fly: run ended {result.status.value}: {result.message}"
              + (f" (recorded so far: {kept})" if kept else ""), file=sys.stderr)
    if args.json:
        _emit(out)
    else:
        m = result.metrics
        print(f"flew {cfg.heading_change_deg:+g} deg at {cfg.airspeed_kt:g} kt, {cfg.altitude_ft:g} ft "
              f"(seed {cfg.seed}): {result.status.value}" + ("" if result.ok else f" - {result.message}"))
        print(f"  weights: w_t={w.w_t:.6g}, w_s={w.w_s:.6g} (log10(w_t/w_s) = {w.log10_ratio:.4f}), from "
              f"{_weights_source(args)}")
        if cfg.fc_process:
            print(f"  flight-control node in its own process: commands apply one step "
                  f"({1000.0 / cfg.control_hz:g} ms) after their sample")
        rows = [("bank error RMS / max", "bank_rms_err_deg", "bank_max_err_deg", "deg"),
                ("sideslip RMS / max", "sideslip_rms_deg", "sideslip_max_deg", "deg"),
                ("altitude dev RMS / max", "altitude_rms_dev_ft", "altitude_max_dev_ft", "ft")]
        for label, a, b, unit in rows:
            if a in m:
                print(f"  {label:<30} {m[a]:7.2f} / {m[b]:7.2f} {unit}")
        for label, k, unit in (("airspeed dev max", "airspeed_max_dev_kt", "kt"),
                               ("heading change error", "heading_change_error_deg", "deg"),
                               ("cross-track max", "cross_track_max_m", "m"),
                               ("upsilon planned", "upsilon_planned_deg_s", "deg/s"),
                               ("upsilon flown (reconstructed)", "upsilon_flown_deg_s", "deg/s"),
                               ("upsilon true", "upsilon_true_deg_s", "deg/s"),
                               ("roll-rate reconstruction RMS", "recon_roll_rate_rms_deg_s", "deg/s"),
                               ("real-time factor", "real_time_factor", "x")):
            if k in m and m[k] is not None:
                print(f"  {label:<30} {m[k]:7.2f} {unit}")
        if out.get("flight_floor_deg_s") is not None:
            print(f"  {'flight floor (this condition)':<30} {out['flight_floor_deg_s']:7.2f} deg/s planned")
        if floor_note:
            print(f"  note: {floor_note}")
        for k, v in result.files.items():
            print(f"  {k} written to {v}")
    return EXIT_OK if result.ok else EXIT_FAIL


# fly's options that a scenario file sets (its [initial], [turn], [environment], [link], seed, aircraft, rate)
_FLY_OPTIONS_FROM_SCENARIO = ("heading_change_deg", "airspeed_kt", "altitude_ft", "heading_deg", "aircraft",
                              "control_hz", "wind_kt", "wind_from_deg", "turbulence", "link_loss_pct",
                              "link_latency_ms", "gcs", "realtime", "fc_process", "watchdog_s")


def _fly_scenario(args: argparse.Namespace) -> int:
    """``fly --scenario FILE [--sample K]``: one run of a suite, flown alone with the same job as inside
    ``regress``/``validate`` (same seeds, same evaluation): its metrics are the ones in the suite's
    results.jsonl. ``--weights`` (or ``--wt/--ws``) flies other weights, as ``validate`` does."""
    import shutil
    import tempfile

    from harness.ci import regress

    defaults = getattr(args, "fly_defaults", {})
    given = [o for o in _FLY_OPTIONS_FROM_SCENARIO if getattr(args, o) != defaults.get(o)]
    if given:
        raise UsageError(f"--scenario sets the flight: --{given[0].replace('_', '-')} does not combine with it")
    sc = regress.load_scenarios([args.scenario])[0]
    sc = regress.with_root_seed(sc, args.seed)  # --seed: the suite's root seed, as in regress/validate --seed
    args.aircraft = sc.aircraft  # weights learned for another aircraft are refused against the scenario's
    if args.weights or args.wt is not None or args.ws is not None:
        args.heading_change_deg = sc.turn.heading_change_deg  # a piecewise weights file picks its class
        sc = sc.with_weights(_weights_from_args(args), Path(args.weights) if args.weights else None)
    if args.sample is not None:  # sample K never depends on the count, so any count above K gives the same
        count = max(args.sample + 1, sc.monte_carlo.count if sc.monte_carlo else 0)
        sc = regress.with_monte_carlo(sc, count)
        smp = sc.sample(args.sample)
    else:
        smp = sc.nominal()
    regress.preflight([sc])
    demo_u = None
    if args.demos:
        from tuning.demos import DemoSet

        demo_u = tuple(math.degrees(u) for u in DemoSet.load(args.demos).upsilons())
    with tempfile.TemporaryDirectory(prefix="heliturn-fly-") as tmp:
        job = regress.Job(sc, smp, tmp, True, demo_u, None, args.connect, **_signing(args))
        out = regress.run_job(job)
        for key, target in (("tlog", args.tlog), ("rrd", args.save)):
            if target and out.files.get(key):
                shutil.move(out.files[key], target)
        out.files = {k: v for k, v in (("tlog", args.tlog), ("rrd", args.save)) if v and out.files.get(k)}
    doc = out.to_dict() | {"sample": smp.index, "scenario_seed": sc.seed}
    doc.pop("profiles", None)
    if args.json:
        _emit(doc)
    else:
        which = "nominal run" if smp.index is None else f"Monte Carlo sample {smp.index}"
        print(f"flew {out.name} ({which} of {args.scenario}, run seed {out.seed}): "
              f"{'PASS' if out.passed else 'FAIL'}, exit status {out.status}")
        for c in out.checks:
            print(f"  {'PASS' if c['passed'] else 'FAIL'} {c['name']}: {c['message']}")
        for k, v in sorted(out.metrics.items()):
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                print(f"  {k:<32} {v:.6g}")
        for k, v in out.files.items():
            print(f"  {k} written to {v}")
    return EXIT_OK if out.passed else EXIT_FAIL


# ---------------------------------------------------------------------------- extract
def cmd_extract(args: argparse.Namespace) -> int:
    from planner import load_envelope
    from tuning.extract import SegmentConfig
    from tuning.pipeline import NoUsableTurns, extract_demos

    if args.aircraft is not None:
        load_envelope(args.aircraft)  # a bad profile is an input error before any log is read
    try:
        ex = extract_demos(args.logs, heading_change_deg=args.heading_change_deg, tolerance_deg=args.tolerance_deg,
                           direction=args.direction, aircraft=args.aircraft,
                           segment_config=SegmentConfig() if args.max_climb_deg is None
                           else SegmentConfig(climb_angle_max_deg=args.max_climb_deg))
    except NoUsableTurns as exc:
        if exc.extraction is None:
            raise
        ex = exc.extraction
    if ex.demo_set is not None:
        ex.demo_set.save(args.output)
    if args.save or args.connect:
        from harness.recording import Recorder

        with Recorder.open(save_path=args.save, connect=args.connect) as rec:
            rec.log_extraction(ex.records, ex.rows)
            rec.log_demonstrations(ex.raw, ex.processed)
    written = args.output if ex.demo_set is not None else None
    if args.json:
        _emit(ex.to_json() | {"output": written})
    else:
        _print_extraction(ex, args)
    if written is None:
        # A readable log without a usable turn is a result (exit 1, as grep), not an input error (2).
        print(f"heliturn extract: {ex.summary_line()}; nothing written to {args.output}", file=sys.stderr)
        return EXIT_FAIL
    return EXIT_OK


def _print_extraction(ex: Any, args: argparse.Namespace) -> None:
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=f"candidate turns near {args.heading_change_deg:g} deg (tolerance {args.tolerance_deg:g} deg)")
    for col in ("flight", "t [s]", "heading chg deg", "peak bank deg", "speed kt", "climb deg", "coord ratio",
                "upsilon deg/s", "kept", "reason"):
        t.add_column(col)
    for r in ex.rows:
        ratio = r["coordination_ratio"]
        t.add_row(escape(Path(r["flight"]).name), f"{r['t_start_s']:.1f}-{r['t_end_s']:.1f}",
                  f"{r['heading_change_deg']:+.1f}", f"{r['peak_bank_deg']:.1f}", f"{r['mean_speed_kt']:.1f}",
                  f"{r['flight_path_angle_deg']:+.1f}", "-" if ratio is None else f"{ratio:.2f}",
                  "-" if r["upsilon_deg_s"] is None else f"{r['upsilon_deg_s']:.2f}",
                  "[green]yes[/green]" if r["kept"] else "[red]no[/red]", escape(r["reason"]))
    from harness.ci.reporting import output_console

    con = output_console()  # in a pipe or a CI log: whole rows, not cut to 80 columns
    con.print(t)
    ds = ex.demo_set
    if ds is None:
        return
    con.print(f"{ex.turns_kept} of {ex.turns_found} turns kept; mean upsilon "
              f"{math.degrees(ds.mean_upsilon):.3f} deg/s"
              + (f" (std {math.degrees(ds.std_upsilon):.3f})" if len(ds) > 1 else "")
              + f"; written to {escape(args.output)}")


# ---------------------------------------------------------------------------- tune
def _flown_source(args: argparse.Namespace, request):
    from dataclasses import replace

    from harness.flown import FlownSource
    from harness.sim.flight import FlightConfig

    base = FlightConfig()
    if args.scenario:
        from harness.ci.regress import load_scenarios, sample_config

        smp = load_scenarios([args.scenario])[0].nominal()
        base = sample_config(smp, weights=smp.weights or _placeholder_weights())
        base = replace(base, name=smp.name)
    base = replace(base, **_signing(args))
    return FlownSource(request, base, seeds=args.seeds, workers=min(args.seeds, 2))


def _placeholder_weights():
    """FlownSource replaces the weights at every iteration; a scenario without [weights] is fine here."""
    from planner import Weights

    return Weights(1.0, 1.0)


def _tune_one(args: argparse.Namespace, demos, label: str = ""):
    from tuning.method import learn
    from tuning.pipeline import demo_aircraft, demo_request

    if args.source == "flown" and (args.smoothness != _default_smoothness() or args.match != "upsilon"
                                   or args.bootstrap):
        raise UsageError("--source flown flies the default smoothness term matched by upsilon: "
                         "it does not combine with --smoothness, --match profile or --bootstrap")
    if args.match == "profile" and args.method != "bracket":
        raise UsageError("--match profile seeds its search with --method bracket; "
                         f"--method {args.method} does not apply to it")
    request = demo_request(demos)
    source = _flown_source(args, request) if args.source == "flown" else None
    extra: dict[str, Any] = {"method": args.method}
    if source is not None:
        extra.update({"seeds": source.seeds, "scenario": args.scenario})

    done: list[dict] = []  # every finished iteration, written out if the run is interrupted

    def progress(row: dict) -> None:
        done.append(dict(row))
        if args.json:
            return
        flown = row.get("upsilon_flown_deg_s")
        rms = row.get("profile_rms")
        print(f"  {label}iteration {row['iteration']}: log10(w_t/w_s) {row['log10_ratio']:8.4f}  upsilon planned "
              f"{row['upsilon_planned_deg_s']:.4f}" + (f", flown {flown:.4f}" if flown is not None else "")
              + f" deg/s (target {row['upsilon_target_deg_s']:.4f})"
              + (f"  profile RMS {rms:.5f}" if rms is not None else ""), flush=True)

    # on stderr, unless --quiet: flights done (of at most the search's budget), failures, elapsed, ETA;
    # bootstrap resamples done of N
    from harness.ci.progress import Progress

    flights_bar = boot_bar = None
    if source is not None:
        from harness.flown import TuningProgress
        from tuning.tuners import EVALUATION_BUDGET

        flights_bar = TuningProgress(len(source.seeds), EVALUATION_BUDGET[args.method], method=args.method,
                                     label=f"{label}tuning flights", enabled=not args.quiet)
        source.on_flight = flights_bar
    if args.bootstrap:
        boot_bar = Progress(args.bootstrap, "bootstrap resamples", enabled=not args.quiet,
                            failed_label="not identifiable")
    try:
        res, sections = learn(demos, method=args.method, match=args.match, smoothness=args.smoothness,
                              bootstrap_n=args.bootstrap, seed=args.bootstrap_seed, source=source, request=request,
                              source_name=args.source, on_iteration=progress, extra_provenance=extra,
                              aircraft=args.aircraft or demo_aircraft(demos),
                              on_resample=None if boot_bar is None else _resample_counter(boot_bar))
        if flights_bar is not None:
            flights_bar.finish(source.evaluations)
    except KeyboardInterrupt:
        for bar in (flights_bar, boot_bar):  # the last progress line before the message
            if bar is not None:
                bar.close()
        # what finished is kept, marked incomplete, beside the weights file (which is left as it was)
        if done:
            from harness.ci import reporting

            out = Path(args.output)
            path = reporting.write_json({"incomplete": True, "iterations": done, "source": args.source,
                                         "method": args.method, "demonstrations": len(demos)},
                                        out.with_name(f"{out.stem}.{label.strip().replace(' ', '') or 'tune'}"
                                                      ".incomplete.json"))
            print(f"heliturn tune: interrupted after {len(done)} iterations; {out} is left as it was, the "
                  f"iterations so far are in {path}", file=sys.stderr)
        raise
    finally:
        for bar in (flights_bar, boot_bar):
            if bar is not None:
                bar.close()
        if source is not None:
            source.close()
    if source is not None:
        from harness.sim.airframe import flight_floor_note

        note = flight_floor_note(source.base.aircraft, source.base.turbulence, math.degrees(res.upsilon_target))
        if note:
            sections["result"]["flight_floor_note"] = note
            print(f"heliturn tune: {label}{note}", file=sys.stderr)
    return res, sections


def _resample_counter(bar):
    """Bootstrap progress: one resample done, "not identifiable" counted as the bar's failures."""
    return lambda r: bar.advance(failed=not r.identifiable)


def _default_smoothness() -> str:
    from planner import DEFAULT_SMOOTHNESS

    return DEFAULT_SMOOTHNESS


def cmd_tune(args: argparse.Namespace) -> int:
    from tuning.demos import DemoSet
    from tuning.method import save
    from tuning.tuners import heading_class
    from tuning.weights_file import write_weights

    _signing(args)  # a bad key file is an input error before any work
    sets = [DemoSet.load(p) for p in args.demos]
    demos = sets[0] if len(sets) == 1 else DemoSet(
        demonstrations=tuple(d for s in sets for d in s.demonstrations), kind=sets[0].kind,
        sources=tuple(src for s in sets for src in s.sources), extraction=sets[0].extraction,
        postprocess=sets[0].postprocess)
    if args.piecewise and args.bootstrap:
        raise UsageError("--bootstrap does not combine with --piecewise")
    if len(demos) == 1:
        print("heliturn tune: warning: one demonstration has no spread: the acceptance criterion cannot be "
              "applied (epsilon 0), 'accepted' only means that the tuner converged", file=sys.stderr)
    if args.piecewise:
        groups: dict[float, list] = {}
        for d in demos.demonstrations:
            groups.setdefault(heading_class(math.degrees(d.delta_psi)), []).append(d)
        table, results = {}, {}
        for cls, ds in sorted(groups.items()):
            sub = DemoSet(demonstrations=tuple(ds), kind=demos.kind, sources=demos.sources,
                          extraction=demos.extraction, postprocess=demos.postprocess)
            res, sec = _tune_one(args, sub, label=f"{cls:g} deg ")
            results[cls] = (res, sec)
            table[cls] = {"wt": res.weights.w_t, "ws": res.weights.w_s, "log10_ratio": res.weights.log10_ratio,
                          "demonstrations": len(ds), "converged": res.converged, "identifiable": res.identifiable,
                          "upsilon_target_deg_s": math.degrees(res.upsilon_target),
                          "upsilon_learned_deg_s": math.degrees(res.upsilon_learned), "saturation": res.saturation,
                          "percentage_error": res.error_pct, "profile_rms": res.profile_rms}
        main_cls = max(groups, key=lambda c: (len(groups[c]), -abs(c - 90.0)))
        res, sec = results[main_cls]
        ok = all(r.converged for r, _ in results.values())
        target = _weights_target(args.output, ok)
        write_weights(target, res.weights, result=sec["result"] | {"piecewise_default_class_deg": main_cls},
                      provenance=sec["provenance"], criterion=sec["criterion"], validation=sec["validation"],
                      piecewise=table, smoothness=args.smoothness)
        if args.json:
            _emit({"piecewise": {f"{c:g}": v for c, v in table.items()}, "output": str(target), "converged": ok})
        else:
            for cls, row in table.items():
                print(f"{cls:5g} deg: {row['demonstrations']} demos, log10(w_t/w_s) = {row['log10_ratio']:.4f}, "
                      f"{'converged' if row['converged'] else 'NOT converged'}"
                      + ("" if row["identifiable"] else " (not identifiable)"))
            print(f"  written to {target}")
        _record_history(args, [(f"tuning/{c:g}deg", r) for c, (r, _) in results.items()])
        return EXIT_OK if ok else EXIT_FAIL
    res, sections = _tune_one(args, demos)
    target = _weights_target(args.output, res.converged)
    save(target, res, sections)
    _record_history(args, [("tuning", res)])
    boot = sections.get("bootstrap")
    summary = res.summary() | {"source": args.source, "output": str(target), "smoothness": args.smoothness,
                               "flight_floor_note": sections["result"].get("flight_floor_note"),
                               "criterion_accepted": sections["criterion"]["accepted"], "bootstrap": boot}
    if args.json:
        _emit(summary)
    else:
        status = "converged" if res.converged else ("NOT identifiable" if not res.identifiable else "not converged")
        how = args.method if args.match == "upsilon" else "profile match"
        print(f"{how} on {len(demos)} demonstrations ({args.source} turns, smoothness {args.smoothness}): {status}")
        print(f"  learned w_t = {res.weights.w_t:.6g}, w_s = {res.weights.w_s:.6g} "
              f"(log10 ratio {res.weights.log10_ratio:.4f})")
        print(f"  upsilon target {math.degrees(res.upsilon_target):.4f} deg/s, learned "
              f"{math.degrees(res.upsilon_learned):.4f} deg/s, {res.solves} planner solves")
        print(f"  upsilon error {res.error_pct:.4g} % (the paper's percentage error), profile RMS "
              f"{res.profile_rms:.4g} (fraction of the demos' mean-profile range)")
        if boot:
            print(f"  bootstrap ({boot['n']} resamples, seed {boot['seed']}): {100 * boot['confidence']:g} % interval "
                  f"log10(w_t/w_s) [{boot['log10_ratio_lo']:.4f}, {boot['log10_ratio_hi']:.4f}], upsilon "
                  f"[{boot['upsilon_lo_deg_s']:.4f}, {boot['upsilon_hi_deg_s']:.4f}] deg/s"
                  + ("" if boot["identifiable"] else f" - reaches the {boot['saturated_end']} bound"))
        print(f"  {res.message}")
        print(f"  written to {target}")
    return EXIT_OK if res.converged else EXIT_FAIL


def _weights_target(output: str, converged: bool) -> Path:
    """Where a tuning result is written: ``output`` when it converged; beside it, as
    ``NAME.not-converged.toml``, when not, so that a failed run never replaces good weights."""
    out = Path(output)
    if converged:
        return out
    beside = out.with_name(f"{out.stem}.not-converged{out.suffix or '.toml'}")
    print(f"heliturn tune: did not converge; {out} is left as it was, the result is written to {beside}",
          file=sys.stderr)
    return beside


def _record_history(args: argparse.Namespace, results: list) -> None:
    if not (args.save or args.connect):
        return
    from harness.recording import Recorder

    with Recorder.open(save_path=args.save, connect=args.connect) as rec:
        for prefix, res in results:
            rec.log_tuning_history(res.history, prefix=prefix, target_upsilon_deg_s=math.degrees(res.upsilon_target))


# ---------------------------------------------------------------------------- regress
def cmd_regress(args: argparse.Namespace) -> int:
    from harness.ci import reporting
    from harness.ci.regress import load_scenarios, preflight, run_suite

    from harness.ci.regress import SuiteInterrupted

    if args.update_baseline and not args.baseline:
        raise UsageError("--update-baseline needs --baseline FILE")
    paths = args.paths or [str(_shipped_scenarios())]
    from harness.ci.regress import with_root_seed

    scen = [with_root_seed(sc, args.seed) for sc in load_scenarios(paths, args.filter)]
    preflight(scen)  # input errors are exit 2 naming the file, not failed runs
    if args.record_dir and Path(args.record_dir).exists() and not Path(args.record_dir).is_dir():
        raise UsageError(f"{args.record_dir}: --record-dir is a file, not a folder")
    if args.baseline and not args.update_baseline and not Path(args.baseline).is_file():
        raise UsageError(f"{args.baseline}: no such baseline (give --update-baseline to create it)")
    baseline = reporting.load_baseline(args.baseline) if args.baseline else reporting.Baseline()
    record_dir = args.record_dir or "heliturn-runs"
    for stale in (args.junit, args.json):  # an earlier run's reports must never pass for this run's
        if stale:
            Path(stale).unlink(missing_ok=True)
    started, t0 = time.time(), time.perf_counter()
    try:
        outcomes = run_suite(scen, record_dir=record_dir, keep_passing=bool(args.record_dir), workers=args.workers,
                             executor=args.executor, ray_address=args.ray_address, progress=not args.quiet,
                             connect=args.connect, save=args.save, resume=args.resume, **_signing(args))
    except SuiteInterrupted as exc:  # keep what finished, marked incomplete; the baseline is not updated
        if args.junit:
            reporting.write_junit(exc.outcomes, args.junit, suite_name="heliturn.regress.incomplete",
                                  wall_s=time.perf_counter() - t0, started_unix_s=started)
        if args.json:
            reporting.write_summary_json(exc.outcomes, args.json, {"incomplete": True, "planned": exc.total})
        reporting.print_table(exc.outcomes)
        print(f"heliturn regress: {exc}; reports marked incomplete", file=sys.stderr)
        return EXIT_INTERRUPTED
    if baseline and not args.update_baseline:  # applied to each outcome as it is read from results.jsonl
        outcomes = outcomes.with_transform(reporting.baseline_check(baseline))
    if args.update_baseline:
        reporting.write_updated_baseline(outcomes, baseline, args.baseline)
    if args.junit:
        reporting.write_junit(outcomes, args.junit, started_unix_s=started, wall_s=time.perf_counter() - t0)
    if args.json:
        reporting.write_summary_json(outcomes, args.json)
    reporting.print_table(outcomes)
    failed = 0
    for o in outcomes:  # one more pass over the results file; nothing of it is kept
        if not o.passed:
            failed += 1
            if o.files:
                print(f"  {o.name}: recordings kept: {', '.join(o.files.values())}")
    return EXIT_FAIL if failed else EXIT_OK


def _shipped_scenarios() -> Path:
    from scenarios import shipped_dir

    return shipped_dir()


# ---------------------------------------------------------------------------- validate
def cmd_validate(args: argparse.Namespace) -> int:
    from harness.ci import reporting
    from harness.ci.regress import SuiteInterrupted
    from harness.ci.validate import validate

    report_dir = Path(args.report)
    for stale in ("report.md", "incomplete.json"):  # an earlier run's go/no-go must never pass for this run's
        (report_dir / stale).unlink(missing_ok=True)
    for stale in (args.junit, args.json):
        if stale:
            Path(stale).unlink(missing_ok=True)
    started = time.perf_counter()
    try:
        out = validate(args.weights_file, demos_path=args.demos, suite=args.suite, monte_carlo=args.monte_carlo,
                       report_dir=args.report, workers=args.workers, executor=args.executor,
                       ray_address=args.ray_address, progress=not args.quiet, connect=args.connect, save=args.save,
                       junit=args.junit, allow_aircraft_mismatch=args.allow_aircraft_mismatch, resume=args.resume,
                       keep_passing=args.keep_passing, root_seed=args.seed, **_signing(args))
    except SuiteInterrupted as exc:  # no go/no-go from part of a suite; what finished is kept, marked incomplete
        path = reporting.write_summary_json(exc.outcomes, report_dir / "incomplete.json",
                                            {"incomplete": True, "planned": exc.total})
        print(f"heliturn validate: {exc}; no go/no-go given; finished runs in {path}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if out.agreement is not None and out.agreement.demos_std_deg_s == 0.0:
        print(f"heliturn validate: warning: the demonstrations have no spread (one demonstration?): epsilon is "
              f"the floor, {out.agreement.epsilon_deg_s:.3f} deg/s", file=sys.stderr)
    basis = ("a nominal check, not a GO: --monte-carlo 0 flies each scenario once, undispersed" if out.nominal
             else f"{out.monte_carlo} dispersed runs per scenario")
    print(f"{out.verdict}: {len(out.outcomes)} runs, {sum(o.passed for o in out.outcomes)} passed ({basis})")
    for r in out.reasons:
        print(f"  - {r}")
    from harness.ci.report import NEAR_LIMIT_FRACTION, close_calls

    near = close_calls(out.outcomes, limit=1)
    if near:
        print(f"  {len(near)} checks passed within {100 * NEAR_LIMIT_FRACTION:g} % of their limit, closest: {near[0]}")
    if out.criterion is not None and out.epsilon_deg_s is not None:
        c = out.criterion
        print(f"  criterion: mean reconstructed-and-smoothed upsilon within {c.epsilon_sigmas:g} sigma of the "
              f"demonstrations' mean (epsilon {out.epsilon_deg_s:.3f} deg/s; sigmas from {c.epsilon_sigmas_from})")
    if out.agreement is not None:
        a = out.agreement
        print(f"  upsilon: |{a.flown_mean_deg_s:.3f} - {a.demos_mean_deg_s:.3f}| = {a.difference_deg_s:.3f} deg/s, "
              f"margin {a.epsilon_deg_s - a.difference_deg_s:+.3f} deg/s")
    if out.interval:
        print(f"  {out.interval['line']}")
    if args.json:
        from harness.ci import reporting

        out.write_json(args.json, {"wall_s": time.perf_counter() - started})
        print(f"json: {args.json}")
    if args.junit:
        print(f"junit: {args.junit}")
    print(f"report: {out.report}")
    return EXIT_OK if out.go else EXIT_FAIL


# ---------------------------------------------------------------------------- demo
def cmd_demo(args: argparse.Namespace) -> int:
    from harness.demo import run_demo

    out = run_demo(args.out, quick=args.quick, seeds=args.seeds, workers=args.workers, connect=args.connect,
                   monte_carlo=args.monte_carlo, save=args.save, progress=not args.quiet, **_signing(args))
    # like validate: 0 only when the tuning worked and the learned weights are GO
    return EXIT_OK if out.ok and out.go else EXIT_FAIL


def cmd_make_demos(args: argparse.Namespace) -> int:
    from harness.pilot.demos import generate_demo_logs

    from harness.ci.progress import Progress

    with Progress(args.flights, "demonstration flights", enabled=not args.quiet) as bar:
        files = generate_demo_logs(args.out, seed=args.seed, n_flights=args.flights, turns_per_flight=args.turns,
                                   on_flight=lambda k: bar.advance())
    for f in files:
        print(f)
    if args.save or args.connect:  # the flights as extract --save shows them: each log whole, every candidate turn
        from harness.recording import Recorder
        from tuning.pipeline import NoUsableTurns, extract_demos

        try:
            ex = extract_demos(files, heading_change_deg=90.0, tolerance_deg=15.0)
        except NoUsableTurns as exc:
            ex = exc.extraction
        if ex is not None:
            with Recorder.open(save_path=args.save, connect=args.connect) as rec:
                rec.log_extraction(ex.records, ex.rows)
            if args.save:
                print(f"recording written to {args.save}")
    return EXIT_OK


# ---------------------------------------------------------------------------- entry
def _finite_float(text: str) -> float:
    """argparse type: a finite number (NaN and infinity are refused with the value named)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = _finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("heliturn")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


def cmd_list(args: argparse.Namespace) -> int:
    """What can be flown: the shipped scenarios (with their folders) or the bundled aircraft profiles."""
    import tomllib

    if args.what == "aircraft":
        import aircraft

        for name in aircraft.available():
            print(f"{name:<12} {aircraft.profile_path(name)}")
        return EXIT_OK
    root = _shipped_scenarios()
    print(f"# shipped scenarios in {root}")
    for path in sorted(root.rglob("*.toml")):
        try:
            doc = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            print(f"{path.relative_to(root)}  (unreadable: {exc})")
            continue
        print(f"{str(path.relative_to(root)):<44} {doc.get('description', '')}")
    return EXIT_OK


def _sample_index(text: str) -> int:
    """argparse type: a Monte Carlo sample index, 0 <= K < the per-scenario run cap."""
    from harness.sim.limits import BOUNDS

    hi = int(BOUNDS["monte_carlo"].hi)
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a sample index, an integer in [0, {hi}), got {text!r}") from None
    if not 0 <= value < hi:
        raise argparse.ArgumentTypeError(f"expected a sample index, an integer in [0, {hi}), got {text!r}")
    return value


def _bounded(key: str):
    """argparse type for the input ``key`` of :data:`harness.sim.limits.BOUNDS` (the scenario schema's bound):
    the error names the flag, the bound and the value given (NaN and infinity included)."""
    from harness.sim.limits import BOUNDS

    bound = BOUNDS[key]

    def parse(text: str) -> float | int:
        try:
            value: float | int = int(text) if bound.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {bound.describe()}, got {text!r}") from None
        if not bound.holds(value):
            raise argparse.ArgumentTypeError(f"expected {bound.describe()}, got {text!r}")
        return value

    parse.__name__ = key
    return parse


def build_parser() -> argparse.ArgumentParser:
    from harness.sim.types import TURBULENCE_LEVELS

    ap = _Parser(prog="heliturn", description="Learn, plan and fly coordinated helicopter turns.")
    ap.add_argument("--version", action="version", version=f"heliturn {_version()}")
    sub = ap.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("list", help="list the shipped scenarios or the bundled aircraft profiles")
    p.add_argument("what", choices=["scenarios", "aircraft"])
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("plan", help="plan one coordinated turn with given weights")
    p.add_argument("--heading-change-deg", type=float, required=True, help="signed: + right, - left; (-180, 180]")
    p.add_argument("--airspeed-kt", type=float, required=True)
    p.add_argument("--altitude-ft", type=float, default=1000.0)
    p.add_argument("--wt", type=float, required=True, help="length weight w_t")
    p.add_argument("--ws", type=float, required=True, help="smoothness weight w_s")
    p.add_argument("--aircraft", default=DEFAULT_AIRCRAFT, help="bundled profile name or TOML path")
    p.add_argument("--nodes", type=int, default=100, help="shooting intervals N")
    _add_smoothness_arg(p)
    p.add_argument("-o", "--output", metavar="plan.json", help="write trajectory arrays and metrics as JSON")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _add_rerun_args(p)
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("table1", help="reproduce the paper's Table 1 on self-generated demonstrations")
    p.add_argument("--method", choices=["algorithm1", "bracket"], default="bracket")
    p.add_argument("--airspeed-kt", type=float, default=60.0)
    p.add_argument("--heading-change-deg", type=float, default=90.0)
    _add_smoothness_arg(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_table1)

    p = sub.add_parser("fly", help="plan a turn and fly it closed-loop in JSBSim over MAVLink")
    p.add_argument("--heading-change-deg", type=_bounded("heading_change_deg"),
                   help="heading change to plan and fly (required without --scenario)")
    p.add_argument("--airspeed-kt", type=_bounded("airspeed_kt"), help="airspeed (required without --scenario)")
    p.add_argument("--scenario", metavar="FILE", help="fly a scenario file's run instead, exactly as regress and "
                   "validate fly it: its nominal run, or with --sample K its Monte Carlo sample K (default: none)")
    p.add_argument("--sample", type=_sample_index, metavar="K",
                   help="with --scenario: Monte Carlo sample K (0-based; the K in NAME#K of a suite's results), "
                        "drawn from the scenario's own dispersions, else validate's defaults (default: the nominal run)")
    p.add_argument("--demos", metavar="demos.json",
                   help="with --scenario: the demonstrations validate compares each run's upsilon with (its "
                        "upsilon_epsilon_sigmas check; default: none)")
    p.add_argument("--altitude-ft", type=_bounded("altitude_ft"), default=1000.0)
    p.add_argument("--heading-deg", type=_bounded("heading_deg"), default=0.0, help="initial heading")
    p.add_argument("--wt", type=_finite_float, help="length weight w_t (with --ws; default: log10(w_t/w_s) = "
                   f"{DEFAULT_FLY_LOG10_RATIO:g}, said on stderr)")
    p.add_argument("--ws", type=_finite_float, help="smoothness weight w_s (with --wt)")
    p.add_argument("--weights", metavar="weights.toml", help="learned-weights file (default: --wt/--ws, else "
                   f"log10(w_t/w_s) = {DEFAULT_FLY_LOG10_RATIO:g})")
    p.add_argument("--allow-aircraft-mismatch", action="store_true",
                   help="fly --weights learned for another aircraft than --aircraft")
    p.add_argument("--aircraft", default=DEFAULT_AIRCRAFT, help="bundled profile name or TOML path")
    p.add_argument("--seed", type=_bounded("seed"), default=None,
                   help=f"seed of the run's noise and link (default: {DEFAULT_FLY_SEED}); with --scenario the suite's "
                        "root seed, as regress/validate --seed (default there: the file's own seed)")
    p.add_argument("--control-hz", type=_bounded("control_hz"), default=50.0)
    p.add_argument("--wind-kt", type=_bounded("wind_kt"), default=0.0)
    p.add_argument("--wind-from-deg", type=_bounded("wind_from_deg"), default=0.0)
    p.add_argument("--turbulence", choices=list(TURBULENCE_LEVELS), default="none")
    p.add_argument("--link-loss-pct", type=_bounded("loss_pct"), default=0.0)
    p.add_argument("--link-latency-ms", type=_bounded("latency_ms"), default=0.0)
    _add_signing_args(p)
    p.add_argument("--watchdog-s", type=_bounded("watchdog_s"), default=2.0, help="link watchdog")
    p.add_argument("--fc-process", action="store_true",
                   help="run the flight-control node in its own process, in parallel with the sim (faster only when "
                        "a core is free; each command then takes effect one control step after the sample it answers)")
    p.add_argument("--gcs", metavar="URL", help="ground-station telemetry, e.g. udpout:127.0.0.1:14550 (default: none)")
    p.add_argument("--realtime", nargs="?", type=_positive_float, const=1.0, default=None, metavar="FACTOR",
                   help="pace the loop to the wall clock, FACTOR sim seconds per second, so that a person can "
                        "watch in MAVProxy or QGroundControl (1.0 if no FACTOR; default: unpaced, as fast as it runs)")
    p.add_argument("--tlog", metavar="run.tlog", help="write every MAVLink message and the ground-station set "
                   "(HEARTBEAT, SYS_STATUS, ATTITUDE, GLOBAL_POSITION_INT, VFR_HUD, GPS_RAW_INT) to this telemetry "
                   "log (default: none)")
    p.add_argument("--json", action="store_true")
    _add_rerun_args(p)
    p.set_defaults(func=cmd_fly, fly_defaults={a.dest: a.default for a in p._actions if a.option_strings})

    p = sub.add_parser(
        "extract", help="find and post-process demonstration turns in flight logs",
        description="Find every candidate turn in the logs, say why each one is kept or rejected, post-process "
                    "the kept ones (paper section 3.3) and write them as a demonstration set. Exit 0 when at "
                    "least one turn is kept, 1 when the logs were read but no turn was kept (the report says "
                    "why, nothing is written), 2 when a log cannot be read.")
    p.add_argument("logs", nargs="+", metavar="LOG",
                   help="log files (.tlog, .bin, .log, .ulg, heliturn .csv) or folders of them; mavlogdump CSV "
                        "files of one flight (NAME_att.csv, NAME_gps.csv, ...), given one by one or as their "
                        "folder, are read together as one flight")
    p.add_argument("--heading-change-deg", type=_bounded("heading_change_deg"), default=90.0,
                   help="requested heading change [deg] (default 90; its magnitude is matched)")
    p.add_argument("--tolerance-deg", type=_bounded("tolerance_deg"), default=15.0,
                   help="accepted |measured - requested| heading change [deg] (default 15)")
    p.add_argument("--direction", choices=["any", "right", "left"], default="any")
    # the default is SegmentConfig's (a test holds the two equal; importing it here would load CasADi)
    p.add_argument("--max-climb-deg", type=_bounded("max_climb_deg"), default=None, metavar="DEG",
                   help="climbing and descending turns are kept up to this |flight-path angle| [deg] (default 30)")
    p.add_argument("--aircraft", metavar="PROFILE",
                   help="the demonstrating aircraft (bundled profile name or a TOML file with an [envelope] "
                        "table), recorded in the set so that tune plans in its envelope (default: none recorded; "
                        f"tune then uses {DEFAULT_AIRCRAFT})")
    p.add_argument("-o", "--output", required=True, metavar="demos.json")
    p.add_argument("--json", action="store_true", help="print the whole report as one JSON object")
    _add_rerun_args(p)
    p.set_defaults(func=cmd_extract)

    p = sub.add_parser("tune", help="learn planner weights from a demonstration set")
    p.add_argument("demos", nargs="+", metavar="demos.json", help="one or more demonstration sets")
    p.add_argument("--piecewise", action="store_true",
                   help="one weight pair per heading-change class (45/90/135/180 deg)")
    p.add_argument("--method", choices=["algorithm1", "bracket"], default="bracket",
                   help="search on upsilon (--match profile uses the bracket to seed its own search)")
    p.add_argument("--match", choices=["upsilon", "profile"], default="upsilon",
                   help="match the demos' mean upsilon (the paper) or their mean time-aligned bank and roll-rate "
                        "profile")
    _add_smoothness_arg(p)
    p.add_argument("--bootstrap", type=_bounded("bootstrap"), default=0, metavar="N",
                   help="resample the demonstrations N times: confidence interval of log10(w_t/w_s) and upsilon")
    p.add_argument("--bootstrap-seed", type=_bounded("seed"), default=0, metavar="SEED", help="seed of the bootstrap resampling")
    p.add_argument("--source", choices=["planned", "flown"], default="planned",
                   help="match planned turns (the paper) or turns flown closed-loop")
    p.add_argument("--seeds", type=_bounded("seeds"), default=2, help="flown runs averaged per iteration (--source flown)")
    p.add_argument("--scenario", metavar="FILE", help="conditions to fly in (--source flown)")
    _add_signing_args(p)
    p.add_argument("--aircraft", metavar="PROFILE",
                   help="planning envelope: bundled profile name or TOML file (default: the aircraft the "
                        f"demonstration set was extracted for, else {DEFAULT_AIRCRAFT})")
    p.add_argument("-o", "--output", required=True, metavar="weights.toml")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true",
                   help="no progress on stderr (--source flown: flights done, failures, ETA; --bootstrap: "
                        "resamples done)")
    _add_rerun_args(p)
    p.set_defaults(func=cmd_tune)

    for name, helptext in (("regress", "run scenario files as a regression suite"),
                           ("validate", "fly learned weights across a validation suite: go / no-go")):
        p = sub.add_parser(name, help=helptext)
        if name == "regress":
            p.add_argument("paths", nargs="*", metavar="PATH", help="scenario files or folders (default: shipped)")
            p.add_argument("--junit", metavar="report.xml")
            p.add_argument("--json", metavar="summary.json")
            p.add_argument("--record-dir", metavar="DIR", help="keep every run's .tlog and .rrd here "
                           "(failures are always kept, in ./heliturn-runs by default)")
            p.add_argument("--baseline", metavar="FILE")
            p.add_argument("--update-baseline", action="store_true")
            p.add_argument("--filter", metavar="PATTERN", help="glob on scenario names")
            p.set_defaults(func=cmd_regress)
        else:
            p.add_argument("weights_file", metavar="weights.toml")
            p.add_argument("--demos", metavar="demos.json")
            p.add_argument("--suite", nargs="+", metavar="PATH", help="default: the shipped validation suite")
            # the default is harness.ci.validate.DEFAULT_MONTE_CARLO (a test holds the two equal)
            p.add_argument("--monte-carlo", type=_bounded("monte_carlo"), default=VALIDATE_MONTE_CARLO, metavar="N",
                           help="dispersed runs per scenario behind a GO; 0 flies each scenario once, undispersed: "
                                "a nominal check, never a GO")
            p.add_argument("--report", metavar="DIR", default="heliturn-validation",
                           help="report folder: report.md, plots, every run's .tlog and .rrd")
            p.add_argument("--json", metavar="result.json",
                           help="write the verdict, criterion, seeds and every run's checks with margins as JSON")
            p.add_argument("--junit", metavar="report.xml", help="write JUnit XML (one case per run and criterion)")
            p.add_argument("--allow-aircraft-mismatch", action="store_true",
                           help="validate weights learned for another aircraft than the suite's")
            p.add_argument("--keep-passing", action="store_true",
                           help="keep every passing run's .tlog and .rrd in the report folder (default: failed runs "
                                "and the first 5 samples of each scenario; every run's metrics are in "
                                "runs/results.jsonl)")
            p.set_defaults(func=cmd_validate)
        p.add_argument("--workers", type=_bounded("workers"), default=None, help="parallel runs (default: cores)")
        p.add_argument("--executor", choices=["local", "ray"], default="local")
        p.add_argument("--ray-address", metavar="ADDR", help="Ray cluster address (with --executor ray)")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.add_argument("--seed", type=_bounded("seed"), default=None, metavar="ROOT",
                       help="root seed of the suite: each scenario is seeded from it and its name instead of its "
                            "file's seed (fly --scenario FILE --sample K --seed ROOT re-flies one of its runs; "
                            "default: each file's own seed)")
        p.add_argument("--resume", action="store_true",
                       help="continue an interrupted suite: skip the runs already in "
                            + ("RECORD_DIR/results.jsonl" if name == "regress" else "REPORT/runs/results.jsonl")
                            + " (refused if it is another suite's: other scenarios, weights or options)")
        _add_signing_args(p)
        _add_rerun_args(p)

    p = sub.add_parser("demo", help="the main job on the bundled demonstrations: extract, tune, validate")
    p.add_argument("--out", default="heliturn-demo", metavar="DIR")
    p.add_argument("--seeds", type=_bounded("seeds"), default=2, help="flown runs averaged per tuning iteration")
    p.add_argument("--workers", type=_bounded("workers"), default=None)
    p.add_argument("--quick", action="store_true", help="reduced mode (fewer runs), for tests")
    p.add_argument("--monte-carlo", type=_bounded("monte_carlo"), default=None, metavar="N",
                   help=f"dispersed validation runs per scenario (default: {VALIDATE_MONTE_CARLO}, 2 with --quick)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress on stderr (the flown tuning's flights and the validation runs: done, failures, "
                        "ETA)")
    _add_rerun_args(p)  # --save: a copy of DIR/heliturn.rrd
    _add_signing_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("make-demos", help="regenerate the bundled pilot demonstration logs from a seed")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--seed", type=_bounded("seed"), default=7, help="the bundled set uses 7")
    p.add_argument("--flights", type=_bounded("flights"), default=3)
    p.add_argument("--turns", type=_bounded("turns"), default=6, help="complete turns per flight (each flight then ends mid-turn)")
    p.add_argument("--quiet", action="store_true", help="no progress (flights done, ETA) on stderr")
    _add_rerun_args(p)  # the generated logs, as extract --save records them
    p.set_defaults(func=cmd_make_demos)

    return ap


_USER_OS_ERRORS = (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError, FileExistsError)
_OUR_PACKAGES = ("planner", "tuning", "harness", "aircraft", "scenarios")
_USER_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)  # the machine's state, not a bug


def _user_error_types() -> tuple[type[BaseException], ...]:
    from planner import PlannerInfeasible

    errs: list[type[BaseException]] = [PlannerInfeasible, UsageError, *_USER_OS_ERRORS]
    from harness.flown import FlownEvaluationFailed
    from harness.sim.types import LinkTimeout, SimulationDiverged

    errs += [LinkTimeout, SimulationDiverged, FlownEvaluationFailed]
    return tuple(errs)


# Options that name an output file, in every command that has them (``--json`` only where it takes a path).
OUTPUT_FILE_OPTIONS = ("output", "save", "tlog", "junit", "json")


def check_output_files(args: argparse.Namespace) -> None:
    """Name a bad output path (a folder, an unwritable folder) before any work starts."""
    from planner.atomic import check_output_path

    for name in OUTPUT_FILE_OPTIONS:
        value = getattr(args, name, None)
        if isinstance(value, str):
            check_output_path(value, what="--" + name.replace("_", "-"))


def _raised_on_purpose(exc: BaseException) -> bool:
    """True if heliturn's own code raised ``exc`` with a ``raise`` statement (a message for the user),
    False if it came out of a library or a builtin (numpy's broadcasting error, ``float('x')``: a bug)."""
    import linecache
    import os

    tb = exc.__traceback__
    if tb is None:
        return False
    while tb.tb_next is not None:
        tb = tb.tb_next
    filename = os.path.abspath(tb.tb_frame.f_code.co_filename)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    ours = any(filename.startswith(os.path.join(root, pkg) + os.sep) for pkg in _OUR_PACKAGES)
    return ours and linecache.getline(filename, tb.tb_lineno).lstrip().startswith("raise")


def _is_user_error(exc: BaseException) -> bool:
    """A failure the user can fix (bad input, an infeasible request, a run that ended badly) vs a bug.

    User errors: the types of :func:`_user_error_types`; any ``ValueError``
    subclass heliturn defines (``ProfileError``, ``EnvelopeError``,
    ``ScenarioError``, ``LogFormatError``, ...); and a plain ``ValueError``
    that heliturn's code raised on purpose. A ``ValueError`` from numpy or a
    builtin, a ``TypeError``, ``KeyError``, ... is a bug.
    """
    if isinstance(exc, _user_error_types()):
        return True
    if isinstance(exc, OSError) and (type(exc).__module__.split(".")[0] in _OUR_PACKAGES
                                     or exc.errno in _USER_ERRNOS):
        return True  # heliturn's own OSErrors (an output path) and a full or read-only disk
    if isinstance(exc, ValueError):
        if type(exc) is not ValueError and type(exc).__module__.split(".")[0] in _OUR_PACKAGES:
            return True
        return _raised_on_purpose(exc)
    return False


def _sigterm_as_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: Sequence[str] | None = None) -> int:
    import signal
    import threading

    parser = build_parser()
    args = parser.parse_args(argv)
    previous = None
    if threading.current_thread() is threading.main_thread():  # SIGTERM (timeout, systemd, CI) stops as Ctrl-C
        previous = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        check_output_files(args)
        if getattr(args, "connect", False):  # fail in seconds, not after a whole run, when no viewer listens
            from harness.recording import check_viewer

            check_viewer(args.connect)
        return int(args.func(args))
    except KeyboardInterrupt:
        print("heliturn: interrupted; files written so far are kept", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if not _is_user_error(exc):
            import traceback

            traceback.print_exc()
            print(f"heliturn {args.command}: internal error (a bug, not your input): {type(exc).__name__}; "
                  f"please report it with the traceback above", file=sys.stderr)
            return EXIT_INTERNAL
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"heliturn {args.command}: error: {msg}", file=sys.stderr)
        return int(getattr(exc, "exit_code", EXIT_USAGE))
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

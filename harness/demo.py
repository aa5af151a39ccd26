"""``heliturn demo``: the main job on the bundled pilot demonstrations.

1. extract the ~90 deg turns from the bundled MAVLink telemetry logs and
   post-process them (paper section 3.3);
2. tune the planner weights on *planned* turns (the paper's method, bracketing tuner);
3. tune again on turns *flown* closed-loop (JSBSim AH-1S, MAVLink, noisy
   sensors, Kalman filter; the reconstructed upsilon, averaged over seeds),
   starting from the planned answer;
4. validate the flown-tuned weights across the validation suite, with
   dispersed runs (``monte_carlo`` per scenario; the verdict is honest: a
   NO-GO under dispersion is reported as NO-GO);
5. write ``weights.toml``, ``demos.json``, the validation report and one Rerun
   recording (``heliturn.rrd``: demonstrations, both tuning histories, every
   validation run; one recording id) into the output folder.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
import time
import uuid
from importlib import resources
from pathlib import Path
from typing import Any

from rich.console import Console

from tuning.pipeline import criterion_section, demo_request, extract_demos, learn_weights, save_learned

from .flown import FlownSource, TuningProgress
from harness.sim.flight import FlightConfig


def bundled_demo_logs() -> list[Path]:
    root = resources.files("tuning") / "data" / "demos"
    logs = sorted(Path(str(p)) for p in root.iterdir() if p.name.endswith(".tlog"))
    if not logs:
        raise ValueError(f"{root}: no bundled demonstration logs (*.tlog); regenerate with heliturn make-demos")
    return logs


QUICK_MONTE_CARLO = 2  # --quick: dispersed runs per scenario (one scenario)


@dataclass(frozen=True)
class DemoResult:
    """What the main job produced: whether tuning worked (``ok``), the validation verdict, and the files."""

    ok: bool  # planned tuning converged and the flown tuning is identifiable
    go: bool  # the validation verdict is GO
    verdict: str
    monte_carlo: int  # dispersed validation runs per scenario
    out: Path
    weights: Path
    demos: Path
    report: Path
    rrd: Path
    elapsed_s: float
    planned: dict[str, Any]  # TuneResult.summary() of the planned-only (paper) tuning
    flown: dict[str, Any]  # TuneResult.summary() of the flown tuning


def run_demo(out_dir: str | Path = "heliturn-demo", *, quick: bool = False, seeds: int = 2,
             workers: int | None = None, connect: Any = False, console: Console | None = None,
             monte_carlo: int | None = None, save: str | Path | None = None,
             signing_key_file: str | None = None, signing: bool = True, progress: bool = True) -> DemoResult:
    """``monte_carlo``: dispersed validation runs per scenario (default: validate's, or
    :data:`QUICK_MONTE_CARLO` with ``quick``). ``save``: also copy ``heliturn.rrd`` there. ``progress``:
    the flown tuning's and the validation's progress on stderr (:mod:`harness.ci.progress`)."""
    from .recording import Recorder
    from harness.ci.validate import DEFAULT_MONTE_CARLO, validate

    mc = monte_carlo if monte_carlo is not None else (QUICK_MONTE_CARLO if quick else DEFAULT_MONTE_CARLO)

    # in a pipe or a CI log: long lines unwrapped (rules and progress keep rich's 80 columns)
    con = console or Console(soft_wrap=not sys.stdout.isatty())
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    rec_id = str(uuid.uuid4())
    rrd = out / "heliturn.rrd"
    with Recorder.open(recording_id=rec_id, save_path=rrd, connect=connect) as rec:
        con.rule("[bold]1/4 demonstrations")
        logs = bundled_demo_logs()
        ex = extract_demos(logs, heading_change_deg=90.0, tolerance_deg=15.0)
        demos_path = ex.demo_set.save(out / "demos.json")
        rec.log_demonstrations(ex.raw, ex.processed)
        ups = [math.degrees(u) for u in ex.demo_set.upsilons()]
        con.print(f"{len(logs)} logs, {ex.turns_found} candidate turns, {ex.turns_kept} kept; upsilon "
                  f"{sum(ups) / len(ups):.3f} deg/s mean over {len(ups)} demonstrations -> {demos_path}")
        for r in ex.rows:
            if not r["kept"]:
                con.print(f"  [dim]rejected {Path(r['source']).name} t={r['t_start_s']:.0f}s: {r['reason']}[/dim]")

        con.rule("[bold]2/4 tune on planned turns")
        request = demo_request(ex.demo_set)
        res_p, sec_p = learn_weights(ex.demo_set, method="bracket", request=request, source_name="planned")
        rec.log_tuning_history(res_p.history, prefix="tuning/planned",
                               target_upsilon_deg_s=math.degrees(res_p.upsilon_target))
        save_learned(out / "weights_planned.toml", res_p, sec_p)
        con.print(f"planned: log10(w_t/w_s) = {res_p.weights.log10_ratio:.4f} "
                  f"(w_t {res_p.weights.w_t:.4g}, w_s {res_p.weights.w_s:.4g}), {res_p.solves} planner solves, "
                  f"{res_p.message}")

        con.rule("[bold]3/4 tune on flown turns (closed loop, Kalman-filter reconstruction)")
        k = 1 if quick else seeds
        base = FlightConfig(airspeed_kt=request.airspeed_kt, heading_change_deg=request.heading_change_deg,
                            signing_key_file=signing_key_file, signing=signing)
        t0 = time.perf_counter()
        from tuning.tuners import EVALUATION_BUDGET

        flights_bar = TuningProgress(k, EVALUATION_BUDGET["bracket"], enabled=progress)
        with FlownSource(request, base, seeds=k, workers=min(k, workers or 2), on_flight=flights_bar) as src, \
                flights_bar:
            def show(row: dict) -> None:
                con.print(f"  iteration {row['iteration']}: log10 ratio {row['log10_ratio']:.3f}, upsilon planned "
                          f"{row['upsilon_planned_deg_s']:.3f}, flown {row['upsilon_flown_deg_s']:.3f}, target "
                          f"{row['upsilon_target_deg_s']:.3f} deg/s")

            from tuning.tuners import bracket

            res_f = bracket(res_p.upsilon_target, src, initial=res_p.weights, rtol=2e-3 if not quick else 1e-2,
                            on_iteration=show)
            flights_bar.finish(src.evaluations)
            sec_f = dict(sec_p)
            sec_f["result"] = {kk: v for kk, v in res_f.summary().items() if v is not None} | {
                "source": "flown", "seeds": k, "flights": src.flights,
                "planned_source_log10_ratio": res_p.weights.log10_ratio}
            sec_f["provenance"] = dict(sec_p["provenance"]) | {"flown_seeds": src.seeds}
            sec_f["criterion"] = criterion_section(res_f, ex.demo_set.upsilons()) | {"on": "flown turns"}
        rec.log_tuning_history(res_f.history, prefix="tuning/flown",
                               target_upsilon_deg_s=math.degrees(res_f.upsilon_target))
        weights_path = save_learned(out / "weights.toml", res_f, sec_f)
        con.print(f"flown: log10(w_t/w_s) = {res_f.weights.log10_ratio:.4f} (w_t {res_f.weights.w_t:.4g}, "
                  f"w_s {res_f.weights.w_s:.4g}), {src.flights} flights in {time.perf_counter() - t0:.0f} s, "
                  f"{res_f.message}")

        con.rule("[bold]4/4 validate the flown-tuned weights")
        suite = None
        if quick:
            from scenarios import shipped_dir

            suite = [shipped_dir() / "validation" / "val_right90_70kt_calm.toml"]
        # the runs fly in worker processes and write their own .rrd files (same recording id); copied in
        # here, they get a tab each in heliturn.rrd's layout
        val = validate(weights_path, demos_path=demos_path, suite=suite, report_dir=out / "report",
                       workers=workers, progress=progress, recording_id=rec_id, monte_carlo=mc,
                       signing_key_file=signing_key_file, signing=signing)
        rec.include_rrd(o.files["rrd"] for o in val.outcomes if o.files.get("rrd"))
    elapsed = time.perf_counter() - t_start
    ok = res_p.converged and res_f.identifiable
    con.rule("[bold]done")
    if save:
        import shutil

        shutil.copyfile(rrd, save)
    basis = "nominal runs only" if val.nominal else f"{val.monte_carlo} dispersed runs per scenario"
    con.print(f"{val.verdict} for {weights_path}: {len(val.outcomes)} validation runs ({basis}), "
              f"{sum(o.passed for o in val.outcomes)} passed ({elapsed:.0f} s)")
    for r in val.reasons:
        con.print(f"  - {r}", markup=False)
    from harness.ci.report import NEAR_LIMIT_FRACTION, close_calls

    for line in close_calls(val.outcomes)[:3]:
        con.print(f"  close call (within {100 * NEAR_LIMIT_FRACTION:g} % of the limit): {line}", markup=False)
    con.print(f"learned weights      {weights_path}")
    con.print(f"planned-only weights {out / 'weights_planned.toml'}")
    con.print(f"demonstrations       {demos_path}")
    con.print(f"validation report    {val.report}")
    con.print(f"Rerun recording      {rrd}")
    con.print(f"flown runs           {out / 'report' / 'runs'}/*.rrd (also in {rrd.name}, one tab each)")
    con.print(f"open it:             rerun {rrd}")
    return DemoResult(ok=ok, go=val.go, verdict=val.verdict, monte_carlo=val.monte_carlo, out=out,
                      weights=Path(weights_path), demos=Path(demos_path), report=Path(val.report), rrd=rrd,
                      elapsed_s=elapsed, planned=res_p.summary(), flown=res_f.summary())

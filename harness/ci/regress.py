"""Scenario regression runs and weights validation (``heliturn regress`` / ``heliturn validate``).

Each scenario sample is one job: plan, fly closed-loop, evaluate the
scenario's expectations, and keep the run's ``.tlog`` (always written while
flying, so a run that dies leaves it on disk) and ``.rrd``. Jobs are made
lazily (one scenario sample at a time) and run on
:func:`harness.ci.executor.run_jobs` (a local process pool or Ray); each
outcome is appended to the suite's results file as it comes in
(:mod:`harness.ci.results`) and read back in suite order, so the summary does
not depend on the number of workers and memory does not grow with the runs.
"""

from __future__ import annotations

import math
import re
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from planner import PlannerInfeasible, Weights

from .executor import JobError, JobsInterrupted, run_jobs
from .expect import evaluate
from harness.sim.flight import FlightConfig, run_flight, write_recording
from .reporting import Outcome
from .results import StreamedOutcomes
from .scenario import Distribution, MonteCarlo, Scenario, ScenarioError, ScenarioSample, load_suite


@dataclass(frozen=True)
class Job:
    scenario: Scenario
    sample: ScenarioSample
    record_dir: str | None
    keep_passing: bool
    demos_upsilon_deg_s: tuple[float, ...] | None = None
    recording_id: str | None = None
    connect: Any = False  # stream each run to a live Rerun viewer too
    signing_key_file: str | None = None  # the link's signing (FlightConfig): a fixed key, else a fresh one per run
    signing: bool = True
    order: int = 0  # position in the suite (the reports' order)
    key: str = ""  # harness.ci.results.run_key: what --resume skips on


class SuiteInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during a suite: ``outcomes`` of the runs that finished, of ``total``."""

    def __init__(self, outcomes: "StreamedOutcomes", total: int) -> None:
        super().__init__(f"interrupted: {len(outcomes)} of {total} runs finished")
        self.outcomes, self.total = outcomes, total


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def sample_config(sample: ScenarioSample, tlog_path: str | None = None, weights: Weights | None = None,
                  ) -> FlightConfig:
    """The flight a scenario sample describes (``weights`` overrides the sample's)."""
    weights = weights or sample.weights
    if weights is None:
        raise ValueError(f"scenario {sample.scenario_name}: no weights to fly (give [weights] or use heliturn validate)")
    env, link = sample.environment, sample.link
    return FlightConfig(
        airspeed_kt=sample.initial.airspeed_kt, altitude_ft=sample.initial.altitude_ft,
        heading_deg=sample.initial.heading_deg, heading_change_deg=sample.turn.heading_change_deg,
        weights=weights, aircraft=sample.aircraft, control_hz=sample.control_hz, seed=sample.seed,
        wind_kt=env.wind_kt, wind_from_deg=env.wind_from_deg, turbulence=env.turbulence,
        turbulence_seed=sample.turbulence_seed, sensor_overrides=dict(sample.sensors),
        sensor_noise_scale=sample.sensor_noise_scale, link_loss_pct=link.loss_pct,
        link_latency_ms=link.latency_ms, link_jitter_ms=link.jitter_ms, tlog_path=tlog_path, name=sample.name,
    )


def run_job(job: Job) -> Outcome:
    """Fly one scenario sample; never raises for an expected failure (it becomes a failed outcome)."""
    t0 = time.perf_counter()
    s = job.sample
    out = Outcome(name=s.name, scenario=str(job.scenario.path), seed=s.seed)
    rec_dir = Path(job.record_dir) if job.record_dir else None
    tlog = None
    if rec_dir is not None:
        rec_dir.mkdir(parents=True, exist_ok=True)
        tlog = str(rec_dir / f"{_safe(s.name)}.tlog")
    try:
        cfg = replace(sample_config(s, tlog), signing_key_file=job.signing_key_file, signing=job.signing)
        result = run_flight(cfg)
    except (PlannerInfeasible, ValueError) as exc:
        out.passed, out.status = False, "error"
        out.failures = [f"{type(exc).__name__}: {str(exc).splitlines()[0]}"]
        out.wall_s = time.perf_counter() - t0
        return out
    verdict = evaluate(job.scenario, result, demos_upsilon_deg_s=list(job.demos_upsilon_deg_s)
                       if job.demos_upsilon_deg_s else None)
    out.status = result.status.value
    out.passed = bool(verdict.passed)
    out.failures = [c.message for c in verdict.checks if not c.passed]
    out.checks = [{"name": c.name, "passed": c.passed, "value": c.value, "bound": c.bound, "unit": c.unit,
                   "message": c.message} for c in verdict.checks]
    out.metrics = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in result.metrics.items()
                   if isinstance(v, (int, float, np.floating, str))}
    out.profiles = _profiles(result)
    keep = rec_dir is not None and (job.keep_passing or not out.passed)
    rrd = rec_dir / f"{_safe(s.name)}.rrd" if keep else None
    if keep or job.connect:
        write_recording(result, rrd, connect=job.connect, name=_safe(s.name), recording_id=job.recording_id)
    if keep:
        out.files = {"tlog": str(tlog), "rrd": str(rrd)}
    elif tlog:
        Path(tlog).unlink(missing_ok=True)
    out.wall_s = time.perf_counter() - t0
    return out


def _profiles(result) -> dict[str, list[float]]:
    """Flown bank and roll-rate profiles around the turn (for the validation report's plots)."""
    tr = result.truth
    if "tau_s" not in tr or tr["tau_s"].size == 0:
        return {}
    rec = result.reconstructed
    tau = tr["tau_s"]
    w = (tau >= -2.0) & (tau <= result.plan.duration + 4.0)
    prof = {"tau_s": tau[w][::5].tolist(), "bank_deg": (tr["phi_deg"] - tr["trim_bank_deg"])[w][::5].tolist()}
    if rec is not None:
        t_entry = float(tr["t_s"][0] - tau[0])
        prof["roll_rate_deg_s"] = np.interp(tau[w][::5] + t_entry, rec.t, np.degrees(rec.phi_dot)).tolist()
    prof["plan_t_s"] = result.plan.t[::2].tolist()
    prof["plan_bank_deg"] = np.degrees(result.plan.phi[::2]).tolist()
    prof["plan_roll_rate_deg_s"] = np.degrees(result.plan.phi_dot[::2]).tolist()
    return prof


def _job_error_outcome(job: Job, err: JobError) -> Outcome:
    return Outcome(name=job.sample.name, scenario=str(job.scenario.path), seed=job.sample.seed, passed=False,
                   status="error", failures=[f"internal error: {err.message}"])


def suite_fingerprint(scenarios: Sequence[Scenario], **options: Any) -> str:
    """What decides a suite's runs: every scenario as loaded (weights, dispersions, seeds), its file's bytes
    and the options that change a run's outcome. ``--resume`` refuses a results file of another one."""
    from .results import file_digest, fingerprint

    return fingerprint({"scenarios": [sc.to_dict() for sc in scenarios],
                        "files": [file_digest(sc.path) if Path(sc.path).is_file() else None for sc in scenarios],
                        "options": options})


def suite_size(scenarios: Sequence[Scenario]) -> int:
    return sum(sc.sample_count for sc in scenarios)


def run_suite(scenarios: Sequence[Scenario], *, record_dir: str | None = None, keep_passing: bool = False,
              workers: int | None = None, executor: str = "local", ray_address: str | None = None,
              demos_upsilon_deg_s: Sequence[float] | None = None, progress: bool = True,
              label: str = "scenarios", recording_id: str | None = None, connect: Any = False,
              save: str | Path | None = None, signing_key_file: str | None = None,
              signing: bool = True, resume: bool = False,
              keep_passing_samples: int | None = None) -> StreamedOutcomes:
    """Fly every sample of every scenario; each finished run is appended to ``RECORD_DIR/results.jsonl``
    (a temporary file, removed when the outcomes are collected, without ``record_dir``) and the outcomes are
    read back from it in suite order. ``resume``: skip the runs already in that file (it must be this
    suite's: :class:`~harness.ci.results.ResumeError` otherwise). ``save``: also merge all runs'
    recordings into that one .rrd. ``keep_passing_samples``: without ``keep_passing``, passing runs keep their
    recordings only for the first that many samples of each scenario (failed runs always keep theirs).
    ``signing_key_file``/``signing``: the link's signing (every run signed
    with a fresh key by default). Jobs are made lazily, one scenario sample at a time."""
    from .progress import Progress
    from .results import RESULTS_FILE, ResultsStore, run_key, temporary_results_path

    demo_u = tuple(demos_upsilon_deg_s) if demos_upsilon_deg_s else None
    if save and record_dir is None:
        raise ValueError("--save needs a record directory for the per-run recordings")
    if resume and record_dir is None:
        raise ValueError("--resume needs the record folder of the interrupted suite")
    keep_passing = keep_passing or bool(save)
    recording_id = recording_id or (str(uuid.uuid4()) if (save or connect) else None)
    made_dir = record_dir is not None and not Path(record_dir).exists()
    total = suite_size(scenarios)
    fp = suite_fingerprint(scenarios, demos_upsilon_deg_s=demo_u, keep_passing=keep_passing,
                           keep_passing_samples=keep_passing_samples)
    temporary = record_dir is None
    path = temporary_results_path() if temporary else Path(record_dir) / RESULTS_FILE
    store = ResultsStore(path, fp, resume=resume)
    already = len(store.done)
    if progress:
        n_kept = total if keep_passing else sum(min(sc.sample_count, keep_passing_samples or 0) for sc in scenarios)
        _state_cost(total - already, workers, record_dir, n_kept if record_dir else 0, resumed=already)
    in_flight: dict[int, Job] = {}

    def jobs():
        order, local = 0, 0
        for sc in scenarios:
            for smp in sc.samples():
                key = run_key(str(sc.path), smp.index, smp.seed)
                if key not in store.done:
                    keep = keep_passing or (keep_passing_samples is not None
                                            and (smp.index or 0) < keep_passing_samples)
                    in_flight[local] = Job(sc, smp, record_dir, keep, demo_u, recording_id, connect,
                                           signing_key_file, signing, order=order, key=key)
                    yield in_flight[local]
                    local += 1
                order += 1

    bar = Progress(total, label, done=already, failed=store.failed_before, enabled=progress)

    def on_result(i: int, r: Any) -> None:
        job = in_flight.pop(i)
        out = _job_error_outcome(job, r) if isinstance(r, JobError) else r
        store.append(job.key, job.order, out, job.sample.index)
        bar.advance(failed=not out.passed)

    try:
        from . import executor as ex
        from .warm import warm_up

        # pool workers are replaced every ex.RECYCLE_AFTER_JOBS runs (read now: benchmarks/scale.py --recycle off),
        # Ray actors on RSS only (ray_pool.RAY_RECYCLE_AFTER_JOBS)
        recycle_after = ex.RECYCLE_AFTER_JOBS
        if executor == "ray":
            from .ray_pool import RAY_RECYCLE_AFTER_JOBS as recycle_after
        run_jobs(run_job, jobs(), executor=executor, workers=workers, ray_address=ray_address,
                 on_result=on_result, total=total - already, collect=False, warm_up=warm_up,
                 recycle_after=recycle_after, recycle_rss_mb=ex.RECYCLE_ABOVE_RSS_MB)
    except JobsInterrupted:
        bar.close()
        raise SuiteInterrupted(store.outcomes(remove_when_done=temporary), total) from None
    except BaseException:
        bar.close()
        store.close()
        raise
    bar.close()
    outcomes = store.outcomes(remove_when_done=temporary)
    if made_dir and Path(record_dir).is_dir() and not any(p.name != RESULTS_FILE
                                                          for p in Path(record_dir).iterdir()):
        # every run passed and kept nothing: leave no folder behind once the reports are made
        outcomes = store.outcomes(remove_when_done=True, rmdir_when_done=True)
    if save:
        from harness.recording import merge_rrd

        rrds = [o.files["rrd"] for o in outcomes if o.files.get("rrd")]
        if rrds:
            merge_rrd(rrds, save)
    return outcomes


RUN_CPU_S = 3.0  # plan + air start + loop + evaluation of one run, on one core here (measured: 2-4 s)
RUN_DISK_MB = 3.5  # a kept run's .rrd (~2.5 MB) and .tlog (~1 MB)


RUN_LINE_KB = 20.0  # a run's line in results.jsonl with profiles (measured 18 kB; without them 3 kB)


def _state_cost(n_runs: int, workers: int | None, record_dir: str | None, n_kept: int, resumed: int = 0) -> None:
    """Say, before the work starts, how long it will take and how much disk it will fill: ``n_kept`` passing
    runs keep their recordings (failed ones always do), every run adds a line to results.jsonl."""
    import os
    import sys

    w = max(1, min(workers or os.cpu_count() or 1, max(1, n_runs)))
    minutes = n_runs * RUN_CPU_S / w / 60.0
    disk = (f", about {n_kept * RUN_DISK_MB / 1024:.2f} GB of passing runs' recordings in {record_dir}"
            if n_kept else "")
    disk += (f", up to {n_runs * RUN_LINE_KB / 1024:.1f} MB of results and {RUN_DISK_MB:g} MB per failed run"
             if record_dir else "")
    again = f" ({resumed} already done, resumed)" if resumed else ""
    print(f"heliturn: {n_runs} runs{again} on {w} worker(s): about {minutes:.0f} min{disk}", file=sys.stderr)


DEFAULT_DISPERSIONS = {
    "wind_kt": Distribution("uniform", low=0.0, high=10.0),
    "wind_from_deg": Distribution("uniform", low=0.0, high=360.0),
    "sensor_noise_scale": Distribution("uniform", low=0.8, high=1.5),
    "airspeed_kt": Distribution("normal", mean=0.0, sigma=2.0),
    "turbulence_seed": Distribution("integers", low=1, high=2**31 - 1),
}


def with_monte_carlo(sc: Scenario, count: int) -> Scenario:
    """``count`` dispersed samples: the scenario's own dispersions, or heliturn's defaults if it has none."""
    if count <= 0:
        return sc
    disp = sc.monte_carlo.dispersions if sc.monte_carlo is not None and sc.monte_carlo.dispersions \
        else dict(DEFAULT_DISPERSIONS)
    return replace(sc, monte_carlo=MonteCarlo(count=count, dispersions=disp))


def preflight(scenarios: Sequence[Scenario]) -> None:
    """Every input error a run would meet, found at load: a ScenarioError naming the file (and the key where
    the error says it), before any run flies. Checked on each scenario's nominal sample: weights to fly, the
    aircraft profile, the turn inside its envelope, the sensor overrides against the control rate."""
    from planner import load_envelope

    from harness.sim.flight import scaled_sensor_config
    from harness.sim.sensors import SensorModel

    for sc in scenarios:
        try:
            cfg = sample_config(sc.nominal())
            cfg.turn_request().validate(load_envelope(cfg.aircraft))
            sensor_cfg = scaled_sensor_config(cfg.aircraft, cfg.sensor_overrides, cfg.sensor_noise_scale)
            SensorModel(sensor_cfg, np.random.default_rng(0), cfg.control_hz)
        except ValueError as exc:  # ProfileError, EnvelopeError, SensorConfigError, no weights
            raise ScenarioError(f"{sc.path}: {str(exc).splitlines()[0]}") from None


def load_scenarios(paths: Sequence[str | Path], filter_pattern: str | None = None) -> list[Scenario]:
    scen = load_suite(list(paths), filter_pattern)
    if not scen:
        raise ValueError(f"no scenario matched in {', '.join(map(str, paths))}"
                         + (f" with filter {filter_pattern!r}" if filter_pattern else ""))
    return scen


def upsilon_stats(outcomes: Sequence[Outcome]) -> dict[str, float]:
    u = np.array([o.metrics.get("upsilon_flown_deg_s", math.nan) for o in outcomes], dtype=float)
    u = u[np.isfinite(u)]
    if u.size == 0:
        return {}
    return {"mean_deg_s": float(u.mean()), "std_deg_s": float(u.std(ddof=1)) if u.size > 1 else 0.0,
            "min_deg_s": float(u.min()), "max_deg_s": float(u.max()), "n": int(u.size)}


def validation_suite(suite: Sequence[str | Path], weights: Weights, weights_file: Path | None,
                     monte_carlo: int, root_seed: int | None = None) -> list[Scenario]:
    scen = [with_monte_carlo(with_root_seed(sc.with_weights(weights, weights_file), root_seed), monte_carlo)
            for sc in load_scenarios(suite)]
    preflight(scen)
    return scen


def with_root_seed(sc: Scenario, root_seed: int | None) -> Scenario:
    """``sc`` seeded from a suite's root seed (``--seed``): its seed becomes
    ``SeedSequence(root_seed, spawn_key=(crc32(name),))``, so each scenario of the suite gets its own stream
    and its samples derive from it as always. None: the scenario file's own seed is the root."""
    if root_seed is None:
        return sc
    import zlib

    derived = np.random.SeedSequence(root_seed, spawn_key=(zlib.crc32(sc.name.encode()),)).generate_state(1)[0]
    return replace(sc, seed=int(derived))

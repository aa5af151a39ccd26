"""A trajectory source for the tuners that *flies* each candidate turn.

For every weight pair the tuner tries, :class:`FlownSource` plans the turn,
flies it closed-loop (JSBSim AH-1S, MAVLink, noisy sensors, Kalman filter) for
``seeds`` different sensor/turbulence seeds, reconstructs each flown turn with
the offline smoother and returns the mean reconstructed ``upsilon`` (plus the
planned one). ``objective="flown"`` makes the tuner match what the helicopter
did; ``"planned"`` matches the plan but still reports the flown value.

The seeds are the same for every weight pair (common random numbers), so the
noise does not move the objective between iterations.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from typing import Any, Callable

import numpy as np

from aircraft import DEFAULT_AIRCRAFT
from planner import TurnPlanner, TurnRequest, Weights, load_envelope
from tuning.tuners import SourceSample

from harness.sim.flight import FlightConfig, run_flight
from harness.sim.procs import kill_pool, worker_init


class FlownEvaluationFailed(RuntimeError):
    """A closed-loop run inside a tuning iteration did not complete; exit code 1."""

    exit_code = 1


def _fly_one(args: tuple[FlightConfig, Any]) -> dict[str, Any]:
    cfg, plan = args
    r = run_flight(cfg, plan=plan)
    return {"status": r.status.value, "message": r.message, "upsilon_flown_deg_s": r.metrics.get("upsilon_flown_deg_s"),
            "upsilon_true_deg_s": r.metrics.get("upsilon_true_deg_s"), "seed": cfg.seed,
            "bank_rms_err_deg": r.metrics.get("bank_rms_err_deg")}


def _failed(o: dict[str, Any]) -> bool:
    """A flight that did not complete or gave no finite upsilon (the tuner cannot use it)."""
    u = o["upsilon_flown_deg_s"]
    return o["status"] != "completed" or u is None or not math.isfinite(u)


class FlownSource:
    """Plan with the weights, fly ``seeds`` closed-loop runs, return the reconstructed upsilon.

    Parameters
    ----------
    request : the turn to plan (airspeed, heading change, altitude).
    base : FlightConfig template (environment, sensors, link); its weights, turn and seed are replaced.
    seeds : how many seeded runs are averaged per weight pair.
    objective : "flown" or "planned".
    workers : processes flying the seeds in parallel (1 = in this process).
    on_flight : called in this process as each flight finishes, with the evaluation's index (0, 1, ...: the
        tuner's iteration), how many of its flights are done and whether this one failed (did not complete or
        gave no finite upsilon); :class:`TuningProgress` is one.
    """

    def __init__(self, request: TurnRequest, base: FlightConfig | None = None, seeds: int = 2,
                 objective: str = "flown", workers: int = 1, aircraft: str = DEFAULT_AIRCRAFT, nodes: int = 100,
                 first_seed: int = 1, on_flight: Callable[[int, int, bool], None] | None = None):
        if objective not in ("flown", "planned"):
            raise ValueError(f"objective must be 'flown' or 'planned', got {objective!r}")
        if seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {seeds}")
        self.request = request
        self.base = base or FlightConfig()
        self.seeds = [first_seed + i for i in range(seeds)]
        self.objective = objective
        self.planner = TurnPlanner(load_envelope(aircraft), nodes)
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None
        self.flights = 0
        self.evaluations = 0  # calls so far (each flies every seed once)
        self.on_flight = on_flight
        self.runs: list[dict[str, Any]] = []
        # flown upsilon moves by ~1e-4 relative between nearby weights from discretisation alone
        # (measured); tuners stop refining below this
        self.rel_resolution = 2e-3

    def _configs(self, weights: Weights) -> list[FlightConfig]:
        r = self.request
        return [replace(self.base, airspeed_kt=r.airspeed_kt, altitude_ft=r.altitude_ft,
                        heading_change_deg=r.heading_change_deg, heading_deg=r.initial_heading_deg,
                        weights=weights, seed=s, turbulence_seed=None, tlog_path=None) for s in self.seeds]

    def __call__(self, weights: Weights) -> SourceSample:
        res = self.planner.plan(self.request, weights)
        plan = res.trajectory
        jobs = [(c, plan) for c in self._configs(weights)]
        evaluation = self.evaluations
        self.evaluations += 1
        outs: list[dict[str, Any]] = []

        def finished(o: dict[str, Any]) -> None:
            outs.append(o)
            if self.on_flight is not None:
                self.on_flight(evaluation, len(outs), _failed(o))

        if self.workers > 1 and len(jobs) > 1:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(max_workers=min(self.workers, len(jobs)), initializer=worker_init,
                                                 initargs=(os.getpid(),))
            try:
                futures = [self._pool.submit(_fly_one, j) for j in jobs]
                for fut in as_completed(futures):  # each flight counted as it lands
                    finished(fut.result())
            except BaseException:  # Ctrl-C: do not wait for the flights under way
                kill_pool(self._pool)
                self._pool = None
                raise
            outs = [f.result() for f in futures]  # in seed order, as before
        else:
            for j in jobs:
                finished(_fly_one(j))
        self.flights += len(outs)
        bad = [o for o in outs if _failed(o)]
        if bad:
            raise FlownEvaluationFailed(f"a flown evaluation failed (seed {bad[0]['seed']}): {bad[0]['status']}: "
                               f"{bad[0]['message']}")
        flown = [o["upsilon_flown_deg_s"] for o in outs]
        u_flown = math.radians(float(np.mean(flown)))
        self.runs.append({"wt": weights.w_t, "ws": weights.w_s, "flown_deg_s": flown})
        return SourceSample(
            upsilon=u_flown if self.objective == "flown" else plan.upsilon,
            upsilon_planned=plan.upsilon, upsilon_flown=u_flown, saturation=res.saturation,
            extra={"flown_per_seed_deg_s": flown, "flown_std_deg_s": float(np.std(flown, ddof=1)) if len(flown) > 1
                   else 0.0},
        )

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> "FlownSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TuningProgress:
    """Progress of a tuning on flown turns: flights done, failures, elapsed and ETA (:mod:`harness.ci.progress`).

    A search's number of iterations is not known in advance: the count is of
    flights done *of at most* ``seeds * budget`` (``budget``: the most
    iterations the tuner makes, :data:`tuning.tuners.EVALUATION_BUDGET`), the
    ETA that bound's, and the current iteration with its flights is the
    detail. Said once at the start; :meth:`finish` settles the total when the
    search ends. Give it to :class:`FlownSource` as ``on_flight``.
    """

    def __init__(self, seeds: int, budget: int, *, label: str = "tuning flights", method: str = "bracket",
                 enabled: bool = True, stream: Any = None, interval_s: float | None = None,
                 tty: bool | None = None) -> None:
        import sys

        from harness.ci.progress import Progress

        self.seeds, self.budget = seeds, budget
        if enabled:
            print(f"heliturn: {label}: {seeds} flight{'s' if seeds != 1 else ''} per iteration, at most {budget} "
                  f"iterations (the {method} search's budget), so at most {seeds * budget} flights: the ETA is an "
                  f"upper bound", file=stream or sys.stderr, flush=True)
        self.bar = Progress(seeds * budget, label, at_most=True, enabled=enabled, stream=stream,
                            interval_s=interval_s, tty=tty)

    def __call__(self, iteration: int, flown: int, failed: bool) -> None:
        self.bar.set_detail(f"iteration {iteration}, {flown}/{self.seeds} flown")
        self.bar.advance(failed=failed)

    def finish(self, iterations: int) -> None:
        """The search ended after ``iterations`` (before its budget, as a search does)."""
        self.bar.finish(f"the search ended after {iterations} iterations")

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> "TuningProgress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

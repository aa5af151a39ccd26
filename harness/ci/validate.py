"""Weights validation before a flight test: fly the weights across a suite, say go or no-go.

A GO rests on dispersed runs: every scenario is flown ``monte_carlo`` times
(default :data:`DEFAULT_MONTE_CARLO`) with its dispersions (or heliturn's
defaults: wind, sensor noise, airspeed, turbulence seed), and the report
lists every run's seed. ``monte_carlo=0`` flies each scenario once,
undispersed: that is a *nominal check*, reported as such and never as GO.

Go needs both:

* every run of every scenario (each Monte Carlo sample) held every expectation
  of its scenario (safety corridors, end conditions, exit status); and
* the flown turns meet the paper's criterion against the demonstrations:
  ``|mean(upsilon_flown) - mean(upsilon_demos)| <= epsilon``, where
  ``upsilon_flown`` is each run's *reconstructed and smoothed* upsilon (the
  Kalman smoother's roll rate from the sensor data the flight computer
  received, post-processed like the demonstrations; not the planned and not
  the true one), the mean taken over the runs whose heading change matches
  the demos'; ``epsilon = epsilon_sigmas * std(upsilon_demos)`` (sample
  standard deviation), ``epsilon_sigmas`` being the weights file's own
  (``[criterion] epsilon_sigmas``, what the tuner accepted the weights with;
  :data:`DEFAULT_EPSILON_SIGMAS` when the file has none), floored at 5 % of the
  demos' mean so that a near-identical demo set still has a tolerance.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from tuning.demos import DemoSet
from tuning.method import interval_report
from tuning.weights_file import bootstrap_section, check_aircraft, check_smoothness, load_weights

from .regress import run_suite, validation_suite
from .reporting import Outcome, scenario_of
from .scenario import Scenario

EPSILON_FLOOR_FRACTION = 0.05
HEADING_MATCH_TOLERANCE_DEG = 15.0
KEEP_PASSING_SAMPLES = 5  # passing runs per scenario whose .tlog/.rrd are kept (all failed runs are)
DEFAULT_MONTE_CARLO = 5  # dispersed runs per scenario behind a GO (20 runs on the shipped suite)
DEFAULT_EPSILON_SIGMAS = 1.0  # as tuning.pipeline.criterion_section writes it when a file does not say
UPSILON_COMPARED = ("reconstructed and smoothed: the Kalman smoother's roll rate from the sensor data the flight "
                    "computer received, post-processed like the demonstrations (section 3.3)")

VERDICT_GO, VERDICT_NO_GO = "GO", "NO-GO"
VERDICT_NOMINAL_PASSED, VERDICT_NOMINAL_FAILED = "NOMINAL CHECK PASSED", "NOMINAL CHECK FAILED"


@dataclass(frozen=True)
class Agreement:
    """Flown vs demonstrated upsilon over the runs whose heading change matches the demonstrations' [deg/s]."""

    flown_mean_deg_s: float
    flown_n: int
    demos_mean_deg_s: float
    demos_std_deg_s: float
    epsilon_deg_s: float
    difference_deg_s: float
    accepted: bool
    unresolved_in_flight: str | None = None  # why flight cannot resolve the criterion (below the flight floor)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Criterion:
    """The go / no-go criterion on upsilon, as applied (and as the report states it)."""

    rule: str
    upsilon_compared: str
    epsilon_sigmas: float
    epsilon_sigmas_from: str  # where epsilon_sigmas came from: the weights file, or the default
    epsilon_floor_fraction: float
    heading_match_tolerance_deg: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ValidationResult:
    """Go / no-go for a weights file: the verdict, why not (``reasons``), every run's outcome, the upsilon
    agreement (None without demonstrations or matching runs), what the verdict rests on and the report.

    ``go`` is True only for :data:`VERDICT_GO`: a passed nominal check (``monte_carlo == 0``) is not a GO.
    """

    go: bool
    reasons: list[str]
    outcomes: Sequence[Outcome]  # a StreamedOutcomes from the results file (read again on each pass)
    agreement: Agreement | None
    report: Path
    interval: dict[str, Any] | None = None  # the weights file's bootstrap interval (tuning.method.interval_report)
    verdict: str = VERDICT_NO_GO
    monte_carlo: int = DEFAULT_MONTE_CARLO
    seeds: dict[str, list[int]] = dataclasses.field(default_factory=dict)  # scenario -> its runs' seeds
    criterion: Criterion | None = None
    epsilon_deg_s: float | None = None
    wall_s: float = 0.0

    @property
    def nominal(self) -> bool:
        return self.monte_carlo == 0

    def to_dict(self) -> dict[str, Any]:
        """What ``validate --json`` writes: verdict, basis, criterion, agreement, every run with its checks."""
        return self._head() | {"runs": [_run_dict(o) for o in self.outcomes]}

    def _head(self) -> dict[str, Any]:
        return {"verdict": self.verdict, "go": self.go, "nominal_check": self.nominal,
                "monte_carlo_per_scenario": self.monte_carlo, "seeds": self.seeds, "reasons": list(self.reasons),
                "criterion": self.criterion.to_dict() if self.criterion else None,
                "epsilon_deg_s": self.epsilon_deg_s,
                "agreement": self.agreement.to_dict() if self.agreement else None,
                "interval": self.interval, "report": str(self.report),
                "runs_total": len(self.outcomes), "runs_passed": sum(o.passed for o in self.outcomes)}

    def write_json(self, path: str | Path, extra: dict[str, Any] | None = None) -> Path:
        """:meth:`to_dict` (plus ``extra``) into ``path``, the runs streamed one at a time from the results."""
        from .reporting import write_json_streamed

        return write_json_streamed(path, self._head() | dict(extra or {}), "runs",
                                   (_run_dict(o) for o in self.outcomes))


def _run_dict(o: Outcome) -> dict[str, Any]:
    from .reporting import check_margin

    checks = [dict(c) | {"margin": check_margin(c)} for c in o.checks]
    return {"name": o.name, "scenario": Path(o.scenario).name, "seed": o.seed, "passed": o.passed,
            "status": o.status, "failures": list(o.failures), "checks": checks,
            "metrics": dict(o.metrics), "files": dict(o.files)}


def _shipped_validation_suite() -> Path:
    from scenarios import shipped_dir

    return shipped_dir() / "validation"


def _epsilon_sigmas(weights_file: Path, override: float | None) -> tuple[float, str]:
    """epsilon in demo sigmas: given, else the weights file's ``[criterion] epsilon_sigmas``, else the default."""
    from tuning.weights_file import read_weights_file

    if override is not None:
        return float(override), "given to validate"
    crit = read_weights_file(weights_file).get("criterion")
    v = crit.get("epsilon_sigmas") if isinstance(crit, dict) else None
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
        return float(v), f"{weights_file.name} [criterion] epsilon_sigmas"
    return DEFAULT_EPSILON_SIGMAS, f"default ({weights_file.name} has no [criterion] epsilon_sigmas)"


def validate(weights_file: str | Path, *, demos_path: str | Path | None = None,
             suite: Sequence[str | Path] | None = None, monte_carlo: int = DEFAULT_MONTE_CARLO,
             report_dir: str | Path = "heliturn-validation", workers: int | None = None, executor: str = "local",
             ray_address: str | None = None, epsilon_sigmas: float | None = None, progress: bool = True,
             recording_id: str | None = None, connect: Any = False,
             save: str | Path | None = None, junit: str | Path | None = None,
             signing_key_file: str | None = None, signing: bool = True,
             allow_aircraft_mismatch: bool = False, resume: bool = False,
             keep_passing: bool = False, root_seed: int | None = None) -> ValidationResult:
    """Fly ``weights_file`` across ``suite`` (default: the shipped validation suite), ``monte_carlo``
    dispersed runs per scenario (0: one nominal run each, a nominal check that is never a GO); write the
    report into ``report_dir`` and, with ``junit``, a JUnit XML file."""
    import time

    if monte_carlo < 0:
        raise ValueError(f"--monte-carlo: expected a count >= 0, got {monte_carlo}")
    t0, started = time.perf_counter(), time.time()
    weights_file = Path(weights_file)
    weights = load_weights(weights_file)
    sigmas, sigmas_from = _epsilon_sigmas(weights_file, epsilon_sigmas)
    criterion = Criterion(rule="|mean(upsilon flown) - mean(upsilon demos)| <= epsilon, epsilon = "
                               "max(epsilon_sigmas * std(upsilon demos), epsilon_floor_fraction * mean(upsilon demos))",
                          upsilon_compared=UPSILON_COMPARED, epsilon_sigmas=sigmas, epsilon_sigmas_from=sigmas_from,
                          epsilon_floor_fraction=EPSILON_FLOOR_FRACTION,
                          heading_match_tolerance_deg=HEADING_MATCH_TOLERANCE_DEG)
    check_smoothness(weights_file)  # the validation flights plan with the default smoothness term
    demos = DemoSet.load(demos_path) if demos_path else None
    demo_ups = [math.degrees(u) for u in demos.upsilons()] if demos is not None else None
    if demos is not None and len(demos) == 0:
        raise ValueError(f"{demos_path}: the demonstration set is empty")
    suite = list(suite) if suite else [_shipped_validation_suite()]
    scenarios = validation_suite(suite, weights, weights_file, monte_carlo, root_seed)
    if not allow_aircraft_mismatch:  # weights for another aircraft would otherwise get a GO
        for sc in scenarios:
            check_aircraft(weights_file, sc.aircraft)
    report_dir = Path(report_dir)
    outcomes = run_suite(scenarios, record_dir=str(report_dir / "runs"), keep_passing=keep_passing,
                         keep_passing_samples=KEEP_PASSING_SAMPLES, resume=resume, workers=workers,
                         executor=executor, ray_address=ray_address, demos_upsilon_deg_s=demo_ups,
                         progress=progress, label="validation runs", recording_id=recording_id,
                         connect=connect, save=save, signing_key_file=signing_key_file, signing=signing)
    reasons: list[str] = []
    seeds: dict[str, list[int]] = {}
    flown_list: list[float] = []  # one float per matching run: the criterion's sample
    matching_names: set[str] = set()
    dpsi_demo = float(np.mean([abs(math.degrees(d.delta_psi)) for d in demos.demonstrations])) \
        if demos is not None else math.nan
    heading = {sc.name: sc.turn.heading_change_deg for sc in scenarios}
    for o in outcomes:  # one pass over the results file
        base = scenario_of(o)
        seeds.setdefault(base, []).append(int(o.seed))
        if not o.passed:
            reasons.append(f"{o.name}: " + ("; ".join(o.failures) or o.status))
        if demos is not None and abs(abs(heading.get(base, math.nan)) - dpsi_demo) <= HEADING_MATCH_TOLERANCE_DEG:
            matching_names.add(base)
            flown_list.append(float(o.metrics.get("upsilon_flown_deg_s", math.nan)))
    agreement: Agreement | None = None
    eps = None
    if demos is not None:
        flown = np.array(flown_list, dtype=float)
        flown = flown[np.isfinite(flown)]
        mu, sd = float(np.mean(demo_ups)), float(np.std(demo_ups, ddof=1)) if len(demo_ups) > 1 else 0.0
        eps = max(sigmas * sd, EPSILON_FLOOR_FRACTION * mu)
        if flown.size == 0:
            reasons.append(f"no flown turn matches the demonstrations' heading change ({dpsi_demo:.0f} deg)")
        else:
            diff = abs(float(flown.mean()) - mu)
            unresolved = _unresolvable_in_flight(sorted(matching_names), scenarios, mu)
            agreement = Agreement(flown_mean_deg_s=float(flown.mean()), flown_n=int(flown.size), demos_mean_deg_s=mu,
                                  demos_std_deg_s=sd, epsilon_deg_s=eps, difference_deg_s=diff,
                                  accepted=diff <= eps and not unresolved, unresolved_in_flight=unresolved)
            if unresolved:
                # neither passed nor failed on the closed loop's own roll activity: no GO can rest on it
                reasons.append(f"the upsilon criterion cannot be resolved in flight: {unresolved}")
            elif diff > eps:
                reasons.append(f"mean flown upsilon {flown.mean():.3f} deg/s differs from the demonstrations' "
                               f"{mu:.3f} deg/s by {diff:.3f} > epsilon {eps:.3f} deg/s ({sigmas:g} sigma)")
    else:
        reasons.append("no demonstrations given (--demos): the flown turns cannot be compared with the pilot's")
    passed = not reasons
    if monte_carlo == 0:
        verdict = VERDICT_NOMINAL_PASSED if passed else VERDICT_NOMINAL_FAILED
    else:
        verdict = VERDICT_GO if passed else VERDICT_NO_GO
    interval = interval_report(bootstrap_section(weights_file), demo_ups)
    result = ValidationResult(go=verdict == VERDICT_GO, reasons=reasons, outcomes=outcomes, agreement=agreement,
                              report=report_dir / "report.md", interval=interval, verdict=verdict,
                              monte_carlo=monte_carlo, seeds=seeds, criterion=criterion, epsilon_deg_s=eps,
                              wall_s=time.perf_counter() - t0)
    from .report import write_validation_report

    write_validation_report(report_dir, result, weights=weights, weights_file=weights_file,
                            demo_upsilons_deg_s=demo_ups,
                            demos=list(demos.demonstrations) if demos is not None else None,
                            demos_path=Path(demos_path) if demos_path else None)
    if junit:
        from .reporting import write_junit

        write_junit(outcomes, junit, suite_name="heliturn.validate", started_unix_s=started,
                    wall_s=time.perf_counter() - t0, properties=_junit_properties(result, weights_file),
                    extra_cases=_criterion_cases(result))
    return result


def _junit_properties(res: ValidationResult, weights_file: Path) -> dict[str, Any]:
    props: dict[str, Any] = {"verdict": res.verdict, "weights_file": str(weights_file),
                             "monte_carlo_per_scenario": res.monte_carlo}
    if res.criterion is not None:
        props |= {"criterion.rule": res.criterion.rule, "criterion.upsilon_compared": res.criterion.upsilon_compared,
                  "criterion.epsilon_sigmas": f"{res.criterion.epsilon_sigmas:g}",
                  "criterion.epsilon_sigmas_from": res.criterion.epsilon_sigmas_from}
    if res.epsilon_deg_s is not None:
        props["criterion.epsilon_deg_s"] = f"{res.epsilon_deg_s:.4f}"
    for name, seeds in res.seeds.items():
        props[f"seeds.{name}"] = " ".join(map(str, seeds))
    return props


def _criterion_cases(res: ValidationResult) -> list[dict[str, Any]]:
    """The verdict's own criteria as test cases: the upsilon agreement and what the verdict rests on."""
    cases = []
    a = res.agreement
    if a is not None:
        cases.append({"name": "upsilon agreement with the demonstrations", "classname": "heliturn.validate.criterion",
                      "passed": a.accepted, "type": "upsilon_unresolved" if a.unresolved_in_flight else
                      "upsilon_agreement",
                      "message": (f"not judged: {a.unresolved_in_flight}; " if a.unresolved_in_flight else "")
                      + f"|{a.flown_mean_deg_s:.3f} - {a.demos_mean_deg_s:.3f}| = {a.difference_deg_s:.3f} "
                                 f"deg/s {'<=' if a.accepted else '>'} epsilon {a.epsilon_deg_s:.3f} deg/s "
                                 f"(margin {a.epsilon_deg_s - a.difference_deg_s:+.3f} deg/s, over {a.flown_n} runs)"})
    else:
        why = next((r for r in res.reasons if "demonstrations" in r or "heading change" in r), "not compared")
        cases.append({"name": "upsilon agreement with the demonstrations", "classname": "heliturn.validate.criterion",
                      "passed": False, "type": "upsilon_agreement", "message": why})
    cases.append({"name": "dispersed runs", "classname": "heliturn.validate.criterion", "passed": not res.nominal,
                  "type": "nominal_check_only",
                  "message": (f"{res.monte_carlo} dispersed runs per scenario" if not res.nominal else
                              "--monte-carlo 0: a nominal check, not a GO")})
    return cases


def _unresolvable_in_flight(matching: Sequence[str], scenarios: Sequence[Scenario], demos_mean_deg_s: float
                            ) -> str | None:
    """Why the demonstrations' mean upsilon lies below the flight floor of a condition that the matching
    scenarios (by name) fly in (the profile's ``[flight_floor]``), or None when every such condition resolves it."""
    from harness.sim.airframe import flight_floor_note

    by_name = {sc.name: sc for sc in scenarios}
    seen: set[tuple[str, str]] = set()
    for name in matching:
        sc = by_name.get(name)
        if sc is None or (sc.aircraft, sc.environment.turbulence) in seen:
            continue
        seen.add((sc.aircraft, sc.environment.turbulence))
        note = flight_floor_note(sc.aircraft, sc.environment.turbulence, demos_mean_deg_s)
        if note and "below the flight floor" in note:
            return f"{sc.name}: the demonstrations' {note}"
    return None

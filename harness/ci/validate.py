"""Weights validation before a flight test: fly the weights across a suite, say go or no-go.

Go needs both:

* every run of every scenario (and Monte Carlo sample) held every expectation
  of its scenario (safety corridors, end conditions, exit status); and
* the flown turns meet the paper's criterion against the demonstrations:
  ``|mean(upsilon_flown) - mean(upsilon_demos)| <= epsilon`` with
  ``epsilon = epsilon_sigmas * std(upsilon_demos)`` (default 2 sigma, floored
  at 5 % of the demos' mean so a near-identical demo set still has a
  tolerance), taken over the runs whose heading change matches the demos'.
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
from .reporting import Outcome
from .scenario import Scenario

EPSILON_FLOOR_FRACTION = 0.05
HEADING_MATCH_TOLERANCE_DEG = 15.0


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

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ValidationResult:
    """Go / no-go for a weights file: why not (``reasons``), every run's outcome, the upsilon agreement
    (None without demonstrations or matching runs) and the report written."""

    go: bool
    reasons: list[str]
    outcomes: list[Outcome]
    agreement: Agreement | None
    report: Path
    interval: dict[str, Any] | None = None  # the weights file's bootstrap interval (tuning.method.interval_report)


def _shipped_validation_suite() -> Path:
    from scenarios import shipped_dir

    return shipped_dir() / "validation"


def validate(weights_file: str | Path, *, demos_path: str | Path | None = None,
             suite: Sequence[str | Path] | None = None, monte_carlo: int = 0,
             report_dir: str | Path = "heliturn-validation", workers: int | None = None, executor: str = "local",
             ray_address: str | None = None, epsilon_sigmas: float = 2.0, progress: bool = True,
             recording_id: str | None = None, connect: Any = False,
             save: str | Path | None = None, signing_key_file: str | None = None,
             signing: bool = True, allow_aircraft_mismatch: bool = False) -> ValidationResult:
    weights_file = Path(weights_file)
    weights = load_weights(weights_file)
    check_smoothness(weights_file)  # the validation flights plan with the default smoothness term
    demos = DemoSet.load(demos_path) if demos_path else None
    demo_ups = [math.degrees(u) for u in demos.upsilons()] if demos is not None else None
    if demos is not None and len(demos) == 0:
        raise ValueError(f"{demos_path}: the demonstration set is empty")
    suite = list(suite) if suite else [_shipped_validation_suite()]
    scenarios = validation_suite(suite, weights, weights_file, monte_carlo)
    if not allow_aircraft_mismatch:  # weights for another aircraft would otherwise get a GO
        for sc in scenarios:
            check_aircraft(weights_file, sc.aircraft)
    report_dir = Path(report_dir)
    outcomes = run_suite(scenarios, record_dir=str(report_dir / "runs"), keep_passing=True, workers=workers,
                         executor=executor, ray_address=ray_address, demos_upsilon_deg_s=demo_ups,
                         progress=progress, label="validation runs", recording_id=recording_id,
                         connect=connect, save=save, signing_key_file=signing_key_file, signing=signing)
    reasons: list[str] = []
    for o in outcomes:
        if not o.passed:
            reasons.append(f"{o.name}: " + ("; ".join(o.failures) or o.status))
    agreement: Agreement | None = None
    eps = None
    if demos is not None:
        dpsi_demo = float(np.mean([abs(math.degrees(d.delta_psi)) for d in demos.demonstrations]))
        matching = [o for o in outcomes
                    if abs(abs(_heading_change(o, scenarios)) - dpsi_demo) <= HEADING_MATCH_TOLERANCE_DEG]
        flown = np.array([o.metrics.get("upsilon_flown_deg_s", math.nan) for o in matching], dtype=float)
        flown = flown[np.isfinite(flown)]
        mu, sd = float(np.mean(demo_ups)), float(np.std(demo_ups, ddof=1)) if len(demo_ups) > 1 else 0.0
        eps = max(epsilon_sigmas * sd, EPSILON_FLOOR_FRACTION * mu)
        if flown.size == 0:
            reasons.append(f"no flown turn matches the demonstrations' heading change ({dpsi_demo:.0f} deg)")
        else:
            diff = abs(float(flown.mean()) - mu)
            agreement = Agreement(flown_mean_deg_s=float(flown.mean()), flown_n=int(flown.size), demos_mean_deg_s=mu,
                                  demos_std_deg_s=sd, epsilon_deg_s=eps, difference_deg_s=diff, accepted=diff <= eps)
            if diff > eps:
                reasons.append(f"flown upsilon {flown.mean():.3f} deg/s differs from the demonstrations' "
                               f"{mu:.3f} deg/s by {diff:.3f} > epsilon {eps:.3f} deg/s")
    else:
        reasons.append("no demonstrations given (--demos): the flown turns cannot be compared with the pilot's")
    go = not reasons
    interval = interval_report(bootstrap_section(weights_file), demo_ups)
    from .report import write_validation_report

    md = write_validation_report(report_dir, go=go, reasons=reasons, weights=weights, weights_file=weights_file,
                                 outcomes=outcomes, demo_upsilons_deg_s=demo_ups,
                                 demos=list(demos.demonstrations) if demos is not None else None,
                                 epsilon_deg_s=eps, agreement=agreement,
                                 demos_path=Path(demos_path) if demos_path else None, interval=interval)
    return ValidationResult(go=go, reasons=reasons, outcomes=outcomes, agreement=agreement, report=Path(md),
                            interval=interval)


def _heading_change(outcome: Outcome, scenarios: Sequence[Scenario]) -> float:
    base = outcome.name.split("#")[0]
    for sc in scenarios:
        if sc.name == base:
            return sc.turn.heading_change_deg
    return math.nan

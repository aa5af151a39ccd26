"""Judging a finished closed-loop run against a scenario's expectations (corridors).

:func:`evaluate` turns a :class:`~harness.sim.types.RunResult` and
:class:`~harness.ci.scenario.Expectations` into a :class:`Verdict`: one
:class:`Check` per expectation the scenario sets. Nothing here raises on a
bad or incomplete result: a missing series or metric is a failed check whose
message names the missing key.

What is read from the result
----------------------------
``result.truth`` (equal-length arrays): ``t_s`` and the error series
``bank_error_deg``, ``beta_deg`` (sideslip), ``altitude_error_ft``,
``airspeed_error_kt``, ``cross_track_m``, ``heading_error_deg``, with the
boolean ``in_turn`` mask (turn entry to turn exit). Corridors are judged on
``|series|`` at every sample where ``in_turn`` is true; a non-finite sample
there counts as a violation.
``result.metrics``: ``bank_rms_err_deg``, ``sideslip_rms_deg``,
``final_heading_error_deg``, ``upsilon_flown_deg_s``, ``upsilon_planned_deg_s``.
``result.status``: the run's :class:`~harness.sim.types.ExitStatus`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .scenario import Expectations, Scenario
from harness.sim.types import RunResult

# expectation -> (truth series, quantity in messages, unit)
CORRIDORS: dict[str, tuple[str, str, str]] = {
    "bank_error_max_deg": ("bank_error_deg", "bank error", "deg"),
    "sideslip_max_deg": ("beta_deg", "sideslip", "deg"),
    "altitude_error_max_ft": ("altitude_error_ft", "altitude error", "ft"),
    "airspeed_error_max_kt": ("airspeed_error_kt", "airspeed error", "kt"),
    "cross_track_max_m": ("cross_track_m", "cross-track error", "m"),
    "heading_error_max_deg": ("heading_error_deg", "heading error", "deg"),
}
# expectation -> (metric key, quantity, unit); the metric's absolute value must not exceed the bound
METRIC_BOUNDS: dict[str, tuple[str, str, str]] = {
    "bank_error_rms_deg": ("bank_rms_err_deg", "bank error RMS", "deg"),
    "sideslip_rms_deg": ("sideslip_rms_deg", "sideslip RMS", "deg"),
    "final_heading_error_max_deg": ("final_heading_error_deg", "final heading error", "deg"),
}


class DemosFormatError(ValueError):
    """A demos JSON file has no upsilon values where expected; the message names the file."""


@dataclass(frozen=True)
class Check:
    """One expectation judged. ``value``/``bound`` in ``unit``; ``first_violation_t_s`` only for corridors."""

    name: str
    passed: bool
    value: float | str | None
    bound: float | str | None
    unit: str
    first_violation_t_s: float | None
    message: str


@dataclass(frozen=True)
class Verdict:
    """All checks of one run; ``passed`` is True when every check passed (and there is at least the exit check)."""

    passed: bool
    checks: list[Check] = field(default_factory=list)

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def summary(self) -> str:
        """One line: PASS, or FAIL with the failed checks' messages."""
        if self.passed:
            return f"PASS ({len(self.checks)} checks)"
        return "FAIL: " + "; ".join(c.message for c in self.failures)

    def to_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "checks": [asdict(c) for c in self.checks]}


def load_demo_upsilons(path: str | Path) -> list[float]:
    """Upsilon values [deg/s] of the demonstrations in a JSON file.

    Accepted shapes: a heliturn demonstration set (``tuning.demos.DemoSet``,
    upsilon computed from each demonstration's smoothed roll-rate profile); a
    list of numbers; ``{"upsilon_deg_s": [...]}``; or
    ``{"demonstrations": [{"upsilon_deg_s": x, ...}, ...]}``.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DemosFormatError(f"{p}: cannot read demos JSON: {exc}".replace("\n", " ")) from None
    if isinstance(data, dict) and data.get("format") == "heliturn-demoset":
        from tuning.demos import DemoSet

        try:
            demos = DemoSet.from_dict(data, where=str(p))
        except ValueError as exc:
            raise DemosFormatError(str(exc)) from None
        if len(demos) == 0:
            raise DemosFormatError(f"{p}: the demonstration set is empty")
        return [math.degrees(u) for u in demos.upsilons()]
    if isinstance(data, dict) and "upsilon_deg_s" in data:
        values = data["upsilon_deg_s"]
    elif isinstance(data, dict) and isinstance(data.get("demonstrations"), list):
        try:
            values = [d["upsilon_deg_s"] for d in data["demonstrations"]]
        except (KeyError, TypeError):
            raise DemosFormatError(f"{p}: demonstrations[*].upsilon_deg_s: every demonstration needs a number") from None
    else:
        values = data
    if not isinstance(values, list) or not values or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
        raise DemosFormatError(f"{p}: expected a non-empty list of finite upsilon_deg_s numbers")
    return [float(v) for v in values]


def _fmt(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.1f}"


def format_value_and_limit(value: float, bound: float) -> tuple[str, str]:
    """``value`` and ``bound`` with the same decimals: at least two, at least enough to show each one's first
    two significant digits (a 0.001 deg limit is not "0.00"), and as many as it takes (up to six) to tell
    them apart: 5.96 vs 6.00, 6.004 vs 6.000 (a rounded "6 exceeded 6" hides how close it was)."""
    d0 = 2
    for x in (value, bound):
        if x != 0 and math.isfinite(x) and abs(x) < 1:
            d0 = max(d0, min(6, 1 - math.floor(math.log10(abs(x)))))
    for d in range(d0, 7):
        a, b = f"{value:.{d}f}", f"{bound:.{d}f}"
        if a != b or value == bound:
            return a, b
    return a, b


def _vs(value: float, bound: float, unit: str, verb: str) -> str:
    """``"6.004 kt exceeded bound 6.000 kt"`` / ``"5.96 kt within bound 6.00 kt"``."""
    a, b = format_value_and_limit(value, bound)
    return f"{a} {unit} {verb} bound {b} {unit}"


def _corridor(name: str, bound: float, truth: dict[str, np.ndarray]) -> Check:
    key, qty, unit = CORRIDORS[name]
    missing = [k for k in ("t_s", "in_turn", key) if k not in truth]
    if missing:
        return Check(name, False, None, bound, unit, None,
                     f"{qty}: cannot check, result.truth has no key {missing[0]!r}")
    t = np.asarray(truth["t_s"], dtype=float)
    mask = np.asarray(truth["in_turn"], dtype=bool)
    x = np.asarray(truth[key], dtype=float)
    if not (t.shape == mask.shape == x.shape) or t.ndim != 1:
        return Check(name, False, None, bound, unit, None,
                     f"{qty}: cannot check, truth series t_s, in_turn, {key} differ in shape "
                     f"({t.shape}, {mask.shape}, {x.shape})")
    if not mask.any():
        return Check(name, False, None, bound, unit, None, f"{qty}: cannot check, in_turn marks no samples")
    a = np.abs(x[mask])
    tt = t[mask]
    bad = ~np.isfinite(a) | (a > bound)
    value = float(np.max(a)) if np.all(np.isfinite(a)) else math.nan
    if bad.any():
        t0 = float(tt[np.argmax(bad)])
        shown = f"{_vs(value, bound, unit, 'exceeded')}" if math.isfinite(value) else \
            f"{value} {unit} exceeded bound {_fmt(bound)} {unit}"
        return Check(name, False, value, bound, unit, t0, f"{qty} {shown} first at t={t0:.2f} s")
    return Check(name, True, value, bound, unit, None, f"{qty} max {_vs(value, bound, unit, 'within')}")


def _metric(metrics: dict[str, Any], key: str, qty: str, name: str, bound: Any, unit: str) -> tuple[float | None, Check | None]:
    if key not in metrics or metrics[key] is None:
        return None, Check(name, False, None, bound, unit, None, f"{qty}: cannot check, result.metrics has no key {key!r}")
    v = metrics[key]
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
        return None, Check(name, False, None, bound, unit, None, f"{qty}: result.metrics[{key!r}] is not a finite number: {v!r}")
    return float(v), None


def _metric_bound(name: str, bound: float, metrics: dict[str, Any]) -> Check:
    key, qty, unit = METRIC_BOUNDS[name]
    v, fail = _metric(metrics, key, qty, name, bound, unit)
    if fail is not None:
        return fail
    a = abs(v)
    ok = a <= bound
    verb = "within" if ok else "exceeded"
    return Check(name, ok, a, bound, unit, None, f"{qty} {_vs(a, bound, unit, verb)}")


def _upsilon_demos(exp: Expectations, metrics: dict[str, Any], demos: Sequence[float] | None) -> Check:
    name = "upsilon_epsilon_deg_s" if exp.upsilon_epsilon_deg_s is not None else "upsilon_epsilon_sigmas"
    qty = "|upsilon flown - mean(upsilon demos)|"
    if not demos:
        return Check(name, False, None, None, "deg/s", None,
                     f"{qty}: cannot check, no demonstration upsilons (set expect.demos or pass demos_upsilon_deg_s)")
    d = np.asarray(demos, dtype=float)
    if exp.upsilon_epsilon_deg_s is not None:
        eps, how = exp.upsilon_epsilon_deg_s, ""
    else:
        if d.size < 2:
            return Check(name, False, None, None, "deg/s", None,
                         f"{qty}: cannot check, upsilon_epsilon_sigmas needs >= 2 demonstrations, got {d.size}")
        sd = float(np.std(d, ddof=1))
        eps, how = exp.upsilon_epsilon_sigmas * sd, f" ({exp.upsilon_epsilon_sigmas:g} sigma, sigma={_fmt(sd)} deg/s)"
    flown, fail = _metric(metrics, "upsilon_flown_deg_s", qty, name, eps, "deg/s")
    if fail is not None:
        return fail
    mean = float(np.mean(d))
    err = abs(flown - mean)
    ok = err <= eps
    e_s, eps_s = format_value_and_limit(err, eps)
    return Check(name, ok, err, eps, "deg/s", None,
                 f"{qty} = |{flown:.3f} - {mean:.3f}| = {e_s} deg/s "
                 f"{'within' if ok else 'exceeded'} epsilon {eps_s} deg/s{how} over {d.size} demos")


def _upsilon_planned(bound_pct: float, metrics: dict[str, Any]) -> Check:
    name, qty = "upsilon_flown_vs_planned_max_pct", "upsilon flown vs planned"
    flown, fail = _metric(metrics, "upsilon_flown_deg_s", qty, name, bound_pct, "%")
    if fail is not None:
        return fail
    planned, fail = _metric(metrics, "upsilon_planned_deg_s", qty, name, bound_pct, "%")
    if fail is not None:
        return fail
    if planned <= 0:
        return Check(name, False, None, bound_pct, "%", None, f"{qty}: cannot check, upsilon_planned_deg_s is {planned:g}")
    pct = 100.0 * abs(flown - planned) / planned
    ok = pct <= bound_pct
    p_s, b_s = format_value_and_limit(pct, bound_pct)
    return Check(name, ok, pct, bound_pct, "%", None,
                 f"{qty} differ by {p_s} % ({flown:.3f} vs {planned:.3f} deg/s), "
                 f"{'within' if ok else 'exceeded'} bound {b_s} %")


def evaluate(scenario_or_expectations: Scenario | Expectations, result: RunResult,
             demos_upsilon_deg_s: Sequence[float] | None = None) -> Verdict:
    """Judge ``result`` against the expectations.

    Parameters
    ----------
    scenario_or_expectations : a loaded scenario (its ``expect``) or an :class:`Expectations`.
    result : the finished run.
    demos_upsilon_deg_s : demonstration upsilons [deg/s]; when None and the
        expectations name a ``demos`` file, they are read from it.

    Returns
    -------
    Verdict
        Checks in a fixed order: exit status, corridors, RMS and end bounds, upsilon.
    """
    exp = scenario_or_expectations.expect if isinstance(scenario_or_expectations, Scenario) else scenario_or_expectations
    truth = result.truth or {}
    metrics = result.metrics or {}
    status = getattr(result.status, "value", result.status)
    checks = [Check("exit_status", status == exp.exit_status, str(status), exp.exit_status, "", None,
                    f"exit status {status!r}" + (" as expected" if status == exp.exit_status
                                                 else f", expected {exp.exit_status!r}")
                    + (f" ({result.message})" if status != exp.exit_status and result.message else ""))]
    for name in CORRIDORS:
        bound = getattr(exp, name)
        if bound is not None:
            checks.append(_corridor(name, bound, truth))
    for name in METRIC_BOUNDS:
        bound = getattr(exp, name)
        if bound is not None:
            checks.append(_metric_bound(name, bound, metrics))
    if exp.upsilon_epsilon_deg_s is not None or exp.upsilon_epsilon_sigmas is not None:
        demos = demos_upsilon_deg_s
        if demos is None and exp.demos is not None:
            try:
                demos = load_demo_upsilons(exp.demos)
            except DemosFormatError as exc:
                checks.append(Check("upsilon_demos", False, None, None, "deg/s", None, str(exc)))
                demos = None
        if not any(c.name == "upsilon_demos" for c in checks):
            checks.append(_upsilon_demos(exp, metrics, demos))
    if exp.upsilon_flown_vs_planned_max_pct is not None:
        checks.append(_upsilon_planned(exp.upsilon_flown_vs_planned_max_pct, metrics))
    return Verdict(all(c.passed for c in checks), checks)

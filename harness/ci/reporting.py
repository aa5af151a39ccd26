"""Outputs of the regression runner: JUnit XML, JSON summary, baselines, the terminal table.

An :class:`Outcome` is one flown scenario sample: plain, picklable data (it
crosses process and Ray boundaries), written to JSON with :meth:`Outcome.to_dict`.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

from planner.atomic import atomic_write, write_text

# metric -> (absolute tolerance, relative tolerance); a move beyond BOTH is a regression
BASELINE_TOLERANCES: dict[str, tuple[float, float]] = {
    "bank_rms_err_deg": (0.15, 0.25),
    "bank_max_err_deg": (0.4, 0.25),
    "sideslip_rms_deg": (0.15, 0.25),
    "sideslip_max_deg": (0.4, 0.25),
    "altitude_max_dev_ft": (2.0, 0.25),
    "airspeed_max_dev_kt": (0.5, 0.25),
    "heading_change_error_deg": (0.3, 0.5),
    "cross_track_max_m": (3.0, 0.25),
    "upsilon_flown_deg_s": (0.2, 0.05),
}
BASELINE_FORMAT = "heliturn-baseline"


@dataclass
class Outcome:
    """One flown scenario sample and its verdict.

    ``failures``: one-line messages of the failed expectations;
    ``regressions``: those of :func:`compare_baseline`; ``metrics``: the run's
    (units in keys); ``files``: recordings kept (``tlog``, ``rrd``);
    ``checks``: every expectation with value and bound; ``profiles``: flown
    bank and roll-rate around the turn (for the validation report's plots).
    """

    name: str
    scenario: str  # the scenario file
    seed: int
    passed: bool = False
    status: str = "error"  # an ExitStatus value, or "error" when the run could not be made
    failures: list[str] = field(default_factory=list)
    regressions: list[str] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0
    checks: list[dict[str, Any]] = field(default_factory=list)
    profiles: dict[str, list[float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def write_junit(outcomes: Sequence[Outcome], path: str | Path, suite_name: str = "heliturn.regress") -> Path:
    """One <testcase> per outcome (scenario, or Monte Carlo sample); failures name the violated expectation."""
    failures = sum(1 for o in outcomes if not o.passed)
    total_t = sum(float(o.wall_s) for o in outcomes)
    suite = ET.Element("testsuite", name=suite_name, tests=str(len(outcomes)), failures=str(failures),
                       errors="0", time=f"{total_t:.3f}")
    for o in outcomes:
        case = ET.SubElement(suite, "testcase", classname=Path(o.scenario).stem,
                             name=o.name, time=f"{float(o.wall_s):.3f}")
        if not o.passed:
            msgs = list(o.failures) + list(o.regressions)
            f = ET.SubElement(case, "failure", message=(msgs[0] if msgs else o.status),
                              type=o.status)
            f.text = "\n".join(msgs)
        props = ET.SubElement(case, "properties")
        for k, v in sorted(o.metrics.items()):
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                ET.SubElement(props, "property", name=k, value=f"{v:.6g}")
        for k, v in sorted(o.files.items()):
            ET.SubElement(props, "property", name=f"file.{k}", value=str(v))
    tree = ET.ElementTree(ET.Element("testsuites"))
    tree.getroot().append(suite)
    ET.indent(tree)
    path = Path(path)
    with atomic_write(path, "wb") as fh:  # a kill or a full disk never leaves half a report
        tree.write(fh, encoding="utf-8", xml_declaration=True)
    return path


def summary_dict(outcomes: Sequence[Outcome]) -> dict[str, Any]:
    """Deterministic summary: no wall times or paths (those depend on the machine and worker count)."""
    rows = []
    for o in outcomes:
        rows.append({
            "name": o.name,
            "scenario": Path(o.scenario).name,
            "passed": o.passed,
            "status": o.status,
            "failures": o.failures,
            "regressions": o.regressions,
            "seed": o.seed,
            "metrics": {k: v for k, v in sorted(o.metrics.items()) if not _machine_dependent(k)},
        })
    return {
        "total": len(rows),
        "passed": sum(r["passed"] for r in rows),
        "failed": sum(not r["passed"] for r in rows),
        "results": rows,
    }


def _machine_dependent(key: str) -> bool:
    """Wall-clock figures differ between machines and worker counts; they stay out of the summary."""
    return key == "real_time_factor" or key.endswith("wall_s")


def write_json(obj: Any, path: str | Path) -> Path:
    """``obj`` as JSON in ``path``, replaced atomically (a baseline update, a summary)."""
    return write_text(path, json.dumps(obj, indent=2, default=str))


@dataclass(frozen=True)
class Baseline:
    """A regression baseline: metrics per scenario, and the tolerances they are compared with.

    ``tolerances``: metric -> (absolute, relative); a move beyond BOTH is a
    regression. The file's own table is used (a baseline without one uses
    :data:`BASELINE_TOLERANCES`), and an updated baseline keeps it.
    """

    scenarios: dict[str, dict[str, float]] = field(default_factory=dict)
    tolerances: dict[str, tuple[float, float]] = field(default_factory=lambda: dict(BASELINE_TOLERANCES))

    def __bool__(self) -> bool:
        return bool(self.scenarios)


def _one_line(message: str, limit: int = 300) -> str:
    message = message.replace("\n", " ").replace("\r", " ")
    return message if len(message) <= limit else message[: limit - 3] + "..."


def load_baseline(path: str | Path) -> Baseline:
    """The baseline in ``path`` (an empty one if the file does not exist yet); errors name the file and key."""
    path = Path(path)
    if not path.exists():
        return Baseline()
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: baseline is not UTF-8 text (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: baseline is not valid JSON: {exc}") from None
    except RecursionError:
        raise ValueError(f"{path}: baseline is nested too deeply to be a heliturn baseline") from None
    if not isinstance(doc, dict) or doc.get("format") != BASELINE_FORMAT or not isinstance(doc.get("scenarios"), dict):
        raise ValueError(f"{path}: not a heliturn baseline (expected format={BASELINE_FORMAT!r} and a 'scenarios' table)")
    for name, metrics in doc["scenarios"].items():  # checked here, not after a suite has flown
        if not isinstance(metrics, dict):
            raise ValueError(_one_line(f"{path}: scenarios.{name}: expected a table of metric -> number, got {metrics!r}"))
        for key, v in metrics.items():
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ValueError(_one_line(f"{path}: scenarios.{name}.{key}: expected a number or null, got {v!r}"))
    table = doc.get("tolerances", BASELINE_TOLERANCES)
    if not isinstance(table, dict):
        raise ValueError(f"{path}: tolerances must be a table of metric -> [absolute, relative], got {table!r}")
    tolerances: dict[str, tuple[float, float]] = {}
    for key, v in table.items():
        if key not in BASELINE_TOLERANCES:
            raise ValueError(f"{path}: tolerances.{key}: not a baseline metric (expected one of "
                             f"{', '.join(BASELINE_TOLERANCES)})")
        ok = (isinstance(v, (list, tuple)) and len(v) == 2
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0 for x in v))
        if not ok:
            raise ValueError(f"{path}: tolerances.{key}: expected [absolute, relative] numbers >= 0, got {v!r}")
        tolerances[key] = (float(v[0]), float(v[1]))
    return Baseline(scenarios=doc["scenarios"], tolerances=tolerances)


def compare_baseline(outcomes: list[Outcome], baseline: Baseline) -> None:
    """Mark outcomes whose metrics moved beyond the baseline's tolerances (in place): they fail."""
    for o in outcomes:
        ref = baseline.scenarios.get(o.name)
        if not ref or not o.metrics:
            continue
        for key, (atol, rtol) in baseline.tolerances.items():
            if key not in ref or key not in o.metrics:
                continue
            new, old = o.metrics[key], ref[key]
            if new is None or old is None or not all(map(math.isfinite, (new, old))):
                continue
            d = abs(new - old)
            if d > atol and d > rtol * abs(old):
                o.regressions.append(
                    f"regression: {key} moved from {old:.4g} to {new:.4g} (tolerance {atol:g} abs and {rtol:.0%} rel)")
        if o.regressions:
            o.passed = False


def updated_baseline(outcomes: Sequence[Outcome], old: Baseline) -> dict[str, Any]:
    """Baseline with the metrics of every outcome whose expectations held (a regression against the old
    baseline is accepted: that is what updating means); failing ones keep their old entry. The old
    baseline's tolerances are kept."""
    scen = dict(old.scenarios)
    for o in outcomes:
        if not o.failures and o.status == "completed":
            scen[o.name] = {k: o.metrics[k] for k in BASELINE_TOLERANCES if k in o.metrics}
    return {"format": BASELINE_FORMAT, "version": 1, "tolerances": {k: list(v) for k, v in old.tolerances.items()},
            "scenarios": dict(sorted(scen.items()))}


def print_table(outcomes: Sequence[Outcome], console=None) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = console or Console()
    t = Table(title="heliturn scenarios")
    for col in ("scenario", "result", "bank rms/max deg", "sideslip rms/max deg", "alt dev ft", "hdg err deg",
                "upsilon flown deg/s", "reason"):
        t.add_column(col)
    for o in outcomes:
        m = o.metrics

        def f(key: str, fmt: str = ".2f") -> str:
            v = m.get(key)
            return "-" if v is None else format(v, fmt)

        reasons = list(o.failures) + list(o.regressions)
        t.add_row(  # names and messages are text, not markup ("give [weights] or ...")
            escape(o.name),
            "[green]PASS[/green]" if o.passed else "[red]FAIL[/red]",
            f"{f('bank_rms_err_deg')}/{f('bank_max_err_deg')}",
            f"{f('sideslip_rms_deg')}/{f('sideslip_max_deg')}",
            f("altitude_max_dev_ft", ".1f"),
            f("heading_change_error_deg"),
            f("upsilon_flown_deg_s"),
            escape(reasons[0]) if reasons else "",
        )
    console.print(t)
    for o in outcomes:
        for msg in list(o.failures) + list(o.regressions):
            console.print(f"FAIL {o.name}: {msg}", soft_wrap=True, highlight=False, markup=False)
    n_fail = sum(not o.passed for o in outcomes)
    console.print(f"{len(outcomes) - n_fail} passed, {n_fail} failed")

"""Outputs of the regression runner: JUnit XML, JSON summary, baselines, the terminal table.

An :class:`Outcome` is one flown scenario sample: plain, picklable data (it
crosses process and Ray boundaries), written to JSON with :meth:`Outcome.to_dict`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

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


def _junit_time(seconds: float) -> float:
    """A time as JUnit readers take it: seconds, at most three decimals, never negative (the xsd's SUREFIRE_TIME)."""
    return round(max(0.0, float(seconds)), 3)


def _case_report(o: Outcome) -> str:
    """Every check of one run, with its value, limit and margin, then its metrics (the test case's system-out)."""
    lines = [f"seed {o.seed}, exit status {o.status}"]
    for c in o.checks:
        margin = check_margin(c)
        lines.append(f"{'PASS' if c['passed'] else 'FAIL'} {c['name']}: {c['message']}"
                     + (f" (margin {margin:+.3f} {c['unit']})" if margin is not None else ""))
    lines += list(o.regressions)
    lines += [f"{k} = {v:.6g}" for k, v in sorted(o.metrics.items())
              if isinstance(v, (int, float)) and not isinstance(v, bool)]
    lines += [f"file.{k} = {v}" for k, v in sorted(o.files.items())]
    return "\n".join(lines)


def check_margin(check: dict[str, Any]) -> float | None:
    """How far a numeric check's value is inside its limit (``bound - value``; negative: by how much it failed)."""
    v, b = check.get("value"), check.get("bound")
    if isinstance(v, bool) or isinstance(b, bool) or not isinstance(v, (int, float)) or not isinstance(b, (int, float)):
        return None
    if not (math.isfinite(v) and math.isfinite(b)):
        return None
    return float(b) - float(v)


def write_junit(outcomes: Sequence[Outcome], path: str | Path, suite_name: str = "heliturn.regress", *,
                started_unix_s: float | None = None, wall_s: float | None = None,
                properties: dict[str, Any] | None = None, extra_cases: Sequence[dict[str, Any]] = ()) -> Path:
    """JUnit XML (junitparser) that Jenkins' xunit plugin reads (its ``junit-10.xsd``).

    One ``<testcase>`` per outcome (scenario, or Monte Carlo sample). A failed
    expectation is a ``<failure>`` whose ``type`` is the check that failed
    (``sideslip_max_deg``; ``baseline:METRIC`` for a regression), one per
    failed check; a run that could not be made is an ``<error>``. Each case's
    ``<system-out>`` lists every check with its limit and margin, and the
    run's metrics. Suite-level ``<properties>`` (the schema allows them only
    there) hold ``properties``. ``time`` of the suite is ``wall_s`` (the wall
    time of the whole run, not the sum of the cases, which overlap on several
    workers); ``timestamp`` is ``started_unix_s`` in UTC; ``hostname`` this
    machine. ``extra_cases``: further cases as dicts ``name``, ``classname``,
    ``passed``, ``type``, ``message`` (validate's go / no-go criteria).

    Written in two passes over ``outcomes`` (counts, then the cases one at a
    time into junitparser's skeleton of the file), so that a suite read back
    from its results file is never held whole.
    """
    import datetime
    import io
    import re
    import socket

    from junitparser import Error, Failure, JUnitXml, TestCase, TestSuite
    from junitparser.junitparser import etree  # the tree junitparser builds on (lxml where installed)

    def outcome_case(o: Outcome) -> Any:
        case = TestCase(name=o.name, classname=Path(o.scenario).stem, time=_junit_time(o.wall_s))
        results: list[Any] = []
        if o.status == "error" and not o.checks:  # the run could not be made (bad input, a crash)
            msgs = list(o.failures) or ["the run could not be made"]
            results.append(Error(msgs[0], "error"))
        else:
            failed = [c for c in o.checks if not c["passed"]]
            for c in failed:
                f = Failure(c["message"], c["name"])
                margin = check_margin(c)
                f.text = c["message"] + (f" (margin {margin:+.3f} {c['unit']})" if margin is not None else "")
                results.append(f)
            if not failed and o.failures:  # failures without a check record (older outcomes)
                results.append(Failure(o.failures[0], o.status))
            for r in o.regressions:
                key = r.split(":", 1)[1].split()[0] if ":" in r else "baseline"
                results.append(Failure(r, f"baseline:{key}"))
        if results:
            case.result = results
        case.system_out = _case_report(o)
        return case

    def extra_case(c: dict[str, Any]) -> Any:
        case = TestCase(name=c["name"], classname=c.get("classname", suite_name), time=0.0)
        if not c["passed"]:
            case.result = [Failure(c["message"], c["type"])]
        case.system_out = c["message"]
        return case

    def cases():
        for o in outcomes:
            yield outcome_case(o), float(o.wall_s)
        for c in extra_cases:
            yield extra_case(c), 0.0

    # pass 1: the counts the suite's attributes need (junitparser would count <failure> elements)
    n_cases = n_err = n_fail = 0
    wall_sum = 0.0
    for case, w in cases():
        n_cases += 1
        wall_sum += w
        is_err = any(isinstance(r, Error) for r in case.result)
        n_err += is_err
        n_fail += bool(case.result) and not is_err
    suite = TestSuite(suite_name)
    for k, v in (properties or {}).items():  # before the cases: properties come first in every reader's view
        suite.add_property(str(k), str(v))
    marker = "heliturn-cases-go-here"
    suite.add_testcase(TestCase(name=marker))
    xml = JUnitXml(suite_name)
    xml.add_testsuite(suite)
    for el in (suite, xml):
        el.tests, el.failures, el.errors = n_cases, n_fail, n_err
    wall = wall_s if wall_s is not None else wall_sum
    suite.time = xml.time = _junit_time(wall)
    started = started_unix_s if started_unix_s is not None else datetime.datetime.now().timestamp() - wall
    suite.timestamp = datetime.datetime.fromtimestamp(started, datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")
    suite.hostname = socket.gethostname()
    suite._elem.attrib["skipped"] = "0"
    # junit-10.xsd has no 'skipped' on <testsuites> (only on <testsuite>); junitparser writes one there
    xml._elem.attrib.pop("skipped", None)
    buf = io.BytesIO()
    xml.write(buf, pretty=True)
    skeleton = buf.getvalue().decode("utf-8")
    m = re.search(r"[ \t]*<testcase [^>]*name=\"" + marker + r"\"[^>]*/>\n?", skeleton)
    if m is None:  # pragma: no cover - junitparser's serialisation changed
        raise RuntimeError("write_junit: cannot find the place of the test cases in junitparser's output")
    from planner.atomic import atomic_write

    # pass 2: the cases, each serialised alone and written as it is made (never the whole tree in memory)
    with atomic_write(path) as fh:
        fh.write(skeleton[: m.start()])
        for case, _ in cases():
            fh.write("\t\t" + etree.tostring(case._elem, encoding="unicode").strip() + "\n")
        fh.write(skeleton[m.end():])
    return Path(path)


def _summary_row(o: Outcome) -> dict[str, Any]:
    return {
        "name": o.name,
        "scenario": Path(o.scenario).name,
        "passed": o.passed,
        "status": o.status,
        "failures": o.failures,
        "regressions": o.regressions,
        "seed": o.seed,
        "metrics": {k: v for k, v in sorted(o.metrics.items()) if not _machine_dependent(k)},
    }


def summary_dict(outcomes: Sequence[Outcome]) -> dict[str, Any]:
    """Deterministic summary: no wall times or paths (those depend on the machine and worker count)."""
    rows = [_summary_row(o) for o in outcomes]
    return {
        "total": len(rows),
        "passed": sum(r["passed"] for r in rows),
        "failed": sum(not r["passed"] for r in rows),
        "results": rows,
    }


def write_summary_json(outcomes: Iterable[Outcome], path: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """:func:`summary_dict` (plus ``extra``) written to ``path`` in two passes over ``outcomes``, the rows
    streamed one at a time (a results file read back is never held whole)."""
    n = passed = 0
    for o in outcomes:
        n += 1
        passed += bool(o.passed)
    head = {"total": n, "passed": passed, "failed": n - passed} | dict(extra or {})
    return write_json_streamed(path, head, "results", (_summary_row(o) for o in outcomes))


def write_json_streamed(path: str | Path, head: dict[str, Any], key: str, items: Iterable[Any]) -> Path:
    """One JSON object, ``head``'s keys then ``key``: a list of ``items``, written item by item and replaced
    atomically (the same document ``json.dumps(head | {key: list(items)})`` gives, without the list)."""
    with atomic_write(path) as fh:
        fh.write("{\n")
        for k, v in head.items():
            fh.write(f"  {json.dumps(str(k))}: {json.dumps(v, default=str)},\n")
        fh.write(f"  {json.dumps(key)}: [")
        sep = "\n    "
        for item in items:
            fh.write(sep + json.dumps(item, default=str))
            sep = ",\n    "
        fh.write("\n  ]\n}\n")
    return Path(path)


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


def baseline_check(baseline: Baseline):
    """A function that marks one outcome (in place) whose metrics moved beyond the baseline's tolerances:
    it fails. Applied to streamed outcomes as they are read (:meth:`StreamedOutcomes.with_transform`)."""

    def check(o: Outcome) -> None:
        ref = baseline.scenarios.get(o.name)
        if not ref or not o.metrics:
            return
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

    return check


def compare_baseline(outcomes: list[Outcome], baseline: Baseline) -> None:
    """Mark outcomes whose metrics moved beyond the baseline's tolerances (in place): they fail."""
    check = baseline_check(baseline)
    for o in outcomes:
        check(o)


def _baseline_entry(o: Outcome) -> dict[str, Any] | None:
    """An outcome's metrics as its baseline entry, when its expectations held (else None)."""
    if o.failures or o.status != "completed":
        return None
    return {k: o.metrics[k] for k in BASELINE_TOLERANCES if k in o.metrics}


def write_updated_baseline(outcomes: Iterable[Outcome], old: Baseline, path: str | Path) -> Path:
    """The baseline updated with the metrics of every outcome whose expectations held (a regression against
    the old baseline is accepted: that is what updating means); failing ones keep their old entry, and the
    old baseline's tolerances are kept. Written to ``path`` (atomically) as the outcomes are read, one at a
    time: runs in suite order, then the old baseline's entries for runs not in this suite. Nothing
    proportional to the run count is held beyond the old baseline itself (loaded already, for the
    comparison)."""
    untouched = dict.fromkeys(old.scenarios)  # old entries no run of this suite replaces (yet)
    head = {"format": BASELINE_FORMAT, "version": 1,
            "tolerances": {k: list(v) for k, v in old.tolerances.items()}}

    def entries():
        for o in outcomes:
            untouched.pop(o.name, None)
            entry = _baseline_entry(o)
            if entry is None:  # a failed run keeps its old entry, if it had one
                entry = old.scenarios.get(o.name)
            if entry is not None:
                yield o.name, entry
        for name in untouched:
            yield name, old.scenarios[name]

    with atomic_write(path) as fh:
        fh.write("{\n")
        for k, v in head.items():
            fh.write(f"  {json.dumps(k)}: {json.dumps(v)},\n")
        fh.write('  "scenarios": {')
        sep = "\n    "
        for name, entry in entries():
            fh.write(f"{sep}{json.dumps(name)}: {json.dumps(entry, default=str)}")
            sep = ",\n    "
        fh.write("\n  }\n}\n")
    return Path(path)


def output_console(file: Any = None):
    """A rich Console for stdout (or ``file``): the terminal's width in a terminal; in a pipe or a CI log no
    width limit, so that tables keep whole scenario names and reasons (rich's default there is 80 columns)."""
    import sys

    from rich.console import Console

    stream = file or sys.stdout
    tty = hasattr(stream, "isatty") and stream.isatty()
    return Console(file=file, width=None if tty else 100_000, soft_wrap=not tty)


TABLE_RUNS_MAX = 40  # up to this many runs: one row each; more: one row per scenario, plus the failed runs
TABLE_FAILED_MAX = 40  # failed runs listed one per row under the per-scenario table (the rest are counted)
_RUN_COLUMNS = ("scenario", "result", "bank rms/max deg", "sideslip rms/max deg", "alt dev ft", "hdg err deg",
                "upsilon flown deg/s", "reason")


def _run_row(o: Outcome) -> tuple[str, ...]:
    from rich.markup import escape

    m = o.metrics

    def f(key: str, fmt: str = ".2f") -> str:
        v = m.get(key)
        return "-" if v is None else format(v, fmt)

    return (  # names and messages are text, not markup ("give [weights] or ...")
        escape(o.name),
        "[green]PASS[/green]" if o.passed else "[red]FAIL[/red]",
        f"{f('bank_rms_err_deg')}/{f('bank_max_err_deg')}",
        f"{f('sideslip_rms_deg')}/{f('sideslip_max_deg')}",
        f("altitude_max_dev_ft", ".1f"),
        f("heading_change_error_deg"),
        f("upsilon_flown_deg_s"),
        escape("; ".join(list(o.failures) + list(o.regressions))),
    )


def scenario_of(o: Outcome) -> str:
    """The scenario a run belongs to: its name without the Monte Carlo sample (``NAME#K`` -> ``NAME``)."""
    return o.name.rpartition("#")[0] if "#" in o.name else o.name


class _ScenarioStats:
    """Running per-scenario figures for the summary table: counts, the worst of each error metric, and the
    mean and range of the flown upsilon (constant memory per scenario)."""

    WORST = ("bank_rms_err_deg", "bank_max_err_deg", "sideslip_rms_deg", "sideslip_max_deg",
             "altitude_max_dev_ft", "heading_change_error_deg")

    def __init__(self) -> None:
        self.runs = self.failed = 0
        self.worst: dict[str, float] = {}
        self.u_sum, self.u_n, self.u_min, self.u_max = 0.0, 0, math.inf, -math.inf

    def add(self, o: Outcome) -> None:
        self.runs += 1
        self.failed += not o.passed
        for k in self.WORST:
            v = o.metrics.get(k)
            if isinstance(v, (int, float)) and math.isfinite(v):
                self.worst[k] = max(self.worst.get(k, -math.inf), abs(float(v)))
        u = o.metrics.get("upsilon_flown_deg_s")
        if isinstance(u, (int, float)) and math.isfinite(u):
            self.u_sum, self.u_n = self.u_sum + u, self.u_n + 1
            self.u_min, self.u_max = min(self.u_min, u), max(self.u_max, u)

    def row(self, name: str) -> tuple[str, ...]:
        from rich.markup import escape

        def w(key: str, fmt: str = ".2f") -> str:
            v = self.worst.get(key)
            return "-" if v is None else format(v, fmt)

        ups = f"{self.u_sum / self.u_n:.2f} ({self.u_min:.2f}, {self.u_max:.2f})" if self.u_n else "-"
        return (escape(name), str(self.runs), str(self.runs - self.failed),
                f"[red]{self.failed}[/red]" if self.failed else "0",
                f"{w('bank_rms_err_deg')}/{w('bank_max_err_deg')}", f"{w('sideslip_rms_deg')}/{w('sideslip_max_deg')}",
                w("altitude_max_dev_ft", ".1f"), w("heading_change_error_deg"), escape(ups))


def print_table(outcomes: Sequence[Outcome], console=None, *, runs_max: int = TABLE_RUNS_MAX,
                failed_max: int = TABLE_FAILED_MAX) -> None:
    """The suite on the terminal. Up to ``runs_max`` runs: a row per run. More: a row per scenario (runs,
    passed, failed, the worst of each error metric, the flown upsilon's mean and range), then the first
    ``failed_max`` failed runs a row each and the count of the others; made in one pass over ``outcomes``,
    so that what is held does not grow with the run count. Then every shown failure's messages in full, and
    the counts."""
    from rich.table import Table

    console = console or output_console()
    n_total = n_fail = 0
    shown: list[tuple[str, list[str]]] = []  # (name, messages) of the runs with a row, for the FAIL lines
    if len(outcomes) <= runs_max:
        t = Table(title="heliturn scenarios")
        for col in _RUN_COLUMNS:
            t.add_column(col)
        for o in outcomes:
            n_total += 1
            n_fail += not o.passed
            t.add_row(*_run_row(o))
            shown.append((o.name, list(o.failures) + list(o.regressions)))
        console.print(t)
        more_failed = 0
    else:
        stats: dict[str, _ScenarioStats] = {}
        failed_rows: list[tuple[str, ...]] = []
        more_failed = 0
        for o in outcomes:
            n_total += 1
            stats.setdefault(scenario_of(o), _ScenarioStats()).add(o)
            if o.passed:
                continue
            n_fail += 1
            if len(failed_rows) < failed_max:
                failed_rows.append(_run_row(o))
                shown.append((o.name, list(o.failures) + list(o.regressions)))
            else:
                more_failed += 1
        t = Table(title=f"heliturn scenarios: {n_total} runs (worst of each metric over a scenario's runs)")
        for col in ("scenario", "runs", "passed", "failed", "bank rms/max deg", "sideslip rms/max deg", "alt dev ft",
                    "hdg err deg", "upsilon flown deg/s: mean (min, max)"):
            t.add_column(col)
        for name, st in stats.items():
            t.add_row(*st.row(name))
        console.print(t)
        if failed_rows:
            shown_n = len(failed_rows)
            title = (f"failed runs ({shown_n} of {n_fail})" if more_failed else f"failed runs ({n_fail})")
            ft = Table(title=title)
            for col in _RUN_COLUMNS:
                ft.add_column(col)
            for row in failed_rows:
                ft.add_row(*row)
            console.print(ft)
    for name, msgs in shown:
        for msg in msgs:
            console.print(f"FAIL {name}: {msg}", soft_wrap=True, highlight=False, markup=False)
    if more_failed:
        console.print(f"... and {more_failed} more failed runs, not shown (every run is in --json, --junit and the "
                      "record folder's results.jsonl)", soft_wrap=True, highlight=False, markup=False)
    console.print(f"{n_total - n_fail} passed, {n_fail} failed")

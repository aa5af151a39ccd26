"""The terminal table and the updated baseline hold nothing proportional to the run count (issue 16)."""

from __future__ import annotations

import io
import json
import weakref

from rich.console import Console

from harness.ci.reporting import (BASELINE_FORMAT, BASELINE_TOLERANCES, TABLE_FAILED_MAX, TABLE_RUNS_MAX, Baseline,
                                  Outcome, print_table, write_updated_baseline)


class LiveCounted:
    """A read-once-per-iteration sequence of outcomes, as StreamedOutcomes is, that counts how many of the
    outcomes it made are alive at once (``peak``)."""

    def __init__(self, n: int, scenarios: int = 3, fail_every: int = 7) -> None:
        self.n, self.scenarios, self.fail_every = n, scenarios, fail_every
        self.alive = self.peak = 0

    def __len__(self) -> int:
        return self.n

    def _gone(self) -> None:
        self.alive -= 1

    def __iter__(self):
        for i in range(self.n):
            sc, k = i % self.scenarios, i // self.scenarios
            failed = self.fail_every > 0 and i % self.fail_every == 0
            o = Outcome(name=f"sc{sc}#{k}", scenario=f"sc{sc}.toml", seed=i, passed=not failed, status="completed",
                        failures=[f"sideslip {i} deg exceeded bound"] if failed else [],
                        metrics={"bank_rms_err_deg": 0.1 + i / 1000, "bank_max_err_deg": 1.0,
                                 "sideslip_rms_deg": 0.2, "sideslip_max_deg": 0.5 + i / 10_000,
                                 "altitude_max_dev_ft": 3.0, "heading_change_error_deg": 0.1,
                                 "upsilon_flown_deg_s": 13.0 + sc, "cross_track_max_m": 1.0})
            self.alive += 1
            self.peak = max(self.peak, self.alive)
            weakref.finalize(o, self._gone)
            yield o


def _print(outcomes, **kw) -> str:
    buf = io.StringIO()
    print_table(outcomes, console=Console(file=buf, width=400), **kw)
    return buf.getvalue()


def test_a_small_suite_keeps_a_row_per_run():
    outs = LiveCounted(TABLE_RUNS_MAX, fail_every=1000)
    text = _print(outs)
    assert all(f"sc{i % 3}#{i // 3} " in text for i in range(TABLE_RUNS_MAX))
    assert f"{TABLE_RUNS_MAX - 1} passed, 1 failed" in text


def test_a_large_suite_prints_scenarios_and_failed_runs_in_bounded_memory():
    n = 3000
    outs = LiveCounted(n)
    text = _print(outs)
    n_fail = len(range(0, n, 7))
    assert f"{n - n_fail} passed, {n_fail} failed" in text
    assert f"heliturn scenarios: {n} runs" in text
    for sc in range(3):  # one row per scenario, with its counts
        runs = len(range(sc, n, 3))
        fails = sum(1 for i in range(sc, n, 3) if i % 7 == 0)
        assert any(line.startswith(f"│ sc{sc} ") and f"│ {runs} " in line and f"│ {runs - fails} " in line
                   and f"│ {fails} " in line for line in text.splitlines()), text[:3000]
    # the worst sideslip of scenario 2 is its last run's (2999: 0.5 + 0.2999)
    assert "0.20/0.80" in next(line for line in text.splitlines() if line.startswith("│ sc2 "))
    assert f"failed runs ({TABLE_FAILED_MAX} of {n_fail})" in text
    assert f"... and {n_fail - TABLE_FAILED_MAX} more failed runs, not shown" in text
    assert text.count("FAIL sc") == TABLE_FAILED_MAX  # the shown runs' messages in full, no more
    assert "sc0#0 " in text and f"sc{(7 * 45) % 3}#{7 * 45 // 3} " not in text  # the first failures, not later ones
    assert outs.peak <= 3  # one pass, one outcome at a time: nothing of the runs is held


def test_the_row_limit_is_a_parameter():
    text = _print(LiveCounted(10, fail_every=0), runs_max=5)
    assert "heliturn scenarios: 10 runs" in text and "failed runs" not in text and "10 passed, 0 failed" in text


def updated_baseline(outcomes, old: Baseline) -> dict:
    """The updated baseline built whole in a dict (what --update-baseline wrote before it was streamed): the
    reference the streamed file must equal."""
    scen = dict(old.scenarios)
    for o in outcomes:
        if not o.failures and o.status == "completed":
            scen[o.name] = {k: o.metrics[k] for k in BASELINE_TOLERANCES if k in o.metrics}
    return {"format": BASELINE_FORMAT, "version": 1, "tolerances": {k: list(v) for k, v in old.tolerances.items()},
            "scenarios": dict(sorted(scen.items()))}


def test_the_streamed_baseline_is_the_dict_baseline(tmp_path):
    old = Baseline(scenarios={"sc0#0": {"bank_rms_err_deg": 9.0}, "gone#1": {"bank_rms_err_deg": 2.0},
                              "sc1#0": {"bank_rms_err_deg": 7.0}},
                   tolerances={"bank_rms_err_deg": (0.1, 0.2)})
    outs = LiveCounted(300)
    path = write_updated_baseline(outs, old, tmp_path / "b.json")
    doc = json.loads(path.read_text())
    want = updated_baseline(LiveCounted(300), old)
    assert doc == want  # the same document (key order aside)
    assert doc["scenarios"]["gone#1"] == {"bank_rms_err_deg": 2.0}  # not in this suite: kept
    assert doc["scenarios"]["sc0#0"] == {"bank_rms_err_deg": 9.0}  # run 0 failed: its old entry stays
    assert doc["scenarios"]["sc1#0"]["bank_rms_err_deg"] == 0.101  # run 1 passed: updated
    assert "sc1#2" not in doc["scenarios"]  # run 7 failed and had no entry: none is made
    assert outs.peak <= 3

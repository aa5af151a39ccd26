"""Issue 16: progress of `tune --source flown`, `tune --bootstrap N` and `demo` (flights or resamples done,
failures, elapsed, ETA), as the plain lines a pipe shows; `--quiet`; the result does not depend on it."""

from __future__ import annotations

import inspect
import io
import math
import re

import pytest

import harness.ci.progress as progress
from harness.ci.progress import Progress
from tests.clihelp import run_cli
from tuning.tuners import ALGORITHM1_MAX_ITER, BRACKET_MAX_SOLVES, EVALUATION_BUDGET, SourceSample, algorithm1, bracket

LINE = re.compile(r"^heliturn: tuning flights (\d+) done of at most (\d+) \(iteration (\d+), (\d+)/(\d+) flown\), "
                  r"(\d+) failed, .* elapsed, ETA at most .*$")


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """The smallest demonstration set tune takes with a spread: 2 turns of 90 deg at 70 kt."""
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope
    from tuning.demos import generate_self_set

    ds = generate_self_set(Weights.from_log10_ratio(1.0), TurnRequest(70.0, 90.0), TurnPlanner(load_envelope(), 100),
                           spread=0.05, count=2, seed=3)
    return str(ds.save(tmp_path_factory.mktemp("demos") / "d.json"))


def _learned(path) -> dict:
    import tomllib

    doc = tomllib.loads(path.read_text())
    res = doc["result"]
    return {"weights": doc["weights"], "solves": res["planner_solves"], "message": res["message"],
            "bootstrap": doc.get("bootstrap")}


# ------------------------------------------------------------------ the progress module's bounded count
def test_bounded_count_says_at_most_and_settles_when_the_search_ends():
    buf = io.StringIO()
    p = Progress(80, "tuning flights", at_most=True, stream=buf, interval_s=0.0)
    p.set_detail("iteration 0, 1/2 flown")
    p.advance()
    p.set_detail("iteration 0, 2/2 flown")
    p.advance(failed=True)
    assert p.eta_s() is not None and p.eta_s() > 0  # the rest of the budget at this rate
    p.finish("the search ended after 1 iterations")
    assert p.eta_s() == 0
    p.close()
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("heliturn: tuning flights 1 done of at most 80 (iteration 0, 1/2 flown), 0 failed, ")
    assert "ETA at most " in lines[0]
    assert lines[1].startswith("heliturn: tuning flights 2 done of at most 80 (iteration 0, 2/2 flown), 1 failed")
    assert lines[-1].startswith("heliturn: tuning flights 2/2 done (the search ended after 1 iterations), 1 failed")
    assert lines[-1].endswith("ETA 0 s") and len(lines) == 3


def test_failed_label_and_the_default_period_read_when_made(monkeypatch):
    buf = io.StringIO()
    monkeypatch.setattr(progress, "PLAIN_INTERVAL_S", 0.0)
    p = Progress(3, "bootstrap resamples", stream=buf, failed_label="not identifiable")
    p.advance(failed=True)
    assert buf.getvalue().startswith("heliturn: bootstrap resamples 1/3 done, 1 not identifiable, ")
    p.close()


@pytest.mark.parametrize("columns, shown", [(80, False), (160, True)])
def test_bar_shows_the_detail_where_the_terminal_has_room(monkeypatch, columns, shown):
    monkeypatch.setenv("COLUMNS", str(columns))
    buf = io.StringIO()
    p = Progress(8, "tuning flights", at_most=True, stream=buf, tty=True)
    p.set_detail("iteration 0, 1/2 flown")
    p.advance()
    p.finish("the search ended after 1 iterations")
    p.close()
    out = buf.getvalue()
    assert "1/1" in out and "0 failed" in out and "heliturn:" not in out  # the bar, not plain lines
    assert ("the search ended after 1 iterations" in out) is shown


def test_evaluation_budget_is_the_tuners_own_cap():
    """The ETA of a flown tuning is that of this budget: it must be the defaults the tuners stop at."""
    assert inspect.signature(bracket).parameters["max_solves"].default == BRACKET_MAX_SOLVES
    assert inspect.signature(algorithm1).parameters["max_iter"].default == ALGORITHM1_MAX_ITER
    assert EVALUATION_BUDGET == {"bracket": BRACKET_MAX_SOLVES, "algorithm1": ALGORITHM1_MAX_ITER}

    def step(w):  # a source no search can close in: a jump across the target
        u = math.radians(10.0) * (1.5 if w.log10_ratio > 0.3 else 0.5)
        return SourceSample(upsilon=u, upsilon_planned=u)

    calls = []
    for method, kw in (("bracket", {"max_solves": 6}), ("algorithm1", {"max_iter": 7})):
        calls.clear()
        fn = bracket if method == "bracket" else algorithm1
        res = fn(math.radians(10.0), lambda w: calls.append(w) or step(w), **kw)
        assert 1 < len(calls) == res.solves <= next(iter(kw.values())), (method, res.message)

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


# ------------------------------------------------------------------ tune --source flown
def test_flown_tune_counts_its_flights_in_a_pipe_and_quiet_prints_none(demos, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(progress, "PLAIN_INTERVAL_S", 0.0)  # a line per flight, to check every count
    w = tmp_path / "w.toml"
    rc, out, err = run_cli(["tune", demos, "--source", "flown", "--seeds", "1", "-o", str(w)], capsys)
    assert rc == 0, err
    learned = _learned(w)
    n = learned["solves"]  # iterations = flown evaluations, one flight each
    assert n >= 2 and out.count("  iteration ") == n
    lines = [ln for ln in err.splitlines() if ln.startswith("heliturn: tuning flights")]
    assert lines[0] == ("heliturn: tuning flights: 1 flight per iteration, at most 40 iterations (the bracket "
                        "search's budget), so at most 40 flights: the ETA is an upper bound")
    counts = [LINE.match(ln) for ln in lines[1:-1]]
    assert all(counts), lines
    assert [(int(m[1]), int(m[2]), int(m[3]), int(m[4]), int(m[6])) for m in counts] == \
        [(k + 1, 40, k, 1, 0) for k in range(n)]
    assert lines[-1].startswith(f"heliturn: tuning flights {n}/{n} done (the search ended after {n} iterations), "
                                "0 failed, ")
    wq = tmp_path / "wq.toml"
    rc, out_q, err_q = run_cli(["tune", demos, "--source", "flown", "--seeds", "1", "-o", str(wq), "--quiet"],
                               capsys)
    assert rc == 0, err_q
    assert "heliturn: tuning flights" not in err_q and "ETA" not in err_q
    assert out_q.count("  iteration ") == n  # --quiet silences the progress, not the result
    assert _learned(wq) == learned  # the same weights, bit for bit, with and without progress


@pytest.mark.slow
def test_flown_tune_in_worker_processes_counts_each_flight_as_it_lands(demos, tmp_path, capsys, monkeypatch):
    """--seeds 2 flies each iteration's two flights in two processes: each is counted when it lands, and the
    result is that of a --quiet run."""
    monkeypatch.setattr(progress, "PLAIN_INTERVAL_S", 0.0)
    w, wq = tmp_path / "w.toml", tmp_path / "wq.toml"
    rc, _, err = run_cli(["tune", demos, "--source", "flown", "--seeds", "2", "-o", str(w)], capsys)
    assert rc == 0, err
    n = _learned(w)["solves"]
    counts = [LINE.match(ln) for ln in err.splitlines() if LINE.match(ln)]
    assert [(int(m[1]), int(m[2]), int(m[3]), int(m[4]), int(m[5])) for m in counts] == \
        [(2 * k + j, 80, k, j, 2) for k in range(n) for j in (1, 2)]
    assert f"heliturn: tuning flights {2 * n}/{2 * n} done (the search ended after {n} iterations), 0 failed" in err
    rc, _, err_q = run_cli(["tune", demos, "--source", "flown", "--seeds", "2", "-o", str(wq), "--quiet"], capsys)
    assert rc == 0 and "tuning flights" not in err_q, err_q
    assert _learned(wq) == _learned(w)


def test_flown_tune_counts_a_flight_that_did_not_complete(demos, tmp_path, capsys, monkeypatch):
    """A flight that does not complete stops the tuning (exit 1): the last progress line counts it as failed."""
    import harness.flown as flown

    monkeypatch.setattr(progress, "PLAIN_INTERVAL_S", 3600.0)  # only the last line
    flights = []

    def fly(job):
        cfg, plan = job
        flights.append(cfg.seed)
        ok = len(flights) < 3
        return {"status": "completed" if ok else "diverged", "message": "" if ok else "test: the run diverged",
                "upsilon_flown_deg_s": math.degrees(plan.upsilon) * 1.02 if ok else None,
                "upsilon_true_deg_s": None, "seed": cfg.seed, "bank_rms_err_deg": None}

    monkeypatch.setattr(flown, "_fly_one", fly)
    rc, _, err = run_cli(["tune", demos, "--source", "flown", "--seeds", "1", "-o", str(tmp_path / "w.toml")], capsys)
    assert rc == 1 and "a flown evaluation failed" in err and "test: the run diverged" in err, err
    (last,) = [ln for ln in err.splitlines() if LINE.match(ln)]
    assert LINE.match(last).groups()[:6] == ("3", "40", "2", "1", "1", "1"), last
    assert not (tmp_path / "w.toml").exists()


# ------------------------------------------------------------------ tune --bootstrap N
def test_bootstrap_counts_its_resamples_to_n_and_quiet_prints_none(demos, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(progress, "PLAIN_INTERVAL_S", 0.0)
    w = tmp_path / "w.toml"
    rc, _, err = run_cli(["tune", demos, "--bootstrap", "5", "-o", str(w)], capsys)
    assert rc == 0, err
    lines = [ln for ln in err.splitlines() if ln.startswith("heliturn: bootstrap resamples")]
    # one line per resample at this period, the last one not repeated at the end
    assert [ln.split(" done")[0] for ln in lines] == [f"heliturn: bootstrap resamples {k}/5" for k in range(1, 6)]
    assert all(", 0 not identifiable, " in ln and " elapsed, ETA " in ln for ln in lines)
    assert lines[-1].endswith("ETA 0 s")
    wq = tmp_path / "wq.toml"
    rc, _, err_q = run_cli(["tune", demos, "--bootstrap", "5", "-o", str(wq), "--quiet"], capsys)
    assert rc == 0 and "bootstrap resamples" not in err_q and "ETA" not in err_q
    assert _learned(wq) == _learned(w) and _learned(w)["bootstrap"]["n"] == 5


def test_planned_tune_without_bootstrap_prints_no_progress(demos, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(progress, "PLAIN_INTERVAL_S", 0.0)
    rc, _, err = run_cli(["tune", demos, "-o", str(tmp_path / "w.toml")], capsys)
    assert rc == 0 and "ETA" not in err and "resamples" not in err and "flights" not in err, err


# ------------------------------------------------------------------ demo
@pytest.mark.slow
def test_demo_quiet_prints_no_progress_and_learns_the_same(tmp_path, capsys):
    from harness.cli import main

    rc = main(["demo", "--out", str(tmp_path / "a"), "--quick", "--workers", "1"])
    cap = capsys.readouterr()
    assert rc == 0, cap.out + cap.err
    flights = [ln for ln in cap.err.splitlines() if ln.startswith("heliturn: tuning flights ")]
    m = re.match(r"heliturn: tuning flights (\d+)/(\d+) done \(the search ended after (\d+) iterations\), 0 failed",
                 flights[-1])
    assert m and m[1] == m[2] == m[3], flights  # --quick: one seed, a flight per iteration
    assert int(m[1]) == _learned(tmp_path / "a" / "weights.toml")["solves"]
    assert any(ln.startswith("heliturn: validation runs 2/2 done") for ln in cap.err.splitlines()), cap.err
    rc = main(["demo", "--out", str(tmp_path / "b"), "--quick", "--workers", "1", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0, cap.out + cap.err
    assert "ETA" not in cap.err and "tuning flights" not in cap.err and "validation runs" not in cap.err, cap.err
    assert _learned(tmp_path / "b" / "weights.toml") == _learned(tmp_path / "a" / "weights.toml")

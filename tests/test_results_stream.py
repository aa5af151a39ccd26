"""Results streamed to results.jsonl, resumed, read back in suite order; lazy jobs; plain progress lines."""

from __future__ import annotations

import io
import json
from dataclasses import replace
from pathlib import Path

import pytest

from harness.ci import regress
from harness.ci.progress import Progress
from harness.ci.reporting import Outcome, summary_dict
from harness.ci.results import RESULTS_FILE, ResultsStore, ResumeError, read_results
from harness.ci.scenario import load_scenario
from scenarios import shipped_dir

DISPERSED = shipped_dir() / "right90_70kt_dispersed.toml"


def _outcome(name: str, passed: bool = True, **metrics) -> Outcome:
    return Outcome(name=name, scenario="/s/a.toml", seed=1, passed=passed, status="completed",
                   metrics=dict(metrics), profiles={"tau_s": [0.0, 1.0], "bank_deg": [0.0, 2.0]})


def test_store_appends_reads_back_in_suite_order_and_resumes(tmp_path):
    path = tmp_path / RESULTS_FILE
    st = ResultsStore(path, "fp1")
    st.append("k2", 2, _outcome("a#2", x=2.0), 2)
    st.append("k0", 0, _outcome("a#0", x=0.0), 0)
    outs = st.outcomes()
    assert [o.name for o in outs] == ["a#0", "a#2"] and len(outs) == 2
    assert [o.name for o in outs] == ["a#0", "a#2"]  # read again, same order
    again = ResultsStore(path, "fp1", resume=True)
    assert again.done == {"k2": 2, "k0": 0} and again.failed_before == 0
    again.append("k1", 1, _outcome("a#1", passed=False), 1)
    assert [o.name for o in again.outcomes()] == ["a#0", "a#1", "a#2"]
    assert [r["order"] for r in read_results(path)] == [2, 0, 1]  # the file is in finishing order


def test_torn_last_line_is_cut_off_with_a_note_and_the_run_flown_again(tmp_path):
    path = tmp_path / RESULTS_FILE
    st = ResultsStore(path, "fp")
    st.append("k0", 0, _outcome("a#0"), 0)
    st.close()
    with open(path, "ab") as fh:  # what SIGKILL in the middle of a write leaves
        fh.write(b'{"key": "k1", "order": 1, "outc')
    notes: list[str] = []
    again = ResultsStore(path, "fp", resume=True, note=notes.append)
    assert list(again.done) == ["k0"]
    assert len(notes) == 1 and "cut off" in notes[0]
    again.append("k1", 1, _outcome("a#1"), 1)
    assert [o.name for o in again.outcomes()] == ["a#0", "a#1"]
    assert all(line.endswith(b"\n") for line in path.read_bytes().splitlines(keepends=True))


def test_resume_of_another_suite_is_refused_in_one_line(tmp_path):
    path = tmp_path / RESULTS_FILE
    ResultsStore(path, "fp-a").close()
    with pytest.raises(ResumeError, match="another suite") as exc:
        ResultsStore(path, "fp-b", resume=True)
    assert "\n" not in str(exc.value)
    path.write_text("not json\n")
    with pytest.raises(ResumeError, match="not a heliturn results file"):
        ResultsStore(path, "fp-a", resume=True)


def test_a_fresh_suite_moves_the_earlier_results_aside(tmp_path):
    path = tmp_path / RESULTS_FILE
    st = ResultsStore(path, "fp")
    st.append("k0", 0, _outcome("a#0"), 0)
    st.close()
    ResultsStore(path, "fp", note=lambda m: None).close()
    prev = tmp_path / "results.prev.jsonl"
    assert [r["key"] for r in read_results(prev)] == ["k0"] and list(read_results(path)) == []


def test_passing_runs_keep_profiles_only_for_the_first_samples(tmp_path):
    from harness.ci.results import PROFILE_SAMPLES_PER_SCENARIO as K

    st = ResultsStore(tmp_path / RESULTS_FILE, "fp")
    st.append("a", 0, _outcome("a#0"), 0)
    st.append("b", 1, _outcome(f"a#{K}"), K)
    st.append("c", 2, _outcome(f"a#{K + 1}", passed=False), K + 1)
    kept = [bool(o.profiles) for o in st.outcomes()]
    assert kept == [True, False, True]


def test_samples_are_lazy_and_sample_k_does_not_depend_on_the_count():
    sc = regress.with_monte_carlo(load_scenario(DISPERSED), 10_000)
    samples = sc.samples()
    assert len(samples) == 10_000 and not isinstance(samples, list)
    assert samples[9_999].to_dict() == regress.with_monte_carlo(sc, 10_000).sample(9_999).to_dict()
    assert samples[3].to_dict() == regress.with_monte_carlo(sc, 4).sample(3).to_dict()
    assert [s.name for s in samples[:2]] == [f"{sc.name}#0", f"{sc.name}#1"]


def _fake_run_jobs(log: list, stop_after: int | None = None):
    """A stand-in for the executor: takes jobs one at a time from the iterable, 'flies' each instantly."""

    def run_jobs(fn, jobs, *, on_result, total, collect, **kw):
        assert collect is False and "progress" not in kw  # the suite draws its own progress, not the executor
        assert not hasattr(jobs, "__len__")  # a generator, not a list of every job
        log.append(("total", total))
        for i, job in enumerate(jobs):
            log.append(("job", job.sample.name))
            on_result(i, Outcome(name=job.sample.name, scenario=str(job.scenario.path), seed=job.sample.seed,
                                 passed=True, status="completed", metrics={"m": float(job.sample.seed % 97)}))
            if stop_after is not None and i + 1 == stop_after:
                from harness.ci.executor import JobsInterrupted

                raise JobsInterrupted([], i + 1, total)
        return []

    return run_jobs


def test_run_suite_streams_resumes_and_gives_the_uninterrupted_result(tmp_path, monkeypatch):
    sc = [regress.with_monte_carlo(load_scenario(DISPERSED), 7)]
    log: list = []
    monkeypatch.setattr(regress, "run_jobs", _fake_run_jobs(log))
    full = summary_dict(regress.run_suite(sc, record_dir=str(tmp_path / "a"), progress=False))
    assert full["total"] == 7 and log[0] == ("total", 7)

    log.clear()
    monkeypatch.setattr(regress, "run_jobs", _fake_run_jobs(log, stop_after=3))
    with pytest.raises(regress.SuiteInterrupted) as exc:
        regress.run_suite(sc, record_dir=str(tmp_path / "b"), progress=False)
    assert len(exc.value.outcomes) == 3 and exc.value.total == 7
    log.clear()
    monkeypatch.setattr(regress, "run_jobs", _fake_run_jobs(log))
    resumed = regress.run_suite(sc, record_dir=str(tmp_path / "b"), progress=False, resume=True)
    assert log[0] == ("total", 4) and [n for kind, n in log[1:]] == [f"{sc[0].name}#{i}" for i in range(3, 7)]
    assert summary_dict(resumed) == full
    # resuming with other inputs (here: another Monte Carlo count) is refused
    with pytest.raises(ValueError, match="another suite"):
        regress.run_suite([regress.with_monte_carlo(sc[0], 8)], record_dir=str(tmp_path / "b"), progress=False,
                          resume=True)


def test_run_suite_without_a_record_folder_removes_its_temporary_file(monkeypatch):
    sc = [regress.with_monte_carlo(load_scenario(DISPERSED), 2)]
    monkeypatch.setattr(regress, "run_jobs", _fake_run_jobs([]))
    outs = regress.run_suite(sc, progress=False)
    path = Path(outs.path)
    assert path.exists() and len(outs) == 2
    outs.close()
    assert not path.exists()


def test_first_job_is_made_before_the_rest(monkeypatch, tmp_path):
    """Nothing proportional to the run count is built before the first run: 10,000 samples, one drawn."""
    sc = regress.with_monte_carlo(load_scenario(DISPERSED), 10_000)
    drawn = []
    real = type(sc).sample

    def counting(self, i):
        drawn.append(i)
        return real(self, i)

    monkeypatch.setattr(type(sc), "sample", counting)

    def run_jobs(fn, jobs, *, on_result, total, **kw):
        assert total == 10_000
        first = next(iter(jobs))
        assert drawn == [0] and first.sample.index == 0
        raise KeyboardInterrupt

    monkeypatch.setattr(regress, "run_jobs", run_jobs)
    with pytest.raises(KeyboardInterrupt):
        regress.run_suite([sc], record_dir=str(tmp_path / "r"), progress=False)


def test_progress_off_a_tty_prints_plain_lines_with_failures_and_eta():
    buf = io.StringIO()
    p = Progress(4, "validation runs", stream=buf, interval_s=0.0)
    assert not p.tty
    p.advance()
    p.advance(failed=True)
    p.close()
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("heliturn: validation runs 1/4 done, 0 failed")
    assert lines[1].startswith("heliturn: validation runs 2/4 done, 1 failed") and "ETA" in lines[1]
    assert lines[-1].startswith("heliturn: validation runs 2/4 done, 1 failed")  # the last line at the end
    assert len(lines) == 2  # ... said once: the last run's own line is not repeated by close()
    quiet = io.StringIO()
    p = Progress(4, "x", stream=quiet, interval_s=3600.0)
    p.advance()
    assert quiet.getvalue() == ""  # no line per run between the intervals
    p.close()
    assert "1/4 done" in quiet.getvalue()


def test_progress_eta_counts_only_the_runs_flown_here():
    p = Progress(10, "x", done=6, enabled=False)
    assert p.eta_s() is None  # resumed runs say nothing about this process's rate
    p.advance()
    assert p.eta_s() is not None and p.eta_s() > 0


def test_streamed_json_is_the_summary_dict(tmp_path):
    from harness.ci.reporting import write_summary_json

    st = ResultsStore(tmp_path / RESULTS_FILE, "fp")
    for i in range(3):
        st.append(f"k{i}", i, _outcome(f"a#{i}", passed=i != 1, x=float(i), loop_wall_s=0.5), i)
    outs = st.outcomes()
    path = write_summary_json(outs, tmp_path / "s.json", {"incomplete": True})
    assert json.loads(path.read_text()) == summary_dict(outs) | {"incomplete": True}
    empty = write_summary_json([], tmp_path / "e.json")
    assert json.loads(empty.read_text()) == summary_dict([])


def test_validate_json_streamed_is_to_dict(tmp_path):
    from tests.test_validation_report import _result, _run

    res = _result(tmp_path, [_run("val_a#0", 11, 1.7), _run("val_b#0", 33, 6.004, passed=False)], "NO-GO", 1)
    path = res.write_json(tmp_path / "v.json", {"wall_s": 1.5})
    assert json.loads(path.read_text()) == json.loads(json.dumps(res.to_dict() | {"wall_s": 1.5}, default=str))


@pytest.mark.parametrize("argv, msg", [
    (["--scenario", str(DISPERSED), "--wind-kt", "3"], "--wind-kt does not combine with it"),
    (["--scenario", str(DISPERSED), "--airspeed-kt", "70"], "--airspeed-kt does not combine with it"),
    (["--sample", "3", "--heading-change-deg", "90", "--airspeed-kt", "70"], "go with --scenario"),
    ([], "give --heading-change-deg and --airspeed-kt, or --scenario FILE"),
    (["--scenario", str(DISPERSED), "--sample", "10000"], "--sample: expected a sample index"),
])
def test_fly_scenario_usage_errors_are_one_line(argv, msg, capsys):
    from tests.clihelp import run_cli

    rc, _, err = run_cli(["fly", *argv], capsys)
    assert rc == 2 and msg in err and err.count("\n") == 1, err


@pytest.mark.parametrize("root", [None, 42])
def test_fly_scenario_sample_k_is_the_suites_sample_k(root, monkeypatch, capsys):
    """The job fly --scenario builds for sample K is the suite's (same seeds, dispersions, weights), with or
    without a root seed; flying it is the slow test in test_resume.py."""
    from tests.clihelp import run_cli

    flown = []

    def fake_run_job(job):
        flown.append(job.sample)
        return Outcome(name=job.sample.name, scenario=str(job.scenario.path), seed=job.sample.seed, passed=True,
                       status="completed")

    monkeypatch.setattr(regress, "run_job", fake_run_job)
    rc, out, err = run_cli(["fly", "--scenario", str(DISPERSED), "--sample", "5", "--json"]
                           + ([] if root is None else ["--seed", str(root)]), capsys)
    assert rc == 0, err
    suite = [regress.with_root_seed(load_scenario(DISPERSED), root)]
    seen = []
    monkeypatch.setattr(regress, "run_jobs", lambda fn, jobs, **kw: seen.extend(j.sample for j in jobs) or [])
    regress.run_suite(suite, progress=False)
    assert flown[0].to_dict() == seen[5].to_dict() and json.loads(out)["seed"] == seen[5].seed


def test_a_root_seed_gives_each_scenario_its_own_stream():
    a = load_scenario(DISPERSED)
    b = replace(a, name="other")
    assert regress.with_root_seed(a, None) is a
    sa, sb = regress.with_root_seed(a, 7).seed, regress.with_root_seed(b, 7).seed
    assert sa != sb and sa != a.seed and regress.with_root_seed(a, 7).seed == sa
    assert regress.with_root_seed(a, 8).seed != sa

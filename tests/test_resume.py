"""Kill a real ``heliturn regress`` mid-suite (SIGTERM, SIGKILL), ``--resume`` it, and get the uninterrupted
run's JSON and JUnit; ``fly --scenario FILE --sample K`` re-flies one run of the suite with its metrics."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from harness.ci.results import RESULTS_FILE, read_results
from scenarios import shipped_dir

ROOT = Path(__file__).resolve().parents[1]
DISPERSED = str(shipped_dir() / "right90_70kt_dispersed.toml")  # 8 Monte Carlo samples
RUNS = 8


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT), RERUN_ANALYTICS="0", CI="true", MPLBACKEND="Agg")


def _regress(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "harness.cli", "regress", DISPERSED, "--workers", "2",
            "--record-dir", str(out / "runs"), "--json", str(out / "s.json"), "--junit", str(out / "j.xml"), *extra]


def _junit_canonical(path: Path, record_dir: Path) -> str:
    """The JUnit file without what differs between any two runs: times, timestamp, host, the record folder,
    the wall-clock metrics in each case's system-out."""
    import re

    root = ET.parse(path).getroot()
    for el in root.iter():
        for attr in ("time", "timestamp", "hostname"):
            el.attrib.pop(attr, None)
        if el.text:
            el.text = re.sub(r"(?m)^(\w*wall_s|real_time_factor) = .*$", r"\1 = (wall clock)",
                             el.text.replace(str(record_dir), "RECORD_DIR"))
    return ET.tostring(root, encoding="unicode")


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("full")
    p = subprocess.run(_regress(out), env=_env(), capture_output=True, text=True, timeout=600)
    assert p.returncode in (0, 1), p.stderr[-2000:]
    # stderr is a pipe here, not a terminal: plain progress lines, the last one at the end
    assert f"heliturn: scenarios {RUNS}/{RUNS} done" in p.stderr, p.stderr[-2000:]
    return out


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=lambda s: signal.Signals(s).name)
def test_killed_suite_resumes_to_the_uninterrupted_result(sig, tmp_path, uninterrupted):
    results = tmp_path / "runs" / RESULTS_FILE
    proc = subprocess.Popen(_regress(tmp_path, "--quiet"), env=_env(), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 300
        while _lines(results) < 1 + 3 and proc.poll() is None and time.monotonic() < t_end:
            time.sleep(0.05)  # until 3 runs are in the file: mid-suite
        assert proc.poll() is None, "the suite ended before it could be interrupted"
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == (130 if sig == signal.SIGTERM else -signal.SIGKILL), err
    done_before = len(list(read_results(results)))
    assert 3 <= done_before < RUNS
    p = subprocess.run(_regress(tmp_path, "--resume"), env=_env(), capture_output=True, text=True, timeout=600)
    full = json.loads((uninterrupted / "s.json").read_text())
    assert p.returncode == (1 if full["failed"] else 0), p.stderr[-2000:]
    assert f"({done_before} already done, resumed)" in p.stderr
    assert json.loads((tmp_path / "s.json").read_text()) == full
    assert _junit_canonical(tmp_path / "j.xml", tmp_path / "runs") == \
        _junit_canonical(uninterrupted / "j.xml", uninterrupted / "runs")
    keys = [r["key"] for r in read_results(results)]
    assert len(keys) == len(set(keys)) == RUNS  # every run once: none lost, none flown twice into the file


@pytest.mark.slow
def test_resume_with_other_inputs_is_refused_in_one_line(tmp_path, uninterrupted):
    p = subprocess.run([sys.executable, "-m", "harness.cli", "regress", str(shipped_dir() / "right90_70kt_calm.toml"),
                        "--record-dir", str(uninterrupted / "runs"), "--resume", "--quiet"],
                       env=_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "another suite" in p.stderr and p.stderr.count("\n") == 1, p.stderr


@pytest.mark.slow
@pytest.mark.parametrize("k", [5])
def test_one_sample_flown_alone_has_the_suites_metrics(k, uninterrupted):
    p = subprocess.run([sys.executable, "-m", "harness.cli", "fly", "--scenario", DISPERSED, "--sample", str(k),
                        "--json"], env=_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode in (0, 1), p.stderr
    alone = json.loads(p.stdout)
    [suite] = [r["outcome"] for r in read_results(uninterrupted / "runs" / RESULTS_FILE)
               if r["outcome"]["name"].endswith(f"#{k}")]

    def machine_free(m: dict) -> dict:
        return {key: v for key, v in m.items() if not (key.endswith("wall_s") or key == "real_time_factor")}

    assert alone["seed"] == suite["seed"] and alone["sample"] == k
    assert machine_free(alone["metrics"]) == machine_free(suite["metrics"])
    assert len(machine_free(alone["metrics"])) > 10
    assert [c["value"] for c in alone["checks"]] == [c["value"] for c in suite["checks"]]


@pytest.mark.slow
def test_interrupted_validate_resumes_to_the_same_verdict_and_json(tmp_path):
    from planner import TurnPlanner, TurnRequest, Weights, load_envelope
    from tuning.demos import generate_self_set

    demos = generate_self_set([Weights.from_log10_ratio(r) for r in (0.8, 1.0, 1.2)], TurnRequest(70, 90),
                              TurnPlanner(load_envelope("ah1s"), 60), name="resume").save(tmp_path / "d.json")
    w = tmp_path / "w.toml"
    w.write_text('[weights]\nwt = 10.0\nws = 1.0\n\n[provenance]\naircraft = "ah1s"\n')
    suite = [str(shipped_dir() / "validation" / n) for n in ("val_right90_70kt_calm.toml", "val_left90_70kt_calm.toml")]

    def argv(report: Path) -> list[str]:
        return [sys.executable, "-m", "harness.cli", "validate", str(w), "--demos", str(demos), "--suite", *suite,
                "--monte-carlo", "3", "--workers", "2", "--report", str(report), "--json", str(report) + ".json"]

    full = subprocess.run(argv(tmp_path / "full"), env=_env(), capture_output=True, text=True, timeout=600)
    assert full.returncode in (0, 1), full.stderr[-2000:]
    results = tmp_path / "part" / "runs" / RESULTS_FILE
    proc = subprocess.Popen(argv(tmp_path / "part"), env=_env(), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 300
        while _lines(results) < 1 + 2 and proc.poll() is None and time.monotonic() < t_end:
            time.sleep(0.05)
        assert proc.poll() is None, "validate ended before it could be interrupted"
        os.kill(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, err
    assert json.loads((tmp_path / "part" / "incomplete.json").read_text())["incomplete"] is True
    again = subprocess.run(argv(tmp_path / "part") + ["--resume"], env=_env(), capture_output=True, text=True,
                           timeout=600)
    assert again.returncode == full.returncode, again.stderr[-2000:]

    def comparable(path: Path, report: Path) -> dict:
        doc = json.loads(path.read_text().replace(str(report), "REPORT"))
        doc.pop("wall_s")
        for run in doc["runs"]:
            run["metrics"] = {k: v for k, v in run["metrics"].items()
                              if not (k.endswith("wall_s") or k == "real_time_factor")}
        return doc

    assert comparable(Path(str(tmp_path / "part") + ".json"), tmp_path / "part") == \
        comparable(Path(str(tmp_path / "full") + ".json"), tmp_path / "full")
    assert (tmp_path / "part" / "report.md").exists()

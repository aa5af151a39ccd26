"""The multi-node recipe of the README: two Ray nodes started on this machine, runs sent with --ray-address.

A head (``ray start --head``) and a second node (``ray start --address=127.0.0.1:PORT``), one CPU each,
so that the two actors of a 2-worker run land one on each node. The same suite through the local pool,
through ``run_jobs(..., executor="ray", ray_address=...)`` and through ``heliturn regress --executor ray
--ray-address ...`` gives identical results. Both nodes are stopped at the end, also on failure, and no
process of theirs is left: they run with ``--block`` in sessions of their own and are ended by process
group and by their temp dir, never with ``ray stop`` (which stops every Ray instance of the user on the
machine, other people's test clusters included).

Ray 2.61 on Linux takes a node's address to be the machine's own (192.0.2.2 here), not 127.0.0.1, for
every node of a multi-node cluster (its loopback mode refuses a second node): the addresses given are
127.0.0.1 and the traffic stays on this machine, but the nodes listen on the machine's address too.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import pytest

from tests.test_ray_signals import ROOT, alive, descendants, names

pytestmark = pytest.mark.slow

SCENARIO = "right90_70kt_calm"
RUNS = 4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), RERUN_ANALYTICS="0", MPLBACKEND="Agg", CI="1",
               RAY_USAGE_STATS_ENABLED="0")
    for var in ("RAY_ADDRESS", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"):  # Ray's own defaults for a cluster
        env.pop(var, None)
    return env


def _ray(*args: str) -> list[str]:
    return [sys.executable, "-m", "ray.scripts.scripts", *args]  # the `ray` command of this interpreter


def _wait_started(proc: subprocess.Popen, log: Path, timeout_s: float = 120.0) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        text = log.read_text(errors="replace") if log.exists() else ""
        if "Ray runtime started" in text:
            return
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    pytest.fail(f"a Ray node did not start: {log.read_text(errors='replace')[-1500:] if log.exists() else ''}")


def _stop(nodes: list[subprocess.Popen], temp_dir: str) -> list[str]:
    """End the nodes' process groups (SIGTERM, then SIGKILL) and anything else running from their temp
    dir; the names of what had to be killed after 5 s of SIGTERM, and of what survived even that."""
    procs = {p.pid: p for n in nodes for p in [psutil.Process(n.pid), *descendants(n.pid)] if n.poll() is None}
    for n in nodes:
        try:
            os.killpg(n.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    t_end = time.monotonic() + 5.0
    while alive(list(procs.values())) and time.monotonic() < t_end:
        time.sleep(0.1)
    for n in nodes:
        try:
            os.killpg(n.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        n.wait(timeout=10)
    for p in psutil.process_iter(["cmdline"]):  # a worker that left the process group
        try:
            if any(temp_dir in a for a in p.info["cmdline"] or []):
                procs.setdefault(p.pid, p)
                p.kill()
        except psutil.Error:
            pass
    time.sleep(0.5)
    return names(alive(list(procs.values())))


@pytest.fixture
def two_nodes():
    pytest.importorskip("ray")
    temp_dir = tempfile.mkdtemp(prefix="hr", dir="/tmp")  # short: Ray's unix sockets live under it
    port = _free_port()
    nodes: list[subprocess.Popen] = []
    try:
        common = ["--block", "--num-cpus=1", "--disable-usage-stats", f"--temp-dir={temp_dir}"]
        for name, args in (("head", ["--head", f"--port={port}", "--include-dashboard=false"]),
                           ("node", [f"--address=127.0.0.1:{port}"])):
            log = Path(temp_dir) / f"{name}.log"
            with open(log, "w") as out:
                nodes.append(subprocess.Popen(_ray("start", *args, *common), env=_env(), cwd=temp_dir,
                                              start_new_session=True, stdout=out, stderr=subprocess.STDOUT))
            _wait_started(nodes[-1], log)
        seen = {p.pid: p for n in nodes for p in descendants(n.pid)}
        assert names(list(seen.values())).count("raylet") == 2  # two nodes, each with its raylet
        yield f"127.0.0.1:{port}", temp_dir
    finally:
        left = _stop(nodes, temp_dir)
        shutil.rmtree(temp_dir, ignore_errors=True)
    assert not left, f"Ray processes of the test cluster left running: {left}"


_DRIVER = r"""
import json, sys
from harness.ci import reporting
from harness.ci.executor import run_jobs
from harness.ci.regress import Job, load_scenarios, run_job, with_monte_carlo
from harness.ci.warm import warm_up
from scenarios import shipped_dir
import ray

ray.init(address=sys.argv[3], log_to_driver=False, logging_level="WARNING")  # run_jobs uses it as it finds it
nodes = [n for n in ray.nodes() if n["Alive"]]
cpus = ray.cluster_resources().get("CPU")
sc = [s for s in load_scenarios([shipped_dir()]) if s.path.stem == sys.argv[1]][0]
jobs = [Job(sc, smp, None, False) for smp in with_monte_carlo(sc, int(sys.argv[2])).samples()]
out = run_jobs(run_job, jobs, executor="ray", workers=2, ray_address=sys.argv[3], warm_up=warm_up)
print(json.dumps({"summary": reporting.summary_dict(out), "nodes": len(nodes), "cpus": cpus}))
"""


def test_two_node_cluster_gives_the_local_pools_results(two_nodes, tmp_path):
    address, _ = two_nodes
    from harness.ci import reporting
    from harness.ci.executor import run_jobs
    from harness.ci.regress import Job, load_scenarios, run_job, with_monte_carlo
    from scenarios import shipped_dir

    (sc,) = [s for s in load_scenarios([shipped_dir()]) if s.path.stem == SCENARIO]
    jobs = [Job(sc, smp, None, False) for smp in with_monte_carlo(sc, RUNS).samples()]
    local = reporting.summary_dict(run_jobs(run_job, jobs, workers=2))
    assert local["total"] == RUNS

    # a driver of its own: Ray keeps one cluster per process, and this one may have started its own before
    p = subprocess.run([sys.executable, "-c", _DRIVER, SCENARIO, str(RUNS), address], cwd=tmp_path, env=_env(),
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-1500:]
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert got["nodes"] == 2 and got["cpus"] == 2  # two 1-CPU nodes: the 2 actors (1 CPU each) ran one on each
    assert got["summary"] == local

    scenario_file = shipped_dir() / f"{SCENARIO}.toml"
    for executor in ("local", "ray"):
        cmd = [sys.executable, "-m", "harness.cli", "regress", str(scenario_file), "--workers", "2", "--quiet",
               "--json", str(tmp_path / f"{executor}.json"), "--executor", executor]
        if executor == "ray":
            cmd += ["--ray-address", address]
        c = subprocess.run(cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=600)
        assert c.returncode in (0, 1), c.stderr[-1500:]  # 1: a run failed its expectations, still a result
    assert json.loads((tmp_path / "ray.json").read_text()) == json.loads((tmp_path / "local.json").read_text())

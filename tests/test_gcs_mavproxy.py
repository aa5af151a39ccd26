"""A real ground station (MAVProxy, headless) watches a run: it receives the telemetry stream, and what it
sends back on connecting (COMMAND_LONG, FILE_TRANSFER_PROTOCOL) does not disturb the run."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness.sim.flight import FlightConfig, run_flight
from harness.sim.types import ExitStatus

pytestmark = pytest.mark.slow


def _mavproxy() -> str | None:
    here = Path(sys.executable).with_name("mavproxy.py")
    return str(here) if here.exists() else shutil.which("mavproxy.py")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavproxy_watches_a_run(tmp_path):
    exe = _mavproxy()
    if exe is None:
        pytest.skip("MAVProxy is not installed (pip install 'heliturn[gcs]')")
    port = _free_udp_port()
    log = tmp_path / "gcs.tlog"
    proc = subprocess.Popen([sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", "--daemon", "--non-interactive",
                             f"--logfile={log}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            cwd=tmp_path)
    try:
        time.sleep(3.0)  # MAVProxy binds its port
        # paced, as a person watching in a ground station flies it (`--realtime`): MAVProxy answers at its own 1 Hz,
        # and an unpaced run (~0.2 s of wall time) can end before its first heartbeat
        res = run_flight(FlightConfig(heading_change_deg=45.0, gcs_url=f"udpout:127.0.0.1:{port}", realtime_factor=10.0))
        time.sleep(1.0)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert res.status == ExitStatus.COMPLETED, res.message
    assert res.metrics["bank_rms_err_deg"] <= 1.0
    from pymavlink import mavutil

    counts: dict[str, int] = {}
    mlog = mavutil.mavlink_connection(str(log))
    while (msg := mlog.recv_msg()) is not None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    assert counts.get("HEARTBEAT", 0) >= 10
    assert counts.get("ATTITUDE", 0) >= 100 and counts.get("GLOBAL_POSITION_INT", 0) >= 100
    assert counts.get("VFR_HUD", 0) >= 100
    # what MAVProxy sent on connecting reached heliturn and was answered or ignored; the run went on
    received = res.link_stats["gcs"]["recv_msgs_by_type"]
    assert received.get("HEARTBEAT", 0) >= 1
    assert received.get("COMMAND_LONG", 0) + received.get("FILE_TRANSFER_PROTOCOL", 0) >= 1, received

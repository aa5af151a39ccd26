"""The MAVLink link's share of a closed-loop run: bytecodes of one lockstep step, and the loop's CPU time over
MAVLink against direct calls, without and with a tlog.

    python benchmarks/link_cost.py [--runs 4] [--control-hz 50] [--out FILE]

* ``bytecodes per step``: the Python bytecodes one lockstep exchange runs (sim
  ``send_step``, FC ``recv_step`` and ``send_actuators``, sim ``wait_actuators``;
  signed, GPS and truth every 5th step as in the 50 Hz loop), counted with
  ``sys.settrace`` over 500 steps: a deterministic measure of the link's Python,
  independent of the host's load.
* ``CPU s``: the loop's thread CPU time (``time.thread_time``, the waits for a
  core left out) of default runs, the transports taking turns run by run
  (direct calls, MAVLink, MAVLink with a tlog); medians. ``MAVLink - direct`` is
  the link's cost, ``tlog - MAVLink`` the tlog's (HIL traffic and the
  ground-station set).
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np
from _common import table, write_result

from harness.sim import loop
from harness.sim.flight import FlightConfig, run_flight, warm_up
from harness.sim.mavlink_link import LinkConfig, make_link_pair
from harness.sim.types import ActuatorCommand, SensorFrame, TruthState


def bytecodes_per_step(steps: int = 500) -> tuple[float, dict[str, float]]:
    """Bytecodes a lockstep step runs, in all and per function (the largest)."""
    truth = TruthState(0.0, np.array([10.0, 20.0, -100.0]), np.array([30.0, 2.0, -1.0]), np.array([0.1, 0.05, 1.0]),
                       np.array([0.01, 0.02, 0.03]), np.array([0.1, 0.2, -9.8]), 36.0, 0.01, 300.0, 100.0, 37.6,
                       -122.3, 323.0)
    gps = SensorFrame(0.0, np.array([0.01, 0.02, 0.03]), np.array([0.1, 0.2, -9.8]), np.array([0.2, 0.0, 0.4]),
                      100.0, 35.5, np.array([10.0, 20.0, -100.0]), np.array([30.0, 2.0, -1.0]))
    imu = SensorFrame(0.0, gps.gyro_rps, gps.accel_mps2, gps.mag_b_gauss, 100.0, 35.5)
    cmd = ActuatorCommand(0.5, 0.1, -0.1, 0.0)
    counts: collections.Counter[str] = collections.Counter()

    def trace(frame, event, arg):
        frame.f_trace_opcodes = True
        if event == "opcode":
            counts[frame.f_code.co_qualname] += 1
        return trace

    sim, fc = make_link_pair(LinkConfig(signing_key=bytes(range(32)), truth_every_n_steps=5))
    with sim, fc:
        for k in range(5):  # first calls fill caches
            sim.send_step(k, k * 0.02, imu, truth)
            fc.send_actuators(*fc.recv_step()[:2], cmd)
            sim.wait_actuators(k)
        sys.settrace(trace)
        try:
            for k in range(5, 5 + steps):
                sim.send_step(k, k * 0.02, gps if k % 5 == 0 else imu, truth)
                i, t, _ = fc.recv_step()
                fc.send_actuators(i, t, cmd)
                sim.wait_actuators(k)
        finally:
            sys.settrace(None)
    counts.pop("bytecodes_per_step", None)
    total = sum(counts.values()) / steps
    return total, {name: n / steps for name, n in counts.most_common(8)}


def loop_cpu(runs: int, control_hz: float) -> dict[str, list[float]]:
    """Loop CPU time [s] of default runs per case, the cases taking turns."""
    saved = loop.time
    loop.time = types.SimpleNamespace(perf_counter=time.thread_time, monotonic=time.monotonic, sleep=time.sleep,
                                      time=time.time)
    out: dict[str, list[float]] = {"direct": [], "mavlink": [], "mavlink_tlog": []}
    try:
        with tempfile.TemporaryDirectory() as d:
            for i in range(runs):
                for case in out:
                    tlog = str(Path(d) / f"run{i}.tlog") if case == "mavlink_tlog" else None
                    cfg = FlightConfig(control_hz=control_hz, tlog_path=tlog)
                    r = run_flight(cfg, transport="direct" if case == "direct" else "mavlink")
                    assert r.ok, r.message
                    out[case].append(r.metrics["loop_wall_s"])
    finally:
        loop.time = saved
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=4, help="runs per case (default 4); medians are reported")
    ap.add_argument("--control-hz", type=float, default=50.0)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if args.runs < 1 or not args.control_hz > 0:
        print("link_cost: --runs must be >= 1 and --control-hz > 0", file=sys.stderr)
        return 2
    total, top = bytecodes_per_step()
    warm_up()
    cpu = loop_cpu(args.runs, args.control_hz)
    med = {k: statistics.median(v) for k, v in cpu.items()}
    steps = int(round(37.4 * args.control_hz)) + 1
    rows = [["bytecodes per lockstep step", f"{total:.0f}", ""]]
    rows += [[f"  of which {name}", f"{n:.0f}", ""] for name, n in top.items()]
    rows += [[f"loop CPU s, {k}", f"{v:.4f}", f"{min(cpu[k]):.4f}..{max(cpu[k]):.4f}"] for k, v in med.items()]
    link = med["mavlink"] - med["direct"]
    tlog = med["mavlink_tlog"] - med["mavlink"]
    rows += [["MAVLink - direct, CPU s (us per step)", f"{link:.4f} ({link / steps * 1e6:.1f})", ""],
             ["tlog - MAVLink, CPU s (us per step)", f"{tlog:.4f} ({tlog / steps * 1e6:.1f})", ""]]
    print(table(["what", "value", "range"], rows))
    write_result("link_cost", {"control_hz": args.control_hz, "runs": args.runs, "bytecodes_per_step": total,
                               "bytecodes_top": top, "loop_cpu_s": cpu, "loop_cpu_median_s": med,
                               "mavlink_minus_direct_cpu_s": link, "tlog_minus_mavlink_cpu_s": tlog}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

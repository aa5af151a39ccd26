"""Microbenchmark of one lockstep exchange over loopback UDP (sim send + FC receive + FC answer + sim receive).

    python benchmarks/mavlink_link.py [--steps 5000] [--out FILE]

Cases: signing off/on, with HIL_STATE_QUATERNION (truth) on every step, every
5th step (what the closed loop sends at 50 Hz: 10 Hz) or never; a GPS fix
every 5th step (10 Hz at 50 Hz). Best of 3 passes, microseconds per step.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from _common import table, write_result

from harness.sim.mavlink_link import LinkConfig, make_link_pair
from harness.sim.types import ActuatorCommand, SensorFrame, TruthState

CASES = (("unsigned, truth every step", False, 1), ("signed, truth every step", True, 1),
         ("unsigned, truth every 5th step (the loop's 10 Hz)", False, 5),
         ("signed, truth every 5th step", True, 5), ("unsigned, no truth", False, 0), ("signed, no truth", True, 0))


def bench(steps: int, signing: bool, truth_every_n_steps: int, repeats: int = 3) -> float:
    """Best-of-``repeats`` wall time per step [us]."""
    truth = TruthState(0.0, np.array([10.0, 20.0, -100.0]), np.array([30.0, 2.0, -1.0]), np.array([0.1, 0.05, 1.0]),
                       np.array([0.01, 0.02, 0.03]), np.array([0.1, 0.2, -9.8]), 36.0, 0.01, 300.0, 100.0, 37.6, -122.3, 323.0)
    gps = SensorFrame(0.0, np.array([0.01, 0.02, 0.03]), np.array([0.1, 0.2, -9.8]), np.array([0.2, 0.0, 0.4]), 100.0,
                      35.5, np.array([10.0, 20.0, -100.0]), np.array([30.0, 2.0, -1.0]))
    imu = SensorFrame(0.0, gps.gyro_rps, gps.accel_mps2, gps.mag_b_gauss, 100.0, 35.5)
    cmd = ActuatorCommand(0.5, 0.1, -0.1, 0.0)
    best = float("inf")
    for _ in range(repeats):
        config = LinkConfig(signing_key=bytes(range(32)) if signing else None, truth_every_n_steps=truth_every_n_steps)
        sim, fc = make_link_pair(config)
        with sim, fc:
            t0 = time.perf_counter()
            for k in range(steps):
                sim.send_step(k, k * 0.02, gps if k % 5 == 0 else imu, truth)
                i, t, _ = fc.recv_step()
                fc.send_actuators(i, t, cmd)
                sim.wait_actuators(k)
            best = min(best, (time.perf_counter() - t0) / steps * 1e6)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    res = [{"case": label, "signing": signing, "truth_every_n_steps": n, "us_per_step": bench(args.steps, signing, n)}
           for label, signing, n in CASES]
    print(table(["case", "us per step"], [[r["case"], r["us_per_step"]] for r in res]))
    write_result("mavlink_link", {"steps": args.steps, "results": res}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

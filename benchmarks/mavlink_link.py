"""Microbenchmark of the lockstep exchange (sim send + fc recv + fc send + sim recv) per control step.

Usage: python benchmarks/mavlink_link.py [--steps N] [--out FILE.json]
Writes {"case": {"us_per_step": ...}} for signing off/on, truth every step, GPS every 10th step.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from harness.mavlink_link import LinkConfig, make_link_pair
from harness.types import ActuatorCommand, SensorFrame, TruthState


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
                sim.send_step(k, k * 0.02, gps if k % 10 == 0 else imu, truth)
                i, t, _ = fc.recv_step()
                fc.send_actuators(i, t, cmd)
                sim.wait_actuators(k)
            best = min(best, (time.perf_counter() - t0) / steps * 1e6)
    return best


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    result = {
        "python": platform.python_version(),
        "steps": args.steps,
        "unsigned_truth_every_step": {"us_per_step": bench(args.steps, False, 1)},
        "signed_truth_every_step": {"us_per_step": bench(args.steps, True, 1)},
        "unsigned_no_truth": {"us_per_step": bench(args.steps, False, 0)},
        "signed_no_truth": {"us_per_step": bench(args.steps, True, 0)},
    }
    text = json.dumps(result, indent=2)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")
    print(text)
    return result


if __name__ == "__main__":
    main()

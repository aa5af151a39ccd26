"""Wall-clock limits that used to sit in the quick test subset, checked here where a loaded machine is expected.

    python benchmarks/timing_limits.py [--repeats 5] [--out FILE]

* watchdog: a sim end whose FC stops answering raises LinkTimeout within
  [watchdog_s, 2 x watchdog_s] (watchdog_s = 0.3 s; the test keeps the lower
  bound, the functional part). Exit status 1 if any repeat is outside.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import numpy as np
from _common import write_result

from harness.sim.mavlink_link import FcLink, LinkConfig, SimLink
from harness.sim.types import ActuatorCommand, LinkTimeout, SensorFrame

WATCHDOG_S = 0.3
LIMIT_S = 0.6


def watchdog_elapsed_s() -> float:
    config = LinkConfig(watchdog_s=WATCHDOG_S)
    fc = FcLink(config)
    sim = SimLink(config, fc.address)
    fc.connect_peer(sim.address)
    frame = SensorFrame(t_s=0.0, gyro_rps=np.zeros(3), accel_mps2=np.array([0.0, 0.0, -9.8]))

    def fc_node() -> None:
        i, t, _ = fc.recv_step()
        fc.send_actuators(i, t, ActuatorCommand(0.5, 0.0, 0.0, 0.0))

    th = threading.Thread(target=fc_node, daemon=True)
    th.start()
    with sim, fc:
        sim.send_step(0, 0.0, frame, None)
        sim.wait_actuators(0)
        th.join(1.0)
        sim.send_step(1, 0.02, frame, None)
        t0 = time.monotonic()
        try:
            sim.wait_actuators(1)
        except LinkTimeout:
            return time.monotonic() - t0
    raise RuntimeError("the watchdog did not fire")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    elapsed = [watchdog_elapsed_s() for _ in range(args.repeats)]
    ok = all(WATCHDOG_S - 0.01 <= e < LIMIT_S for e in elapsed)
    print(f"watchdog {WATCHDOG_S} s fired after {', '.join(f'{e:.3f}' for e in elapsed)} s "
          f"(limit < {LIMIT_S} s): {'ok' if ok else 'OVER'}")
    write_result("timing_limits", {"watchdog_s": WATCHDOG_S, "limit_s": LIMIT_S, "elapsed_s": elapsed, "ok": ok},
                 args.out)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

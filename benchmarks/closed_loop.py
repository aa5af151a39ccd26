"""Real-time factor of pure JSBSim, of the loop with direct calls, and of the loop over MAVLink/UDP with
the Kalman filter, at 50 and 100 Hz control (one 90 deg turn at 70 kt, ~37 s of sim time).

    python benchmarks/closed_loop.py [--repeats 3] [--out FILE]

Real-time factor = sim time / wall time of the loop (the offline reconstruction is timed apart).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from _common import table, write_result

from harness.jsbsim_vehicle import JsbsimVehicle
from harness.loop import FlightConfig, run_flight, sim_rate_for


def pure_jsbsim(control_hz: float, sim_s: float = 37.0) -> float:
    v = JsbsimVehicle.from_profile("ah1s", rate_hz=sim_rate_for(control_hz))
    v.reset(70.0, 1000.0, 0.0)
    fdm = v._require()
    n = int(sim_s * v.rate_hz)
    t0 = time.perf_counter()
    for _ in range(n):
        fdm.run()
    return sim_s / (time.perf_counter() - t0)


def loop_rtf(control_hz: float, transport: str) -> tuple[float, float, float]:
    r = run_flight(FlightConfig(heading_change_deg=90.0, control_hz=control_hz), transport=transport)
    assert r.ok, r.message
    return r.metrics["real_time_factor"], r.metrics["loop_wall_s"], r.metrics["reconstruct_wall_s"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    rows, res = [], []
    for hz in (50.0, 100.0):
        pj = statistics.median(pure_jsbsim(hz) for _ in range(args.repeats))
        rows.append([f"{hz:g}", f"pure JSBSim at {sim_rate_for(hz):g} Hz", pj, "", ""])
        res.append({"control_hz": hz, "case": "pure_jsbsim", "sim_rate_hz": sim_rate_for(hz), "rtf": pj})
        for transport, label in (("direct", "loop, direct calls, filter"), ("mavlink", "loop over MAVLink/UDP, filter")):
            runs = [loop_rtf(hz, transport) for _ in range(args.repeats)]
            rtf = statistics.median(r[0] for r in runs)
            rows.append([f"{hz:g}", label, rtf, statistics.median(r[1] for r in runs),
                         statistics.median(r[2] for r in runs)])
            res.append({"control_hz": hz, "case": transport, "rtf": rtf,
                        "loop_wall_s": statistics.median(r[1] for r in runs),
                        "reconstruct_wall_s": statistics.median(r[2] for r in runs)})
    print(table(["control Hz", "case", "real-time factor", "loop wall s", "reconstruct s"], rows))
    write_result("closed_loop", {"repeats": args.repeats, "results": res}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

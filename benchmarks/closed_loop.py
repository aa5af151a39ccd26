"""Real-time factor of pure JSBSim, of the loop with direct calls, and of the loop over MAVLink/UDP with
the Kalman filter (both nodes in one process, and the flight-control node in its own process), at 50 and
100 Hz control (one 90 deg turn at 70 kt, ~37 s of sim time).

    python benchmarks/closed_loop.py [--repeats 5] [--no-fc-process] [--clock wall|cpu] [--out FILE]

Real-time factor = sim time / wall time of the loop, from the end of the air
start to the last step (the offline reconstruction is timed apart, and
``reconstruct / loop`` is its wall time over the loop's, per run, median).

The host's speed drifts (a shared VM: CPU steal), so every loop run is paired
with pure-JSBSim runs measured just before and just after it (their geometric
mean), and the table also gives the
loop's cost in units of JSBSim alone (``x JSBSim``: pure-JSBSim RTF / loop
RTF, medians of the pairs). That figure does not depend on how fast the host
is at the moment: on a host where pure JSBSim runs at R x, expect the loop at
about R / (x JSBSim). With the FC node in its own process the two nodes run in
parallel on two cores (``fc_process``: each command takes effect one control
step late), so its figure needs a second free core.

``--clock cpu`` times the same spans (pure JSBSim, the loop, the
reconstruction) with this thread's CPU time (``time.thread_time``) instead of
the wall clock: on a host shared with other work it leaves out the time the
process waited for a core (the loop's and the evaluation's ``time`` module is
swapped for one whose ``perf_counter`` is ``thread_time``, in this process
only). It cannot time the FC-process case (the child's CPU is not this
thread's), which it skips.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

from _common import cpu_clock_for_the_loop, table, write_result

from harness.sim.jsbsim_vehicle import JsbsimVehicle
from harness.sim.flight import FlightConfig, run_flight, sim_rate_for, warm_up

SIM_S = 37.0
CASES = (("direct", "loop, direct calls, filter"), ("mavlink", "loop over MAVLink/UDP, filter"),
         ("mavlink_fc_process", "same, FC in its own process (1-step delay)"))


_clock = time.perf_counter


def pure_jsbsim(control_hz: float, sim_s: float = SIM_S) -> float:
    """RTF of JSBSim's own frames for ``sim_s`` of straight flight after the air start (no Python around it)."""
    v = JsbsimVehicle.from_profile("ah1s", rate_hz=sim_rate_for(control_hz))
    v.reset(70.0, 1000.0, 0.0)
    fdm = v._require()
    n = int(sim_s * v.rate_hz)
    t0 = _clock()
    for _ in range(n):
        fdm.run()
    return sim_s / (_clock() - t0)


def loop_run(control_hz: float, case: str) -> dict[str, float]:
    transport = "direct" if case == "direct" else "mavlink"
    cfg = FlightConfig(heading_change_deg=90.0, control_hz=control_hz, fc_process=case == "mavlink_fc_process")
    r = run_flight(cfg, transport=transport)
    assert r.ok, r.message
    return {k: r.metrics[k] for k in ("real_time_factor", "loop_wall_s", "reconstruct_wall_s", "airstart_wall_s")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="runs per case (default 5); medians are reported")
    ap.add_argument("--no-fc-process", action="store_true", help="skip the FC-in-its-own-process case")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall clock (default) or this thread's CPU time (see the module docstring)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        print("closed_loop: --repeats must be >= 1", file=sys.stderr)
        return 2
    skip_fc = args.no_fc_process or args.clock == "cpu"
    cases_run = tuple(c for c in CASES if not (skip_fc and c[0] == "mavlink_fc_process"))
    if args.clock == "cpu":
        global _clock
        _clock = cpu_clock_for_the_loop()
    warm_up()
    rows, res = [], []
    med = statistics.median
    for hz in (50.0, 100.0):
        runs: dict[str, list] = {case: [] for case, _ in cases_run}
        for _ in range(args.repeats):  # the cases take turns, so a slow spell of the host hits them alike
            for case, _ in cases_run:
                before = pure_jsbsim(hz)
                m = loop_run(hz, case)
                runs[case].append((math.sqrt(before * pure_jsbsim(hz)), m))  # the host's speed around the run
        cases = [(case, label, runs[case]) for case, label in cases_run]
        pure_all = [p for _, _, pairs in cases for p, _ in pairs]
        pj = med(pure_all)
        rows.append([f"{hz:g}", f"pure JSBSim at {sim_rate_for(hz):g} Hz", pj, f"{min(pure_all):.0f}..{max(pure_all):.0f}",
                     1.0, "", "", ""])
        res.append({"control_hz": hz, "case": "pure_jsbsim", "sim_rate_hz": sim_rate_for(hz), "rtf": pj,
                    "rtf_min": min(pure_all), "rtf_max": max(pure_all)})
        for transport, label, pairs in cases:
            rtfs = [m["real_time_factor"] for _, m in pairs]
            cost = med(p / m["real_time_factor"] for p, m in pairs)
            share = med(m["reconstruct_wall_s"] / m["loop_wall_s"] for _, m in pairs)
            rows.append([f"{hz:g}", label, med(rtfs), f"{min(rtfs):.0f}..{max(rtfs):.0f}", cost,
                         med(m["loop_wall_s"] for _, m in pairs), med(m["reconstruct_wall_s"] for _, m in pairs),
                         f"{100 * share:.0f} %"])
            res.append({"control_hz": hz, "case": transport, "rtf": med(rtfs), "rtf_min": min(rtfs), "rtf_max": max(rtfs),
                        "cost_x_jsbsim": cost, "paired_pure_jsbsim_rtf": [p for p, _ in pairs], "rtf_runs": rtfs,
                        "loop_wall_s": med(m["loop_wall_s"] for _, m in pairs),
                        "reconstruct_wall_s": med(m["reconstruct_wall_s"] for _, m in pairs),
                        "reconstruct_share_of_loop": share,
                        "airstart_wall_s": med(m["airstart_wall_s"] for _, m in pairs)})
    unit = "wall s" if args.clock == "wall" else "CPU s"
    print(table(["control Hz", "case", "real-time factor", "range", "x JSBSim", f"loop {unit}", f"reconstruct {unit}",
                 "reconstruct / loop"], rows))
    write_result("closed_loop" if args.clock == "wall" else "closed_loop_cpu",
                 {"repeats": args.repeats, "clock": args.clock, "sim_time_s": SIM_S, "results": res}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

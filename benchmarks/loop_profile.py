"""Where one default closed-loop run spends its time: perf_counter sections and a cProfile of the same run.

    python benchmarks/loop_profile.py [--control-hz 50] [--repeats 3] [--top 20] [--clock wall|cpu] [--out FILE]

One default run (``FlightConfig()``: a 90 deg turn at 70 kt, MAVLink link,
signed, the online filter) is flown once after ``warm_up()`` (imports, planner
build, a first JSBSim load), then ``--repeats`` times with timers around the parts the loop
calls, then once under cProfile. Sections are *exclusive*: a timer that runs
inside another (the filter's predict inside its update) is subtracted from
the outer one, so the rows add up to the wall time that the timers saw.
"loop, the rest" is the loop's own work (recording the series, the step's
bookkeeping): the loop's wall time minus every section inside it.

The timers cost something themselves (two perf_counter calls and a Python
frame, about 0.3-0.5 us per call here, ~25 000 calls a run): the sectioned
runs are a few per cent slower than unprofiled ones, which is why the table
also gives the unprofiled loop wall of the same process. JSBSim's frames are
timed through a thin proxy around ``FGFDMExec.run``.

``--clock cpu`` times the sections, the loop and the run with this thread's CPU time
(``time.thread_time``) instead of the wall clock, as ``closed_loop.py --clock cpu`` does (the loop's and
the evaluation's ``time`` module is swapped for one whose ``perf_counter`` is ``thread_time``): on a
shared host it leaves out the time the process waited for a core. A CPU-time read is a system call
(~0.3 us here, several times a vDSO wall-clock read), so the timers' own cost, which lands in the
enclosing rows, is larger than with the wall clock: compare CPU rows with CPU rows.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time
from collections import defaultdict

from _common import cpu_clock_for_the_loop, table, write_result

from harness.sim import estimator as est_mod
from harness.sim import evaluation as eval_mod
from harness.sim import jsbsim_vehicle as jv_mod
from harness.sim import loop as loop_mod
from harness.sim import mavlink_adapter as ad
from harness.sim import mavlink_link as link_mod
from harness.sim import sensors as sensors_mod
from harness.sim import smoother as smoother_mod
from harness.sim import control as control_mod
from harness.sim.flight import FlightConfig, run_flight, warm_up
from planner import nlp as planner_nlp


_clock = time.perf_counter  # or time.thread_time (--clock cpu)


class Sections:
    """Exclusive wall (or CPU) time per section, from nested timers."""

    def __init__(self) -> None:
        self.excl: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list] = []  # [name, child time]

    def wrap(self, name: str, fn):
        pc = _clock
        stack = self._stack
        excl, calls = self.excl, self.calls

        def timed(*args, **kwargs):
            if stack and stack[0][0].startswith("reconstruction") and not name.startswith("reconstruction"):
                return fn(*args, **kwargs)  # the offline passes run the same filter: charged to the reconstruction
            frame = [name, 0.0]
            stack.append(frame)
            t0 = pc()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = pc() - t0
                stack.pop()
                excl[name] += dt - frame[1]
                calls[name] += 1
                if stack:
                    stack[-1][1] += dt

        return timed


class _TimedFdm:
    """``FGFDMExec`` with a timed ``run``; everything else is passed through."""

    def __init__(self, fdm, run) -> None:
        self._fdm, self.run = fdm, run
        # what the adapter calls per step besides run, bound here: through __getattr__ each call would cost
        # ~0.7 us, charged to the adapter's row
        self.get_sim_time, self.get_property_manager = fdm.get_sim_time, fdm.get_property_manager

    def __getattr__(self, name):
        return getattr(self._fdm, name)

    def __setitem__(self, key, value):
        self._fdm[key] = value

    def __getitem__(self, key):
        return self._fdm[key]


# (section, owner object, attribute) in the order the table shows them
_TARGETS = (
    ("JSBSim frames (FGFDMExec.run)", None, None),
    ("vehicle adapter (commands, truth read, checks)", jv_mod.JsbsimVehicle, "step"),
    ("sensors (noise, schedules)", sensors_mod.SensorModel, "sample"),
    ("sensors (noise, schedules)", sensors_mod.SensorModel, "sample_wire"),  # the sim node's one path
    ("MAVLink fields from frames/truth", ad, "hil_sensor_fields"),
    ("MAVLink fields from frames/truth", ad, "hil_gps_fields"),
    ("MAVLink fields from frames/truth", ad, "hil_state_quaternion_fields"),
    ("MAVLink fields from frames/truth", ad, "actuator_fields"),
    ("MAVLink pack + sign", ad.FastCodec, "pack"),
    ("MAVLink unpack + verify", ad.FastCodec, "unpack"),
    ("MAVLink frame from fields", ad, "sensor_frame_from_fields"),
    ("MAVLink frame from fields", ad, "command_from_fields"),
    ("MAVLink transport (UDP, split, counters)", link_mod.SimLink, "send_step"),
    ("MAVLink transport (UDP, split, counters)", link_mod.SimLink, "wait_actuators"),
    ("MAVLink transport (UDP, split, counters)", link_mod.FcLink, "recv_step"),
    ("MAVLink transport (UDP, split, counters)", link_mod.FcLink, "send_actuators"),
    ("MAVLink transport (UDP, split, counters)", link_mod.FcLink, "send_command"),
    # the filter's strapdown, covariance predict and measurement update are one compiled kernel call per update
    ("estimator (one kernel: strapdown, predict, update)", est_mod.OnlineEstimator, "update"),
    ("estimator (one kernel: strapdown, predict, update)", est_mod.OnlineEstimator, "update_array"),
    ("control (TurnController.command)", control_mod.TurnController, "command"),
    # the FC node's one path: the command and the tick's records in one kernel
    ("control (TurnController.command)", control_mod.TurnController, "command_array"),
    ("control reference for the record", control_mod.TurnController, "reference_at"),
    ("FC node step (records, coasting)", loop_mod.FcNode, "step"),
    ("loop, the rest (series rows, bookkeeping)", None, None),
    ("reconstruction: filter pass, arrays", eval_mod, "reconstruct"),
    ("reconstruction: RTS smoother", smoother_mod, "smooth_channels"),
    ("planner (one cold solve per run)", planner_nlp.TurnPlanner, "plan"),
    ("set-up, air start, evaluation, the rest", None, None),
)


_LOOP_REST = "loop, the rest (series rows, bookkeeping)"
_IN_LOOP = set(n for n, _, _ in _TARGETS[: [n for n, _, _ in _TARGETS].index(_LOOP_REST)])  # timed inside the loop


def _install(sec: Sections) -> list[tuple]:
    """Wrap the targets; returns what to restore."""
    saved = []
    for name, owner, attr in _TARGETS:
        if owner is None:
            continue
        orig = owner.__dict__[attr] if isinstance(owner, type) else getattr(owner, attr)
        saved.append((owner, attr, orig))
        setattr(owner, attr, sec.wrap(name, orig))
    orig_require = jv_mod.JsbsimVehicle._require

    def require(self):
        fdm = orig_require(self)
        proxy = getattr(self, "_timed_fdm", None)
        if proxy is None or proxy._fdm is not fdm:
            inner = sec.wrap(_TARGETS[0][0], fdm.run)
            proxy = self._timed_fdm = _TimedFdm(fdm, inner)
        return proxy

    saved.append((jv_mod.JsbsimVehicle, "_require", orig_require))
    jv_mod.JsbsimVehicle._require = require
    return saved


def _restore(saved: list[tuple]) -> None:
    for owner, attr, orig in reversed(saved):
        setattr(owner, attr, orig)


def sectioned_run(cfg: FlightConfig) -> tuple[dict[str, float], dict[str, int], dict]:
    sec = Sections()
    saved = _install(sec)
    try:
        t0 = _clock()
        r = run_flight(cfg)
        total = _clock() - t0
    finally:
        _restore(saved)
    assert r.ok, r.message
    m = r.metrics
    excl = dict(sec.excl)
    in_loop = sum(v for k, v in excl.items() if k in _IN_LOOP)
    excl[_LOOP_REST] = m["loop_wall_s"] - in_loop
    excl["set-up, air start, evaluation, the rest"] = total - sum(excl.values())
    return excl, dict(sec.calls), {"loop_wall_s": m["loop_wall_s"], "reconstruct_wall_s": m["reconstruct_wall_s"],
                                    "airstart_wall_s": m["airstart_wall_s"], "run_flight_wall_s": total,
                                    "sim_time_s": m["sim_time_s"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--control-hz", type=float, default=50.0)
    ap.add_argument("--repeats", type=int, default=3, help="sectioned runs (medians are reported; default 3)")
    ap.add_argument("--top", type=int, default=20, help="cProfile rows by own time (default 20)")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall clock (default) or this thread's CPU time (see the module docstring)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if args.repeats < 1 or not args.control_hz > 0:
        print("loop_profile: --repeats must be >= 1 and --control-hz > 0", file=sys.stderr)
        return 2
    if args.clock == "cpu":
        global _clock
        _clock = cpu_clock_for_the_loop()
    cfg = FlightConfig(control_hz=args.control_hz)
    plain = []
    warm_up()
    run_flight(cfg)  # and a first run
    runs = []
    for _ in range(args.repeats):  # unprofiled and sectioned runs take turns
        r = run_flight(cfg)
        plain.append(r.metrics["loop_wall_s"])
        runs.append(sectioned_run(cfg))
    med = statistics.median
    names = list(dict.fromkeys(n for n, _, _ in _TARGETS))
    excl = {n: med(r[0].get(n, 0.0) for r in runs) for n in names}
    calls = {n: runs[0][1].get(n, 0) for n in names}
    info = {k: med(r[2][k] for r in runs) for k in runs[0][2]}
    sim_s = info["sim_time_s"]
    loop_wall = info["loop_wall_s"]
    steps = int(round(sim_s * args.control_hz)) + 1
    rows = []
    for n in names:
        rows.append([n, calls[n] or "", excl[n] * 1e3, excl[n] / steps * 1e6, f"{100 * excl[n] / loop_wall:.1f} %"])
    loop_sum = sum(excl[n] for n in names if n in _IN_LOOP or n == _LOOP_REST)
    rec = excl["reconstruction: filter pass, arrays"] + excl["reconstruction: RTS smoother"]
    rows.append(["loop (sum of its rows)", "", loop_sum * 1e3, loop_sum / steps * 1e6, "100.0 %"])
    rows.append(["reconstruction (sum)", "", rec * 1e3, rec / steps * 1e6, f"{100 * rec / loop_wall:.1f} %"])
    what = "wall" if args.clock == "wall" else "CPU"
    print(f"one default run at {args.control_hz:g} Hz ({sim_s:.1f} s sim, {steps} steps), medians of {args.repeats}, "
          f"{what} time; loop {what} without timers {med(plain) * 1e3:.0f} ms, with {loop_wall * 1e3:.0f} ms")
    print(table(["section", "calls", "ms per run", "us per step", "of the loop"], rows))
    prof = cProfile.Profile()
    prof.enable()
    run_flight(cfg)
    prof.disable()
    st = pstats.Stats(prof)
    top = sorted(st.stats.items(), key=lambda kv: kv[1][2], reverse=True)[: args.top]
    prow = [[f"{fn[0].split('/site-packages/')[-1].split('/wt-speed/')[-1]}:{fn[1]}({fn[2]})", v[1], v[2] * 1e3, v[3] * 1e3]
            for fn, v in top]
    print(f"\ncProfile of one run (own time; the profiler itself slows Python calls ~2-3x):")
    print(table(["function", "calls", "own ms", "cumulative ms"], prow))
    write_result("loop_profile" if args.clock == "wall" else "loop_profile_cpu", {
        "control_hz": args.control_hz, "repeats": args.repeats, "clock": args.clock, "steps": steps, **info,
        "loop_wall_unprofiled_s": plain, "sections": [{"section": n, "calls": calls[n], "s_per_run": excl[n]}
                                                       for n in names],
        "cprofile_top": [{"function": r[0], "calls": r[1], "own_ms": r[2], "cumulative_ms": r[3]} for r in prow],
    }, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

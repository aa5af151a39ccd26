"""Per-step cost of the vehicle engineer's parts of the loop, replayed from one default run, optionally
against a baseline checkout (A/B, interleaved, in one process).

    python benchmarks/vehicle_parts.py [--repeats 15] [--baseline DIR] [--out FILE]

One default run (``FlightConfig()``: a 90 deg turn at 70 kt, 50 Hz, direct
link) is flown once and its inputs are captured: the truth the sensors
sampled, the estimates the controller was given (and the controller as it
was before its first command) and the commands the vehicle flew. Each part is
then replayed on them, alone:

* ``sensors``: ``SensorModel.sample`` over the truths (a fresh model, the run's seed);
* ``control``: ``TurnController.command`` over the estimates (a controller made afresh, in each tree, from the
  arguments the run's controller was made with);
* ``vehicle adapter``: ``JsbsimVehicle.step`` over the commands with JSBSim's frames left out: after the
  air start the vehicle's ``FGFDMExec`` is behind a proxy whose ``run`` does nothing, so what is timed
  is the adapter (commands, substeps, truth read, checks) on a real property tree (the state stands
  still, so A and B are compared on the truth they read, not on flying: benchmarks/fingerprint_runs.py
  does that).

Times are this thread's CPU time (``time.thread_time``), the median over
``--repeats`` passes, each started after a ``gc.collect()`` with the collector off; with ``--baseline DIR`` (a checkout of another commit,
e.g. ``git archive BASE | tar -x -C DIR``) the same parts of that tree's
``harness/sim`` modules are loaded beside this tree's and the passes take turns
(A, B, B, A, ...), so a slow spell of a shared host hits both alike; the
``B / A`` column is the median of the per-pass ratios. The first pass also checks
that A and B give identical outputs (frames, commands and diagnostics, truths), bit for bit;
the exit code is 1 if one did not.
"""

from __future__ import annotations

import argparse
import copy
import gc
import importlib.util
import math
import statistics
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any, Callable

import numpy as np
from _common import table, write_result

from harness.sim import control as control_b
from harness.sim import estimator as estimator_b
from harness.sim import jsbsim_vehicle as vehicle_b
from harness.sim import loop as loop_b
from harness.sim import sensors as sensors_b
from harness.sim.flight import FlightConfig, run_flight, scaled_sensor_config, sim_rate_for, warm_up

_clock = time.thread_time


def _load(tree: Path, name: str) -> ModuleType:
    """``harness/sim/<name>.py`` of another checkout, as a module of this package (its relative imports
    resolve to this tree's other modules)."""
    path = tree / "harness" / "sim" / f"{name}.py"
    if not path.is_file():
        raise SystemExit(f"vehicle_parts: --baseline {tree}: no {path.relative_to(tree)} there")
    spec = importlib.util.spec_from_file_location(f"harness.sim._baseline_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def capture(cfg: FlightConfig) -> dict[str, Any]:
    """Fly ``cfg`` on the direct link; return what each part was given and what the loop recorded."""
    cap: dict[str, Any] = {"truth": [], "est": [], "cmd": [], "controller": None, "frames": [], "updates": [],
                           "refs": []}
    sample, command, step = sensors_b.SensorModel.sample, control_b.TurnController.command, vehicle_b.JsbsimVehicle.step
    init = control_b.TurnController.__init__

    def cap_init(self, *args, **kwargs):
        cap["controller_args"] = copy.deepcopy((args, kwargs))
        init(self, *args, **kwargs)

    def cap_sample(self, truth):
        cap["truth"].append(truth)
        frame = sample(self, truth)
        cap["frames"].append(frame)
        return frame

    def cap_command(self, est):
        if cap["controller"] is None:
            cap["controller"] = cap["controller_args"]
        cap["est"].append(est)
        return command(self, est)

    update, reference_at = estimator_b.OnlineEstimator.update, control_b.TurnController.reference_at

    def cap_update(self, frame):
        est = update(self, frame)
        cap["updates"].append(est)
        return est

    def cap_reference_at(self, t_s, engaged):
        ref = reference_at(self, t_s, engaged)
        cap["refs"].append(ref)
        return ref

    def cap_step(self, cmd, dt_s):
        cap["cmd"].append(cmd)
        return step(self, cmd, dt_s)

    sensors_b.SensorModel.sample, control_b.TurnController.command = cap_sample, cap_command
    vehicle_b.JsbsimVehicle.step = cap_step
    control_b.TurnController.__init__ = cap_init
    estimator_b.OnlineEstimator.update, control_b.TurnController.reference_at = cap_update, cap_reference_at
    try:
        r = run_flight(cfg, transport="direct")
    finally:
        sensors_b.SensorModel.sample, control_b.TurnController.command, vehicle_b.JsbsimVehicle.step = \
            sample, command, step
        estimator_b.OnlineEstimator.update, control_b.TurnController.reference_at = update, reference_at
        control_b.TurnController.__init__ = init
    cap["engage_s"], cap["duration_s"], cap["trim_bank_rad"] = cfg.engage_s, r.metrics["sim_time_s"], 0.0
    assert r.ok, r.message
    return cap


# ----------------------------------------------------------------------------- the parts, replayed
def sensors_pass(mod: ModuleType, cfg: FlightConfig, truths: list) -> tuple[float, list]:
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed).spawn(2)[0])  # the run's sensor stream
    model = mod.SensorModel(scaled_sensor_config(cfg.aircraft, cfg.sensor_overrides, cfg.sensor_noise_scale),
                            rng, cfg.control_hz)
    f = model.sample
    t0 = _clock()
    out = [f(tr) for tr in truths]
    return (_clock() - t0) / len(truths), out


def control_pass(mod: ModuleType, captured: Any, ests: list) -> tuple[float, list]:
    args, kwargs = copy.deepcopy(captured)
    ctl = mod.TurnController(*args, **kwargs)
    f = ctl.command

    def step(e: Any) -> tuple[Any, Any]:
        return f(e), ctl.diagnostics

    out = [step(e) for e in ests]  # commands and diagnostics, compared (not timed); then a fresh controller, timed
    ctl = mod.TurnController(*args, **kwargs)
    f = ctl.command
    t0 = _clock()
    cmds = [f(e) for e in ests]
    t = (_clock() - t0) / len(ests)
    return t, [cmds, out]


class _FramelessFdm:
    """An ``FGFDMExec`` whose ``run`` does nothing (its property tree, sim time and the rest pass through)."""

    def __init__(self, fdm: Any) -> None:
        self._fdm = fdm
        # what the adapter calls per step, bound here (through __getattr__ each call would cost ~0.7 us)
        self.get_sim_time, self.get_property_manager = fdm.get_sim_time, fdm.get_property_manager

    @staticmethod
    def run() -> bool:
        return True

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fdm, name)

    def __getitem__(self, key: str) -> float:
        return self._fdm[key]

    def __setitem__(self, key: str, value: float) -> None:
        self._fdm[key] = value


def vehicle_pass(mod: ModuleType, cfg: FlightConfig, cmds: list) -> tuple[float, list]:
    v = mod.JsbsimVehicle.from_profile(cfg.aircraft, rate_hz=sim_rate_for(cfg.control_hz))
    v.reset(cfg.airspeed_kt, cfg.altitude_ft, cfg.heading_deg)
    v._fdm = _FramelessFdm(v._fdm)
    f, dt = v.step, 1.0 / cfg.control_hz
    t0 = _clock()
    out = [f(c, dt) for c in cmds]
    return (_clock() - t0) / len(cmds), out


class _Replay:
    """Stand-ins that hand back what the captured run's parts produced, in order (vehicle, sensors, estimator,
    controller): :func:`fly` around them costs its own bookkeeping plus these trivial calls (the same for A and B)."""

    def __init__(self, cap: dict[str, Any]) -> None:
        self.cap = cap
        self.trim_bank_rad, self.trim_ay_mps2, self.turn_start_s = 0.0, 0.0, math.nan
        self._truth, self._frame, self._est = iter(cap["truth"]), iter(cap["frames"]), iter(cap["updates"])
        self._cmd, self._ref = iter(cap["cmd"]), iter(cap["refs"])

    # vehicle
    def reset(self, airspeed_kt: float, altitude_ft: float, heading_deg: float) -> Any:
        return next(self._truth)

    def step(self, cmd: Any, dt_s: float) -> Any:
        return next(self._truth)

    def trim_command(self) -> Any:
        return self.cap["cmd"][0]

    # sensors, estimator
    def sample(self, truth: Any) -> Any:
        return next(self._frame)

    def update(self, frame: Any) -> Any:
        return next(self._est)

    # controller
    def command(self, est: Any) -> Any:
        return next(self._cmd)

    def reference_at(self, t_s: float, engaged: bool) -> Any:
        return next(self._ref)

    @property
    def finished(self) -> bool:
        return False


def loop_pass(mod: ModuleType, cfg: FlightConfig, cap: dict[str, Any]) -> tuple[float, list]:
    parts = _Replay(cap)
    direct = mod.DirectLink()
    computer = mod.FlightComputer(parts, lambda truth0: parts, cap["engage_s"])
    t0 = _clock()
    flown = mod.fly(vehicle=parts, sensors=parts, link=mod.LinkPair(direct, direct), computer=computer,
                    air_start=mod.AirStart(cfg.airspeed_kt, cfg.altitude_ft, cfg.heading_deg),
                    control_hz=cfg.control_hz, duration_s=cap["duration_s"])
    t = _clock() - t0
    return t / len(cap["truth"]), [flown.truth, flown.estimate, flown.sensors]


def _same(a: Any, b: Any) -> bool:
    """Equal, bit for bit (NaN equal to NaN), through dataclasses, sequences and arrays."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))
    if hasattr(a, "__dataclass_fields__"):
        return type(a).__name__ == type(b).__name__ and all(
            _same(getattr(a, k), getattr(b, k)) for k in a.__dataclass_fields__)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="passes per part and tree (default 15); medians")
    ap.add_argument("--baseline", help="a checkout of another commit to compare with (A = it, B = this tree)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        print("vehicle_parts: --repeats must be >= 1", file=sys.stderr)
        return 2
    base = Path(args.baseline) if args.baseline else None
    if base is not None and not base.is_dir():
        print(f"vehicle_parts: --baseline {base}: not a folder", file=sys.stderr)
        return 2
    cfg = FlightConfig()
    warm_up()
    cap = capture(cfg)
    trees = {"B": {"sensors": sensors_b, "control": control_b, "vehicle": vehicle_b, "loop": loop_b}}
    if base is not None:
        trees["A"] = {n: _load(base, m) for n, m in (("sensors", "sensors"), ("control", "control"),
                                                     ("vehicle", "jsbsim_vehicle"), ("loop", "loop"))}
    parts: dict[str, Callable[[dict], tuple[float, list]]] = {
        "sensors (SensorModel.sample)": lambda t: sensors_pass(t["sensors"], cfg, cap["truth"]),
        "control (TurnController.command)": lambda t: control_pass(t["control"], cap["controller"], cap["est"]),
        "vehicle adapter (step without JSBSim frames)": lambda t: vehicle_pass(t["vehicle"], cfg, cap["cmd"]),
        "loop and FC node bookkeeping (fly on stand-ins)": lambda t: loop_pass(t["loop"], cfg, cap),
    }
    order = ["A", "B"] if base is not None else ["B"]
    times: dict[str, dict[str, list[float]]] = {p: {k: [] for k in order} for p in parts}
    identical: dict[str, bool] = {p: True for p in parts}
    for i in range(args.repeats):
        for name, run in parts.items():
            outs = {}
            for k in (order if i % 2 == 0 else order[::-1]):
                outs[k] = None
                gc.collect()  # each pass starts from the same heap, without a collection inside it
                gc.disable()
                try:
                    t, outs[k] = run(trees[k])
                finally:
                    gc.enable()
                times[name][k].append(t)
            if i == 0 and base is not None:
                identical[name] = _same(outs["A"], outs["B"])
    med = statistics.median
    rows, res = [], []
    for name in parts:
        b = med(times[name]["B"]) * 1e6
        if base is None:
            rows.append([name, b])
            res.append({"part": name, "us_per_step": b, "runs_us": [x * 1e6 for x in times[name]["B"]]})
            continue
        a = med(times[name]["A"]) * 1e6
        ratio = med(y / x for x, y in zip(times[name]["A"], times[name]["B"]))
        rows.append([name, a, b, ratio, "yes" if identical[name] else "NO"])
        res.append({"part": name, "baseline_us_per_step": a, "us_per_step": b, "ratio_b_over_a": ratio,
                    "identical_outputs": identical[name], "baseline_runs_us": [x * 1e6 for x in times[name]["A"]],
                    "runs_us": [x * 1e6 for x in times[name]["B"]]})
    steps = len(cap["truth"])
    print(f"one default run replayed ({steps} steps at {cfg.control_hz:g} Hz), CPU time per step, "
          f"medians of {args.repeats}")
    if base is None:
        print(table(["part", "us per step"], rows))
    else:
        print(table(["part", "A: baseline us", "B: this tree us", "B / A", "identical"], rows))
    write_result("vehicle_parts", {"repeats": args.repeats, "steps": steps, "baseline": str(base) if base else None,
                                   "clock": "thread_time", "parts": res}, args.out)
    return 0 if all(identical.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

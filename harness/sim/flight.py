"""A production run composed from a :class:`FlightConfig`: plan, parts, the loop, evaluation, serialisation.

What the CLI, the scenario runner and the flown tuner call. :func:`run_flight`
builds the parts (JSBSim vehicle, sensor model, MAVLink link pair or a direct
one, the online filter and the turn controller, the ground-station stream)
and hands them to :func:`harness.sim.loop.fly`; :func:`harness.sim.evaluation.evaluate`
then judges the run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from aircraft import DEFAULT_AIRCRAFT
from planner import Trajectory, TurnPlanner, TurnRequest, Weights, get_planner, load_envelope
from planner.units import FT_TO_M, KT_TO_MPS

from .control import TurnController, load_gains
from .estimator import OnlineEstimator
from .evaluation import evaluate
from .jsbsim_vehicle import JsbsimVehicle
from .loop import AirStart, DirectLink, FlightComputer, LinkPair, fly
from .sensors import SensorConfig, SensorModel, load_sensor_config
from .types import RunInterrupted, RunResult, TruthState

SIM_BASE_RATE_HZ = 150.0
TLOG_TRUTH_RATE_HZ = 10.0  # HIL_STATE_QUATERNION (truth, for the record): the RunResult keeps every step


@dataclass(frozen=True)
class FlightConfig:
    """Everything one closed-loop run needs (units in names)."""

    airspeed_kt: float = 70.0
    altitude_ft: float = 1000.0
    heading_deg: float = 0.0
    heading_change_deg: float = 90.0
    weights: Weights = field(default_factory=lambda: Weights.from_log10_ratio(1.0))
    aircraft: str = DEFAULT_AIRCRAFT  # a bundled profile name or a profile's TOML path
    nodes: int = 100
    control_hz: float = 50.0
    seed: int = 1
    engage_s: float = 2.0
    lead_in_s: float = 8.0
    lead_out_s: float = 8.0
    wind_kt: float = 0.0
    wind_from_deg: float = 0.0
    turbulence: str = "none"
    turbulence_seed: int | None = None
    sensor_overrides: dict[str, float] = field(default_factory=dict)
    sensor_noise_scale: float = 1.0
    link_loss_pct: float = 0.0
    link_latency_ms: float = 0.0
    link_jitter_ms: float = 0.0
    signing_key_file: str | None = None  # a fixed key (for an external peer); else a fresh random one per run
    signing: bool = True  # False: an unsigned link (for debugging only: anyone on the machine could steer it)
    watchdog_s: float = 2.0
    gcs_url: str | None = None
    tlog_path: str | None = None
    fc_process: bool = False  # FC node in its own process, in parallel (commands apply one step later)
    realtime_factor: float | None = None  # pace to the wall clock (sim s per wall s); None: unpaced
    tlog_wall_clock: bool = True  # tlog record times from the run's wall-clock start (content stays seeded)
    name: str = "run"

    def turn_request(self) -> TurnRequest:
        return TurnRequest(airspeed_kt=self.airspeed_kt, heading_change_deg=self.heading_change_deg,
                           altitude_ft=self.altitude_ft, initial_heading_deg=self.heading_deg)


# ----------------------------------------------------------------------------- building a run
def sim_rate_for(control_hz: float) -> float:
    """A JSBSim rate that is a whole multiple of the control rate and at least 150 Hz."""
    mult = max(1, math.ceil(SIM_BASE_RATE_HZ / control_hz - 1e-9))
    return control_hz * mult


def scaled_sensor_config(aircraft: str, overrides: dict[str, float], noise_scale: float) -> SensorConfig:
    cfg = load_sensor_config(aircraft, dict(overrides))
    if noise_scale == 1.0:
        return cfg
    scaled = {k: v * noise_scale for k, v in cfg.__dict__.items()
              if isinstance(v, float) and ("noise" in k or "sigma" in k or "walk" in k or "bias_init" in k)}
    return replace(cfg, **scaled)


def warm_up(aircraft: str = DEFAULT_AIRCRAFT, nodes: int = 100) -> None:
    """Do once, for this process, the work that is the same for every run of ``aircraft`` (a pool worker calls
    it at start, so that its first run costs what every later one does).

    Imports what :func:`run_flight` imports on first use (the MAVLink link and its dialect, the tlog and
    ground-station writers), builds the planner's
    NLP for ``(aircraft, nodes)`` into the process-wide cache that :func:`plan_for` takes it from
    (:func:`planner.get_planner`; 0.27 s at N = 100, measured), loads the JSBSim model once (its first
    load reads the XML from disk) and the compiled kernels of the controller, sensors and recorder
    (:func:`warm_up_kernels`). Every run still builds its own JSBSim instance and plans cold, so a run's
    numbers do not depend on what the process did before (tested: a run flown after ``warm_up`` and another
    run gives the same metrics, bit for bit, as the same run in a fresh process).
    """
    from . import gcs, mavlink_adapter, mavlink_link, tlog  # noqa: F401  (run_flight's lazy imports)

    get_planner(load_envelope(aircraft), nodes)
    JsbsimVehicle.from_profile(aircraft)._new_fdm()
    warm_up_kernels()


CONTROL_KERNELS = ("control_kernel", "sensors_kernel", "loop_kernel")
"""The modules of the compiled kernels of the controller, the sensors and the loop's recorder (numba)."""


_kernels_loaded = False


def warm_up_kernels() -> None:
    """Load the controller's, the sensors' and the recorder's compiled kernels (from numba's disk cache;
    compiled there first on a machine that has none, ~1-2 s a kernel), and the filter's and smoother's
    (:func:`harness.sim.estimator.warm_up_kernels`), so that a first run compiles nothing (tested). Imported
    here, not at CLI start-up. Once per process: :func:`run_flight` calls it before it opens the link, so that
    a run's sockets and files are open only while it flies (not for the ~0.5 s a first load takes)."""
    global _kernels_loaded
    if _kernels_loaded:
        return
    import importlib

    from .estimator import warm_up_kernels as warm_up_filter_kernels

    for name in CONTROL_KERNELS:
        importlib.import_module(f"harness.sim.{name}").warm()
    warm_up_filter_kernels()
    _kernels_loaded = True


def plan_for(cfg: FlightConfig, planner: TurnPlanner | None = None):
    planner = planner or get_planner(load_envelope(cfg.aircraft), cfg.nodes)  # built once per process
    # always a cold solve: a warm start would make the plan depend on what this process planned before
    return planner.plan(cfg.turn_request(), cfg.weights, warm=False)


def run_flight(cfg: FlightConfig, plan: Trajectory | None = None, planner: TurnPlanner | None = None,
               transport: str = "mavlink", progress: Callable[[float], None] | None = None) -> RunResult:
    """Plan (unless ``plan`` is given), compose the parts, fly one turn and evaluate it; writes the tlog if
    ``cfg.tlog_path``."""
    from .mavlink_adapter import load_signing_key
    from .gcs import GcsTelemetry
    from .mavlink_link import Impairment, LinkConfig, make_link_pair, new_signing_key
    from .tlog import GroundStationLog, TlogWriter

    warm_up_kernels()  # (once per process)
    if plan is None:
        plan = plan_for(cfg, planner).trajectory
    sensor_cfg = scaled_sensor_config(cfg.aircraft, cfg.sensor_overrides, cfg.sensor_noise_scale)
    ss = np.random.SeedSequence(cfg.seed)
    rng_sensors, rng_link = (np.random.default_rng(s) for s in ss.spawn(2))
    turb_seed = cfg.turbulence_seed if cfg.turbulence_seed is not None else cfg.seed
    vehicle = JsbsimVehicle.from_profile(cfg.aircraft, rate_hz=sim_rate_for(cfg.control_hz), wind_speed_kt=cfg.wind_kt,
                                         wind_from_deg=cfg.wind_from_deg, turbulence=cfg.turbulence,
                                         seed=int(turb_seed) % (2**31))
    sensors = SensorModel(sensor_cfg, rng_sensors, cfg.control_hz)
    estimator = OnlineEstimator(sensor_cfg, 1.0 / cfg.control_hz)
    gains = load_gains(cfg.aircraft)
    v_mps = cfg.airspeed_kt * KT_TO_MPS
    psi0 = math.radians(cfg.heading_deg)

    def make_controller(truth0: TruthState) -> TurnController:
        origin = truth0.p_ned_m[:2] + v_mps * cfg.lead_in_s * np.array([math.cos(psi0), math.sin(psi0)])
        return TurnController(plan, gains, vehicle.trim_bank_rad, truth0.t_s + cfg.lead_in_s, origin,
                              altitude_ref_m=cfg.altitude_ft * FT_TO_M, airspeed_ref_mps=v_mps,
                              trim_ay_mps2=vehicle.trim_ay_mps2, air_mass_epoch_s=truth0.t_s)

    duration = cfg.lead_in_s + plan.duration + cfg.lead_out_s
    epoch_unix_s = LinkConfig.epoch_unix_s  # packet content: fixed epoch + sim time (reproducible bytes)
    tlog = (TlogWriter(cfg.tlog_path, start_unix_s=time.time() if cfg.tlog_wall_clock else None,
                       epoch_unix_s=epoch_unix_s) if cfg.tlog_path else None)
    gcs = None
    sim_link = fc_link = None
    interrupted: RunInterrupted | None = None
    try:
        if transport == "direct":
            sim_link = fc_link = DirectLink()
        elif transport == "mavlink":
            imp = Impairment(loss_prob=cfg.link_loss_pct / 100.0, latency_ms=cfg.link_latency_ms,
                             jitter_ms=cfg.link_jitter_ms)
            key = None
            if cfg.signing:  # every run is signed, by default with a key nobody outside this process knows
                key = load_signing_key(cfg.signing_key_file) if cfg.signing_key_file else new_signing_key()
            lc = LinkConfig(watchdog_s=cfg.watchdog_s, control_rate_hz=cfg.control_hz, signing_key=key,
                            truth_every_n_steps=max(1, int(round(cfg.control_hz / TLOG_TRUTH_RATE_HZ))),
                            sensor_impairment=imp, actuator_impairment=imp,
                            origin=vehicle.geodetic_origin)
            sim_link, fc_link = make_link_pair(lc, rng=rng_link, tlog=tlog, hold_cmd=vehicle.trim_command())
            if cfg.gcs_url:
                gcs = GcsTelemetry(cfg.gcs_url, origin=lc.origin, tlog=None)
        else:
            raise ValueError(f"unknown transport {transport!r} (expected 'mavlink' or 'direct')")
        telemetry = gcs
        if tlog is not None:  # the ground-station set in the tlog, so that mavlogdump and MAVExplorer show the flight
            gs_log = GroundStationLog(tlog, vehicle.geodetic_origin, epoch_unix_s=epoch_unix_s)
            telemetry = gs_log if gcs is None else _Telemetries(gcs, gs_log)
        try:
            flown = fly(vehicle=vehicle, sensors=sensors, link=LinkPair(sim_link, fc_link),
                        computer=FlightComputer(estimator, make_controller, cfg.engage_s),
                        air_start=AirStart(cfg.airspeed_kt, cfg.altitude_ft, cfg.heading_deg),
                        control_hz=cfg.control_hz, duration_s=duration, telemetry=telemetry, progress=progress,
                        fc_process=cfg.fc_process, watchdog_s=cfg.watchdog_s, realtime_factor=cfg.realtime_factor)
        except RunInterrupted as exc:
            interrupted, flown = exc, exc.flown
        try:
            result = evaluate(flown, plan, sensor_cfg)
        except Exception:
            if interrupted is None:
                raise
            raise interrupted from None  # too little was flown to evaluate: the tlog is still kept
    finally:
        for obj in {id(o): o for o in (sim_link, fc_link, gcs, tlog) if o is not None}.values():
            obj.close()
    result.seed = cfg.seed
    if cfg.tlog_path:
        result.files["tlog"] = str(cfg.tlog_path)
    if interrupted is not None:
        interrupted.result = result
        raise interrupted
    return result


class _Telemetries:
    """The live ground-station stream and the tlog's ground-station set, fed the same truth."""

    def __init__(self, gcs: Any, log: Any) -> None:
        self.gcs, self.log = gcs, log
        self.stats = gcs.stats  # the link statistics report the live stream's counters

    def update(self, t_s: float, state: TruthState) -> None:
        self.gcs.update(t_s, state)
        self.log.update(t_s, state)

    def close(self) -> None:
        self.gcs.close()


def result_to_json(result: RunResult) -> dict[str, Any]:
    """Metrics and status as a JSON-ready dict (what ``heliturn fly --json`` prints)."""
    out = {"exit_status": result.status.value, "message": result.message, "seed": result.seed}
    for k, v in result.metrics.items():
        if isinstance(v, (float, np.floating)):
            out[k] = None if not math.isfinite(float(v)) else float(v)
        else:
            out[k] = v
    out["files"] = dict(result.files)
    return out


def write_recording(result: RunResult, path: str | Path | None, connect: Any = False, name: str = "run",
                    recording_id: str | None = None) -> None:
    """The run as a Rerun recording (file and/or live viewer); runs sharing ``recording_id`` merge."""
    if not path and not connect:
        return
    from harness.recording import Recorder

    with Recorder.open(save_path=path, connect=connect, recording_id=recording_id) as rec:
        rec.log_run(result, prefix=f"runs/{name}")
    if path:
        result.files["rrd"] = str(path)

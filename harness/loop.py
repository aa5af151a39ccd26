"""The closed loop: a planned turn flown by the JSBSim AH-1S, over MAVLink, on Kalman-filtered sensors.

:func:`fly` is handed its parts and builds none of them; :func:`run_flight`
builds them from a :class:`FlightConfig` (what the CLI, the scenario runner
and the flown tuner call).

One control step ``k`` (lockstep, one thread, deterministic):

1. the sensor model samples the vehicle's truth -> ``SensorFrame``;
2. the sim node sends it (``HIL_SENSOR``, ``HIL_GPS``, ``HIL_STATE_QUATERNION``);
3. the flight-control node receives it, the online filter updates, the
   controller computes ``ActuatorCommand`` from the *estimate* only;
4. the FC sends ``HIL_ACTUATOR_CONTROLS``; the sim waits for it (watchdog),
   then advances JSBSim by one control period.

With ``fc_process=True`` (``heliturn fly --fc-process``) the FC node runs in
its own process and steps 3-4 for tick ``k`` overlap JSBSim's step ``k``,
which flies the answer to tick ``k - 1``: a one-step actuator delay, about
1.4-1.7x faster on two cores (:mod:`harness.fc_node`).

A sensor packet lost on the link reaches the FC as a tick without data: the
filter then coasts on the last IMU sample it had (as a real FC holds its last
reading), with no aiding. After the run, the offline RTS smoother reconstructs
the flown trajectory from the sensor frames the FC received; the flown
``upsilon`` comes from that reconstruction, not from the truth, smoothed as the
demonstrations are (:func:`tuning.postprocess.smoothed_upsilon`) so that flown
and demonstrated turns are compared like for like. The raw max-min of the
reconstructed roll rate is reported too (``upsilon_reconstructed_deg_s``).

Errors for the scenario corridors are computed on the *truth* (safety is about
what the aircraft did) against the controller's reference at the same time.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from aircraft import DEFAULT_AIRCRAFT
from planner import Trajectory, TurnPlanner, TurnRequest, Weights, get_planner, load_envelope
from planner.kinematics import euler_roll_rate
from planner.units import FT_TO_M, G_MPS2, KT_TO_MPS
from tuning.postprocess import smoothed_upsilon

from .control import TurnController, load_gains
from .estimator import OnlineEstimator, reconstruct
from .jsbsim_vehicle import JsbsimVehicle
from .sensors import SensorConfig, SensorModel, load_sensor_config
from .types import (
    ActuatorCommand,
    ExitStatus,
    LinkTimeout,
    RunResult,
    SensorFrame,
    SimulationDiverged,
    TruthState,
    as_floats,
)

UPSILON_WINDOW_BEFORE_S = 1.0
UPSILON_WINDOW_AFTER_S = 3.0
FLOWN_TURN_MARGIN_S = 4.0
ESTIMATOR_SETTLE_S = 3.0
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
    signing_key_file: str | None = None
    watchdog_s: float = 2.0
    gcs_url: str | None = None
    tlog_path: str | None = None
    fc_process: bool = False  # FC node in its own process, in parallel (commands apply one step later)
    name: str = "run"

    def turn_request(self) -> TurnRequest:
        return TurnRequest(airspeed_kt=self.airspeed_kt, heading_change_deg=self.heading_change_deg,
                           altitude_ft=self.altitude_ft, initial_heading_deg=self.heading_deg)


# ----------------------------------------------------------------------------- direct link
class DirectLink:
    """In-memory stand-in for the MAVLink pair (same four calls): for benchmarks and tests."""

    def __init__(self) -> None:
        self._frame: tuple[int, float, SensorFrame | None] | None = None
        self._cmd: ActuatorCommand | None = None
        self.stats = _NoStats()

    def send_step(self, step_index: int, t_s: float, frame: SensorFrame | None, truth: TruthState | None) -> None:
        self._frame = (step_index, t_s, frame)

    def recv_step(self, timeout_s: float | None = None) -> tuple[int, float, SensorFrame | None]:
        if self._frame is None:
            raise LinkTimeout("direct link: no step pending")
        f, self._frame = self._frame, None
        return f

    def send_actuators(self, step_index: int, t_s: float, cmd: ActuatorCommand) -> None:
        self._cmd = cmd

    def wait_actuators(self, step_index: int) -> ActuatorCommand:
        if self._cmd is None:
            raise LinkTimeout("direct link: controller did not answer")
        c, self._cmd = self._cmd, None
        return c

    def close(self) -> None:
        pass


class _NoStats:
    def as_dict(self) -> dict[str, Any]:
        return {"transport": "direct"}


# ----------------------------------------------------------------------------- recorder of series
class _Series:
    """Per-step rows of raw (SI, radian) values; ``out()`` gives one array per key, in the key's unit.

    Rows are kept as Python tuples and converted once at the end, column by
    column (radians to degrees, m/s to kt, ...): per step that costs less than
    writing into numpy or converting each value as it comes.
    """

    def __init__(self, columns: tuple[tuple[str, float], ...]):
        self.keys = tuple(k for k, _ in columns)
        self.scale = np.array([f for _, f in columns])
        self.rows: list[tuple[float, ...]] = []

    def row(self, values: tuple[float, ...]) -> None:
        """The next step's raw values, in the order of the columns (the loop's fast path)."""
        self.rows.append(values)

    def out(self, n_rows: int | None = None) -> dict[str, np.ndarray]:
        """One array per key from the first ``n_rows`` rows (all if None)."""
        rows = self.rows[:n_rows]
        m = np.array(rows, dtype=float).reshape(len(rows), len(self.keys)) * self.scale
        return {k: m[:, j].copy() for j, k in enumerate(self.keys)}


_DEG = 180.0 / math.pi
# (key, factor from the raw value the loop records); angles are recorded in radians, speeds in m/s.
# The sim node records the truth and the sensor samples; the FC node what it flew to (_REF_COLUMNS), its
# estimate and whether each tick reached it. out() joins them row for row.
_TRUTH_COLUMNS = (("t_s", 1.0), ("x_m", 1.0), ("y_m", 1.0), ("z_m", 1.0), ("phi_deg", _DEG), ("theta_deg", _DEG),
                  ("psi_deg", _DEG), ("phi_dot_deg_s", _DEG), ("p_deg_s", _DEG), ("q_deg_s", _DEG), ("r_deg_s", _DEG),
                  ("beta_deg", _DEG), ("alt_ft", 1.0 / FT_TO_M), ("airspeed_kt", 1.0 / KT_TO_MPS), ("rotor_rpm", 1.0),
                  ("collective", 1.0), ("lateral", 1.0), ("longitudinal", 1.0), ("pedal", 1.0))
_REF_COLUMNS = (("tau_s", 1.0), ("plan_phi_deg", _DEG), ("plan_psi_deg", _DEG), ("ref_x_m", 1.0), ("ref_y_m", 1.0),
                ("bank_cmd_deg", _DEG))
_EST_COLUMNS = (("t_s", 1.0), ("x_m", 1.0), ("y_m", 1.0), ("z_m", 1.0), ("phi_deg", _DEG), ("theta_deg", _DEG),
                ("psi_deg", _DEG), ("phi_dot_deg_s", _DEG), ("airspeed_kt", 1.0 / KT_TO_MPS), ("ay_mps2", 1.0),
                ("vn_mps", 1.0), ("ve_mps", 1.0), ("vd_mps", 1.0))
_SENSOR_COLUMNS = (("t_s", 1.0), ("gyro_x_dps", _DEG), ("gyro_y_dps", _DEG), ("gyro_z_dps", _DEG),
                   ("accel_x_mps2", 1.0), ("accel_y_mps2", 1.0), ("accel_z_mps2", 1.0), ("gps_x_m", 1.0),
                   ("gps_y_m", 1.0), ("gps_z_m", 1.0), ("baro_alt_m", 1.0), ("airspeed_mps", 1.0))
_NAN3 = (math.nan, math.nan, math.nan)


def _truth_errors(tr: dict[str, np.ndarray], trim_bank_deg: float, alt_ref_ft: float, v_ref_kt: float,
                  plan_duration_s: float) -> None:
    """Add the tracking-error columns to the truth series (truth against the reference the controller flew)."""
    tr["psi_deg"] = np.degrees(np.unwrap(np.radians(tr["psi_deg"]))) if tr["psi_deg"].size else tr["psi_deg"]
    tr["bank_error_deg"] = tr["phi_deg"] - tr["plan_phi_deg"] - trim_bank_deg
    tr["heading_error_deg"] = (tr["psi_deg"] - tr["plan_psi_deg"] + 180.0) % 360.0 - 180.0
    tr["altitude_error_ft"] = tr["alt_ft"] - alt_ref_ft
    tr["airspeed_error_kt"] = tr["airspeed_kt"] - v_ref_kt
    psir = np.radians(tr["plan_psi_deg"])
    tr["cross_track_m"] = -(tr["x_m"] - tr["ref_x_m"]) * np.sin(psir) + (tr["y_m"] - tr["ref_y_m"]) * np.cos(psir)
    tr["in_turn"] = (tr["tau_s"] >= 0.0) & (tr["tau_s"] <= plan_duration_s)
    tr["trim_bank_deg"] = np.full(tr["t_s"].size, trim_bank_deg)


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _truth_xyz_euler_pqr(truth: TruthState) -> list[float]:
    """Position, Euler angles and body rates of ``truth`` as nine Python floats."""
    return as_floats(truth.p_ned_m) + as_floats(truth.euler_rad) + as_floats(truth.omega_b_rps)


# ----------------------------------------------------------------------------- the flight-control node
class FcNode:
    """The flight-control node's side of one control step, and what it saw.

    :meth:`step` receives tick ``k``, runs the filter, computes the command
    from the *estimate* (the hold command until ``t_engage``), answers, and
    records the estimate, the reference the controller flew to and whether
    the tick carried a sample. The same object runs inline (one process) or
    forked (:mod:`harness.fc_node`), whose records come back via
    :meth:`payload` / :meth:`absorb`.
    """

    def __init__(self, link: Any, estimator: OnlineEstimator, controller: TurnController,
                 hold: ActuatorCommand, t_engage_s: float) -> None:
        self.link, self.estimator, self.controller = link, estimator, controller
        self.hold, self.t_engage_s = hold, t_engage_s
        self.frames: list[SensorFrame] = []  # what the filter got, for the offline reconstruction
        self.est = _Series(_EST_COLUMNS)
        self.ref = _Series(_REF_COLUMNS)
        self.received: list[bool] = []
        self.last_imu: SensorFrame | None = None
        self.link_stats: dict[str, Any] | None = None  # set by absorb (the child's counters)

    def step(self, k: int, fallback: SensorFrame | None = None) -> None:
        """One tick. A tick without a sample coasts on the last IMU sample (``fallback``, else level at rest,
        before the first one)."""
        _, t_fc, rx = self.link.recv_step()
        received = rx is not None
        if rx is None:  # lost on the link: coast on the last IMU sample, no aiding
            base = self.last_imu or fallback or _AT_REST
            rx = SensorFrame(t_s=t_fc, gyro_rps=base.gyro_rps, accel_mps2=base.accel_mps2)
        elif abs(rx.t_s - t_fc) > 1e-9:  # delayed sample: processed at the time it arrives
            rx = replace(rx, t_s=t_fc)
        self.last_imu = rx
        self.frames.append(rx)
        est = self.estimator.update(rx)
        controller = self.controller
        if t_fc >= self.t_engage_s:
            cmd = controller.command(est)
        else:
            cmd = self.hold
            controller.last = {"tau_s": t_fc - controller.turn_start_s}
        self.link.send_actuators(k, t_fc, cmd)
        # -- record tick k (after the answer: in the forked node this is off the critical path)
        info = controller.last
        tau = float(info.get("tau_s", t_fc - controller.turn_start_s))
        if "ref_n_m" in info:  # what the controller flew to: the reference drifting with the estimated wind
            xr, yr, psir, phir = info["ref_n_m"], info["ref_e_m"], info["plan_psi_rad"], info["plan_phi_rad"]
        else:  # not engaged yet
            xr, yr, psir, phir, _ = controller.reference(tau)
        self.ref.row((tau, phir, psir, xr, yr, info.get("bank_cmd_rad", math.nan)))
        pe, ve, ee = est.p_ned_m.tolist(), est.v_ned_mps.tolist(), est.euler_rad.tolist()
        self.est.row((est.t_s, *pe, *ee, est.phi_dot_rps, est.airspeed_mps, est.ay_mps2, *ve))  # _EST_COLUMNS
        self.received.append(received)

    def payload(self, status: str | None, message: str | None, error: str | None) -> dict[str, Any]:
        """What the forked node sends back when it ends."""
        return {"status": status, "message": message, "error": error, "frames": self.frames,
                "est": self.est.rows, "ref": self.ref.rows, "received": self.received,
                "stats": self.link.stats.as_dict()}

    def absorb(self, payload: dict[str, Any]) -> None:
        """Take over the records of the forked node (replacing this copy's, which never ran)."""
        self.frames, self.received = payload["frames"], payload["received"]
        self.est.rows, self.ref.rows = payload["est"], payload["ref"]
        self.link_stats = payload["stats"]

    def pad(self, n_rows: int) -> None:
        """NaN rows up to ``n_rows`` (the forked node died without sending its records)."""
        for series in (self.est, self.ref):
            series.rows.extend([(math.nan,) * len(series.keys)] * (n_rows - len(series.rows)))
        self.received.extend([False] * (n_rows - len(self.received)))

    def stats_dict(self) -> dict[str, Any]:
        return self.link_stats if self.link_stats is not None else self.link.stats.as_dict()


_AT_REST = SensorFrame(t_s=0.0, gyro_rps=np.zeros(3), accel_mps2=np.array([0.0, 0.0, -G_MPS2]))


# ----------------------------------------------------------------------------- the loop
def fly(
    plan: Trajectory,
    *,
    vehicle: Any,
    sensors: SensorModel,
    sim_link: Any,
    fc_link: Any,
    estimator: OnlineEstimator,
    make_controller: Callable[[TruthState], TurnController],
    control_hz: float,
    duration_s: float,
    sensor_config: SensorConfig,
    initial: tuple[float, float, float],
    gcs: Any = None,
    progress: Callable[[float], None] | None = None,
    engage_s: float = 0.0,
    fc_process: bool = False,
    watchdog_s: float = 2.0,
) -> RunResult:
    """Fly ``plan`` closed-loop. ``initial`` = (airspeed_kt, altitude_ft, heading_deg) of the air start.

    ``fc_process``: run the flight-control node in its own process, in
    parallel with the sim (each command then takes effect one control step
    after the tick it answers; see :mod:`harness.fc_node`). Needs a MAVLink
    link pair; ``watchdog_s`` bounds the wait for the child's records.

    Never raises for a run that ends badly: divergence, ground contact, rotor
    rpm, a lost link or a diverged estimator end the run with their
    :class:`ExitStatus` and the series recorded so far.
    """
    if fc_process and isinstance(sim_link, DirectLink):
        raise ValueError("fc_process: the flight-control process needs the MAVLink transport, not 'direct'")
    dt = 1.0 / control_hz
    n = int(round(duration_s * control_hz)) + 1
    tr = _Series(_TRUTH_COLUMNS)
    se = _Series(_SENSOR_COLUMNS)
    status, message = ExitStatus.COMPLETED, "turn flown to its end"
    wall_reset = time.perf_counter()
    truth = vehicle.reset(*initial)
    wall0 = time.perf_counter()  # the loop's clock starts after the air start (as the pure-JSBSim benchmark's does)
    controller = make_controller(truth)
    hold = vehicle.trim_command()
    node = FcNode(fc_link, estimator, controller, hold, truth.t_s + engage_s)
    trim_bank_deg = math.degrees(vehicle.trim_bank_rad)
    alt_ref_ft = initial[1]
    v_ref_kt = initial[0]
    child = None
    if fc_process:
        from .fc_node import FcProcess

        child = FcProcess(node, n, watchdog_s)
    applied = hold  # pipelined: the answer to the previous tick
    gc_was_enabled = gc.isenabled()
    gc.disable()  # the loop makes no reference cycles; the collector's passes over a large heap cost ~1-2 %
    try:
        if child is not None:
            child.start(sim_link)
        for k in range(n):
            t = truth.t_s
            frame = sensors.sample(truth)
            sim_link.send_step(k, t, frame, truth)
            if child is None:  # the FC node's turn, then its answer applies over this step
                node.step(k, frame)
                applied = sim_link.wait_actuators(k)
            elif k > 0:  # the child answered tick k - 1 while JSBSim ran and tick k was made: that answer flies step k
                applied = sim_link.wait_actuators(k - 1)
            if gcs is not None:
                gcs.update(t, truth)
            # -- record step k (truth at t, the command applied over [t, t + dt], the sample sent at t)
            x_t, y_t, z_t, phi, theta, psi, p_b, q_b, r_b = _truth_xyz_euler_pqr(truth)
            phi_dot_true = euler_roll_rate(p_b, q_b, r_b, phi, theta)
            tr.row((  # raw values, in the order of _TRUTH_COLUMNS
                t, x_t, y_t, z_t, phi, theta, psi, phi_dot_true, p_b, q_b, r_b, truth.beta_rad, truth.alt_msl_m,
                truth.airspeed_mps, truth.rotor_rpm, applied.collective, applied.lateral, applied.longitudinal,
                applied.pedal,
            ))
            gps = frame.gps_p_ned_m
            se.row((  # _SENSOR_COLUMNS
                t, *frame.gyro_rps.tolist(), *frame.accel_mps2.tolist(), *(_NAN3 if gps is None else gps.tolist()),
                math.nan if frame.baro_alt_m is None else frame.baro_alt_m,
                math.nan if frame.airspeed_mps is None else frame.airspeed_mps,
            ))
            if progress is not None and k % int(control_hz) == 0:
                progress(t)
            if k == n - 1:
                break
            truth = vehicle.step(applied, dt)
    except SimulationDiverged as exc:  # includes EstimatorDiverged
        status, message = exc.status, str(exc)
    except LinkTimeout as exc:  # includes PeerStopped (the FC process ended early: it says why below)
        status, message = ExitStatus.LINK_LOST, str(exc)
    except BaseException:  # Ctrl-C or a bug: do not leave the FC process behind
        if child is not None:
            child.kill()
        raise
    finally:
        if gc_was_enabled:
            gc.enable()
    wall = time.perf_counter() - wall0
    if child is not None:
        fc_status, fc_message = child.finish()
        if fc_status is not None and status in (ExitStatus.COMPLETED, ExitStatus.LINK_LOST):
            status, message = ExitStatus(fc_status), fc_message or ""
    # rows the sim and the FC both recorded (a run that ended mid-step leaves one side a row ahead)
    n_rows = min(len(tr.rows), len(node.ref.rows))
    truth_s = {**tr.out(n_rows), **node.ref.out(n_rows)}
    _truth_errors(truth_s, trim_bank_deg, alt_ref_ft, v_ref_kt, plan.duration)
    est_s = node.est.out(n_rows)
    if est_s["psi_deg"].size:
        est_s["psi_deg"] = np.degrees(np.unwrap(np.radians(est_s["psi_deg"])))
    sensors_s = se.out(n_rows)
    sensors_s["received"] = np.array(node.received[:n_rows], dtype=float)
    result = RunResult(status=status, message=message.splitlines()[0] if message else "", plan=plan,
                       truth=truth_s, estimate=est_s, sensors=sensors_s,
                       link_stats=_link_stats(sim_link, node, gcs))
    result.metrics["sim_time_s"] = float(truth_s["t_s"][-1]) if truth_s["t_s"].size else 0.0
    result.metrics["airstart_wall_s"] = wall0 - wall_reset
    result.metrics["loop_wall_s"] = wall
    result.metrics["real_time_factor"] = result.metrics["sim_time_s"] / wall if wall > 0 else math.nan
    t_rec = time.perf_counter()
    frames = node.frames
    if len(frames) > 10:
        try:
            result.reconstructed = reconstruct(frames, sensor_config, dt)
        except SimulationDiverged as exc:
            result.metrics["reconstruction_error"] = str(exc).splitlines()[0]
    result.metrics["reconstruct_wall_s"] = time.perf_counter() - t_rec
    result.metrics["plan_t0_s"] = controller.turn_start_s
    result.metrics.update(compute_metrics(result, controller.turn_start_s, initial))
    result.metrics["exit_status"] = status.value
    result.metrics["fc_process"] = fc_process  # True: each command applied one control step after its tick
    return result


def _link_stats(sim_link: Any, node: FcNode, gcs: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"sim": sim_link.stats.as_dict(), "fc": node.stats_dict()}
    if gcs is not None and hasattr(gcs, "stats"):
        s = gcs.stats
        out["gcs"] = s.as_dict() if hasattr(s, "as_dict") else dict(s)
    return out


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def _maxabs(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.max(np.abs(x))) if x.size else math.nan


def compute_metrics(result: RunResult, turn_start_s: float, initial: tuple[float, float, float]) -> dict[str, Any]:
    """The run's metrics, units in the keys (corridor statistics over turn entry .. exit)."""
    tr, es = result.truth, result.estimate
    plan = result.plan
    m: dict[str, Any] = {}
    if tr["t_s"].size < 2:
        return m
    inside = tr["in_turn"]
    if not inside.any():
        inside = np.ones_like(inside)
    m["bank_rms_err_deg"] = _rms(tr["bank_error_deg"][inside])
    m["bank_max_err_deg"] = _maxabs(tr["bank_error_deg"][inside])
    m["sideslip_rms_deg"] = _rms(tr["beta_deg"][inside])
    m["sideslip_max_deg"] = _maxabs(tr["beta_deg"][inside])
    m["altitude_rms_dev_ft"] = _rms(tr["altitude_error_ft"][inside])
    m["altitude_max_dev_ft"] = _maxabs(tr["altitude_error_ft"])
    m["airspeed_max_dev_kt"] = _maxabs(tr["airspeed_error_kt"])
    m["cross_track_max_m"] = _maxabs(tr["cross_track_m"][inside])
    i0 = int(np.argmax(tr["tau_s"] >= 0.0)) if (tr["tau_s"] >= 0).any() else 0
    dpsi = float(tr["psi_deg"][-1] - tr["psi_deg"][i0])
    request_deg = math.degrees(plan.delta_psi)
    m["heading_change_deg"] = dpsi
    m["heading_change_error_deg"] = dpsi - request_deg
    m["final_heading_error_deg"] = _wrap_deg(float(tr["psi_deg"][-1]) - (initial[2] + request_deg))
    # upsilon: planned, true (Euler roll rate from the truth) and flown (reconstruction) over one window
    t0 = turn_start_s - UPSILON_WINDOW_BEFORE_S
    t1 = turn_start_s + plan.duration + UPSILON_WINDOW_AFTER_S
    m["upsilon_planned_deg_s"] = math.degrees(plan.upsilon)
    w = (tr["t_s"] >= t0) & (tr["t_s"] <= t1)
    m["upsilon_true_deg_s"] = float(np.ptp(tr["phi_dot_deg_s"][w])) if w.any() else math.nan
    rec = result.reconstructed
    if rec is not None:
        wr = (rec.t >= t0) & (rec.t <= t1)
        m["upsilon_reconstructed_deg_s"] = float(np.degrees(np.ptp(rec.phi_dot[wr]))) if wr.any() else math.nan
        turn = flown_turn(result, turn_start_s, trim_bank_rad=math.radians(float(tr["trim_bank_deg"][0])))
        m["upsilon_flown_deg_s"] = math.degrees(smoothed_upsilon(turn)) if turn is not None else math.nan
        # reconstruction accuracy on the same time base
        rp = np.interp(tr["t_s"], rec.t, np.degrees(rec.phi_dot))
        m["recon_roll_rate_rms_deg_s"] = _rms((rp - tr["phi_dot_deg_s"])[w])
        rb = np.interp(tr["t_s"], rec.t, np.degrees(rec.phi))
        m["recon_roll_rms_deg"] = _rms((rb - tr["phi_deg"])[w])
    else:
        m["upsilon_flown_deg_s"] = math.nan
    if m["upsilon_planned_deg_s"] > 0 and math.isfinite(m["upsilon_flown_deg_s"]):
        m["upsilon_flown_vs_planned_pct"] = 100.0 * (m["upsilon_flown_deg_s"] / m["upsilon_planned_deg_s"] - 1.0)
    # online estimator accuracy (after it has settled)
    settled = tr["t_s"] >= tr["t_s"][0] + ESTIMATOR_SETTLE_S
    m["est_roll_rms_deg"] = _rms((es["phi_deg"] - tr["phi_deg"])[settled])
    m["est_roll_rate_rms_deg_s"] = _rms((es["phi_dot_deg_s"] - tr["phi_dot_deg_s"])[settled])
    dpsi_e = (es["psi_deg"] - tr["psi_deg"] + 180.0) % 360.0 - 180.0
    m["est_heading_rms_deg"] = _rms(dpsi_e[settled])
    dpos = np.sqrt((es["x_m"] - tr["x_m"]) ** 2 + (es["y_m"] - tr["y_m"]) ** 2 + (es["z_m"] - tr["z_m"]) ** 2)
    m["est_position_rms_m"] = _rms(dpos[settled])
    return m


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


def plan_for(cfg: FlightConfig, planner: TurnPlanner | None = None):
    planner = planner or get_planner(load_envelope(cfg.aircraft), cfg.nodes)  # built once per process
    # always a cold solve: a warm start would make the plan depend on what this process planned before
    return planner.plan(cfg.turn_request(), cfg.weights, warm=False)


def run_flight(cfg: FlightConfig, plan: Trajectory | None = None, planner: TurnPlanner | None = None,
               transport: str = "mavlink", progress: Callable[[float], None] | None = None) -> RunResult:
    """Plan (unless ``plan`` is given) and fly one turn; writes the tlog if ``cfg.tlog_path``."""
    from .mavlink_adapter import load_signing_key
    from .mavlink_link import GcsTelemetry, Impairment, LinkConfig, TlogWriter, make_link_pair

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
                              trim_ay_mps2=getattr(vehicle, "trim_ay_mps2", 0.0), air_mass_epoch_s=truth0.t_s)

    duration = cfg.lead_in_s + plan.duration + cfg.lead_out_s
    tlog = TlogWriter(cfg.tlog_path) if cfg.tlog_path else None
    gcs = None
    sim_link = fc_link = None
    try:
        if transport == "direct":
            sim_link = fc_link = DirectLink()
        elif transport == "mavlink":
            imp = Impairment(loss_prob=cfg.link_loss_pct / 100.0, latency_ms=cfg.link_latency_ms,
                             jitter_ms=cfg.link_jitter_ms)
            key = load_signing_key(cfg.signing_key_file) if cfg.signing_key_file else None
            lc = LinkConfig(watchdog_s=cfg.watchdog_s, control_rate_hz=cfg.control_hz, signing_key=key,
                            truth_every_n_steps=max(1, int(round(cfg.control_hz / TLOG_TRUTH_RATE_HZ))),
                            sensor_impairment=imp, actuator_impairment=imp,
                            origin=vehicle.geodetic_origin)
            sim_link, fc_link = make_link_pair(lc, rng=rng_link, tlog=tlog, hold_cmd=vehicle.trim_command())
            if cfg.gcs_url:
                gcs = GcsTelemetry(cfg.gcs_url, origin=lc.origin, tlog=None)
        else:
            raise ValueError(f"unknown transport {transport!r} (expected 'mavlink' or 'direct')")
        result = fly(plan, vehicle=vehicle, sensors=sensors, sim_link=sim_link, fc_link=fc_link, estimator=estimator,
                     make_controller=make_controller, control_hz=cfg.control_hz, duration_s=duration,
                     sensor_config=sensor_cfg, initial=(cfg.airspeed_kt, cfg.altitude_ft, cfg.heading_deg), gcs=gcs,
                     progress=progress, engage_s=cfg.engage_s, fc_process=cfg.fc_process, watchdog_s=cfg.watchdog_s)
    finally:
        for obj in {id(o): o for o in (sim_link, fc_link, gcs, tlog) if o is not None}.values():
            obj.close()
    result.seed = cfg.seed
    if cfg.tlog_path:
        result.files["tlog"] = str(cfg.tlog_path)
    return result


def flown_turn(result: RunResult, turn_start_s: float, trim_bank_rad: float = 0.0,
               before_s: float = FLOWN_TURN_MARGIN_S, after_s: float = FLOWN_TURN_MARGIN_S) -> Trajectory | None:
    """The reconstructed flown turn from ``before_s`` ahead of turn entry to ``after_s`` after the planned
    exit; time from turn entry, bank relative to the trim bank (as a demonstration would be cut out)."""
    rec = result.reconstructed
    if rec is None:
        return None
    t0 = turn_start_s - before_s
    t1 = turn_start_s + result.plan.duration + after_s
    w = (rec.t >= t0) & (rec.t <= t1)
    if w.sum() < 20:
        return None
    return Trajectory(rec.t[w] - turn_start_s, rec.x[w], rec.y[w], rec.z[w], rec.psi[w], rec.phi[w] - trim_bank_rad,
                      rec.phi_dot[w], rec.v[w], meta={"source": "flown", "seed": result.seed})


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
    from .recording import Recorder

    with Recorder.open(save_path=path, connect=connect, recording_id=recording_id) as rec:
        rec.send_default_blueprint("run")
        rec.log_run(result, prefix=f"runs/{name}")
    if path:
        result.files["rrd"] = str(path)

"""The closed loop, handed its parts: vehicle, sensors, link pair, flight computer (estimator + controller), telemetry.

:func:`fly` builds none of its parts and evaluates nothing: it returns the
raw :class:`FlownRun` (series, the frames the flight computer received, link
counters). :mod:`harness.sim.evaluation` turns that into a :class:`RunResult`
(offline reconstruction, metrics); :mod:`harness.sim.flight` composes the parts
of a production run from a :class:`~harness.sim.flight.FlightConfig`. The same
loop flies the controller's acceptance tests on truth feedback and the pilot
model (:mod:`harness.sim.truth_feedback`), with other parts.

One control step ``k`` (lockstep, one thread, deterministic):

1. the sensors sample the vehicle's truth -> ``SensorFrame``;
2. the sim end of the link sends it (over MAVLink: ``HIL_SENSOR``, ``HIL_GPS``,
   ``HIL_STATE_QUATERNION``);
3. the flight-control node receives it, the estimator updates, the
   controller computes ``ActuatorCommand`` from the *estimate* only (the
   vehicle's trim command until ``engage_s``);
4. the FC answers (``HIL_ACTUATOR_CONTROLS``); the sim waits for it (watchdog),
   the telemetry sees the truth, then the vehicle advances one control period.

With ``fc_process=True`` (``heliturn fly --fc-process``) the FC node runs in
its own process and steps 3-4 for tick ``k`` overlap the vehicle's step ``k``,
which flies the answer to tick ``k - 1``: a one-step actuator delay
(:mod:`harness.sim.fc_node`). It is faster only with a core to spare: on a
busy 2-core machine (load 4) it was 7-12x slower than in one process.

A sensor packet lost on the link reaches the FC as a tick without data: the
filter then coasts on the last IMU sample it had (as a real FC holds its last
reading), with no aiding. A controller that reports ``finished`` (the
pilot model at the end of its flight) ends the run at that tick (with the FC
node in this process; a forked FC node flies to ``duration_s``).
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planner.units import FT_TO_M, G_MPS2, KT_TO_MPS

from .types import (
    ActuatorCommand,
    Controller,
    Estimator,
    ExitStatus,
    FcLinkEnd,
    LinkTimeout,
    RunInterrupted,
    SensorFrame,
    Sensors,
    SimLinkEnd,
    SimulationDiverged,
    Telemetry,
    TruthState,
    Vehicle,
)


@dataclass(frozen=True)
class AirStart:
    """Where the vehicle is air-started: true airspeed [kt], altitude MSL [ft], heading [deg true]."""

    airspeed_kt: float
    altitude_ft: float
    heading_deg: float


@dataclass(frozen=True)
class LinkPair:
    """The two ends of the sim <-> flight-computer link (the MAVLink pair or a :class:`DirectLink`)."""

    sim: SimLinkEnd
    fc: FcLinkEnd


@dataclass(frozen=True)
class FlightComputer:
    """The flight-control side: an estimator and the controller that flies on its estimates.

    The controller is made from the truth at the end of the air start (where
    the turn begins depends on where the air start ended); it holds the
    vehicle's trim command until ``engage_s`` after the air start.
    """

    estimator: Estimator
    make_controller: Callable[[TruthState], Controller]
    engage_s: float = 0.0


@dataclass
class FlownRun:
    """What :func:`fly` recorded, before any evaluation. Series are dicts of equal-length arrays.

    ``truth``: the vehicle's truth (angles in deg, heading wrapped) and what
    the controller flew to (:data:`_REF_COLUMNS`); ``estimate``: the
    estimator's output (heading wrapped); ``sensors``: the samples sent and
    whether each tick reached the FC (``received``).
    """

    status: ExitStatus
    message: str
    truth: dict[str, np.ndarray]
    estimate: dict[str, np.ndarray]
    sensors: dict[str, np.ndarray]
    frames: list[SensorFrame]  # what the estimator got, tick by tick (for the offline reconstruction)
    link_stats: dict[str, Any]
    air_start: AirStart
    trim_bank_deg: float
    turn_start_s: float  # the controller's (nan without a plan)
    dt_s: float
    airstart_wall_s: float
    loop_wall_s: float
    fc_process: bool
    controller: Controller | None = field(default=None, repr=False)
    # the estimator that ran in this process (a forked FC node's copy never runs): the offline reconstruction
    # takes its first pass from it when it qualifies (harness.sim.smoother.reconstruct, ``online=``)
    estimator: Estimator | None = field(default=None, repr=False)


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

    def send_command(self, t_s: float, collective: float, lateral: float, longitudinal: float, pedal: float) -> None:
        """:meth:`send_actuators` of the command of these four values (the flight computer's one path)."""
        self._cmd = ActuatorCommand(collective, lateral, longitudinal, pedal)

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


class _TruthSeries(_Series):
    """:class:`_Series` of :data:`_TRUTH_COLUMNS` whose rows leave out the true Euler roll rate: ``out()``
    computes that column from the recorded bank, pitch and body rates at the end of the run (one compiled
    pass, :mod:`harness.sim.loop_kernel`: the same operations and bits as the per-step ``math`` call, which
    with its three floats out of each array cost the loop ~0.8 us a step)."""

    _PHI_DOT = [k for k, _ in _TRUTH_COLUMNS].index("phi_dot_deg_s")

    def __init__(self) -> None:
        super().__init__(_TRUTH_COLUMNS)

    def out(self, n_rows: int | None = None) -> dict[str, np.ndarray]:
        rows = self.rows[:n_rows]
        j = self._PHI_DOT
        raw = np.array(rows, dtype=float).reshape(len(rows), len(self.keys) - 1)
        m = np.empty((len(rows), len(self.keys)))
        m[:, :j], m[:, j + 1:] = raw[:, :j], raw[:, j:]
        if rows:
            from .loop_kernel import euler_roll_rate  # numba: imported when a run's series are made

            m[:, j] = euler_roll_rate(np.ascontiguousarray(raw[:, 4:7]), np.ascontiguousarray(raw[:, 7:10]))
        m *= self.scale
        return {k: m[:, i].copy() for i, k in enumerate(self.keys)}


# ----------------------------------------------------------------------------- the flight-control node
class _RowArray:
    """:class:`_Series`'s record in a preallocated array: row ``k`` is written in place (by the controller's
    kernel on the flight computer's one-path tick, else by :meth:`row`); ``out()`` as :class:`_Series`'s."""

    def __init__(self, columns: tuple[tuple[str, float], ...], capacity: int) -> None:
        self.keys = tuple(k for k, _ in columns)
        self.scale = np.array([f for _, f in columns])
        self.arr = np.empty((capacity, len(self.keys)))
        self.n = 0  # rows recorded

    def row(self, values: tuple[float, ...]) -> None:
        self.arr[self.n] = values
        self.n += 1

    def pad(self, n_rows: int) -> None:
        """NaN rows up to ``n_rows``."""
        if n_rows > len(self.arr):
            self.arr = np.concatenate((self.arr, np.empty((n_rows - len(self.arr), len(self.keys)))))
        self.arr[self.n:n_rows] = math.nan
        self.n = max(self.n, n_rows)

    def out(self, n_rows: int | None = None) -> dict[str, np.ndarray]:
        m = self.arr[:self.n][:n_rows] * self.scale
        return {k: m[:, j].copy() for j, k in enumerate(self.keys)}


class FcNode:
    """The flight-control node's side of one control step, and what it saw.

    :meth:`step` receives tick ``k``, runs the filter, computes the command
    from the *estimate* (the hold command until ``t_engage``), answers, and
    records the estimate, the reference the controller flew to and whether
    the tick carried a sample. The same object runs inline (one process) or
    forked (:mod:`harness.sim.fc_node`), whose records come back via
    :meth:`payload` / :meth:`absorb`.

    One path: with the compiled filter (:class:`OnlineEstimator`) and a :class:`TurnController`, an engaged tick
    is the filter's kernel (:meth:`OnlineEstimator.update_array`) and the controller's
    (:meth:`TurnController.command_array`), which writes the tick's records in place: no ``EstimateState``,
    ``ActuatorCommand`` or ``ControlReference`` is made, the same numbers are recorded (tested). Other parts,
    and the ticks before ``t_engage``, go through the protocol's calls.
    """

    def __init__(self, link: FcLinkEnd, estimator: Estimator, controller: Controller,
                 hold: ActuatorCommand, t_engage_s: float, n_steps: int = 0) -> None:
        self.link, self.estimator, self.controller = link, estimator, controller
        self.hold, self.t_engage_s = hold, t_engage_s
        self.frames: list[SensorFrame] = []  # what the filter got, for the offline reconstruction
        self.est = _RowArray(_EST_COLUMNS, max(n_steps, 1))
        self.ref = _RowArray(_REF_COLUMNS, max(n_steps, 1))
        self.received: list[bool] = []
        self.last_imu: SensorFrame | None = None
        self.link_stats: dict[str, Any] | None = None  # set by absorb (the child's counters)
        self._one_path = _one_path(estimator, controller, link)

    def step(self, k: int, fallback: SensorFrame | None = None) -> None:
        """One tick. A tick without a sample coasts on the last IMU sample (``fallback``, else level at rest,
        before the first one)."""
        link = self.link
        _, t_fc, rx = link.recv_step()
        received = rx is not None
        if rx is None:  # lost on the link: coast on the last IMU sample, no aiding
            base = self.last_imu or fallback or _AT_REST
            rx = SensorFrame(t_s=t_fc, gyro_rps=base.gyro_rps, accel_mps2=base.accel_mps2)
        elif abs(rx.t_s - t_fc) > 1e-9:  # delayed sample: processed at the time it arrives
            rx = replace(rx, t_s=t_fc)
        self.last_imu = rx
        self.frames.append(rx)
        est_rec, ref_rec = self.est, self.ref
        i = est_rec.n
        if i == len(est_rec.arr):  # more ticks than the node was made for (a test's node): room for more
            est_rec.pad(2 * i)
            ref_rec.pad(2 * i)
            est_rec.n = ref_rec.n = i
        engaged = t_fc >= self.t_engage_s
        estimator, controller = self.estimator, self.controller
        if engaged and self._one_path and estimator._ref is None:  # (see the class docstring)
            r = controller.command_array(rx.t_s, estimator.update_array(rx), est_rec.arr, ref_rec.arr, i)
            link.send_command(t_fc, r[0], r[1], r[2], r[3])
            est_rec.n = ref_rec.n = i + 1
            self.received.append(received)
            return
        est = estimator.update(rx)
        link.send_actuators(k, t_fc, controller.command(est) if engaged else self.hold)
        # -- record tick k (after the answer: in the forked node this is off the critical path)
        ref = controller.reference_at(t_fc, engaged)
        ref_rec.row((ref.tau_s, ref.plan_phi_rad, ref.plan_psi_rad, ref.ref_n_m, ref.ref_e_m, ref.bank_cmd_rad))
        est_rec.row((est.t_s, *est.p_ned_m.tolist(), *est.euler_rad.tolist(), est.phi_dot_rps,  # _EST_COLUMNS
                     est.airspeed_mps, est.ay_mps2, *est.v_ned_mps.tolist()))
        self.received.append(received)

    def payload(self, status: str | None, message: str | None, error: str | None) -> dict[str, Any]:
        """What the forked node sends back when it ends."""
        return {"status": status, "message": message, "error": error, "frames": self.frames,
                "est": self.est.arr[:self.est.n], "ref": self.ref.arr[:self.ref.n], "received": self.received,
                "stats": self.link.stats.as_dict()}

    def absorb(self, payload: dict[str, Any]) -> None:
        """Take over the records of the forked node (replacing this copy's, which never ran)."""
        self.frames, self.received = payload["frames"], payload["received"]
        for rec, arr in ((self.est, payload["est"]), (self.ref, payload["ref"])):
            rec.arr, rec.n = arr, len(arr)
        self.link_stats = payload["stats"]

    def pad(self, n_rows: int) -> None:
        """NaN rows up to ``n_rows`` (the forked node died without sending its records)."""
        for series in (self.est, self.ref):
            series.pad(n_rows)
        self.received.extend([False] * (n_rows - len(self.received)))

    def stats_dict(self) -> dict[str, Any]:
        return self.link_stats if self.link_stats is not None else self.link.stats.as_dict()


def _one_path(estimator: Estimator, controller: Controller, link: FcLinkEnd) -> bool:
    """Whether :class:`FcNode` takes the one path: the compiled filter, the turn controller and a link end that
    sends a command from its four values (its class defines ``send_command``, which :meth:`FcNode.step` then calls
    instead of ``send_actuators``: a wrapper that forwards other names to a link end does not qualify)."""
    from .control import TurnController
    from .estimator import OnlineEstimator

    return (type(estimator) is OnlineEstimator and type(controller) is TurnController
            and hasattr(type(link), "send_command"))


_AT_REST = SensorFrame(t_s=0.0, gyro_rps=np.zeros(3), accel_mps2=np.array([0.0, 0.0, -G_MPS2]))


# ----------------------------------------------------------------------------- the loop
def fly(
    *,
    vehicle: Vehicle,
    sensors: Sensors,
    link: LinkPair,
    computer: FlightComputer,
    air_start: AirStart,
    control_hz: float,
    duration_s: float,
    telemetry: Telemetry | None = None,
    progress: Callable[[float], None] | None = None,
    fc_process: bool = False,
    watchdog_s: float = 2.0,
    realtime_factor: float | None = None,
) -> FlownRun:
    """Air-start ``vehicle`` and fly ``duration_s`` of closed loop at ``control_hz``; nothing is evaluated.

    ``fc_process``: run the flight-control node in its own process, in
    parallel with the sim (each command then takes effect one control step
    after the tick it answers; see :mod:`harness.sim.fc_node`). Needs a MAVLink
    link pair; ``watchdog_s`` bounds the wait for the child's records.
    ``realtime_factor``: pace the loop to the wall clock, ``factor`` sim
    seconds per wall second (1.0 = real time, so that a person can watch in a
    ground station); None flies as fast as it can.

    Never raises for a run that ends badly: divergence, ground contact, rotor
    rpm, a lost link or a diverged estimator end the run with their
    :class:`ExitStatus` and the series recorded so far. Ctrl-C (or SIGTERM,
    which the CLI turns into it) raises :class:`RunInterrupted` holding the
    run so far, status ``interrupted`` (a forked FC node is killed at once:
    its columns are NaN).
    """
    sim_link, fc_link = link.sim, link.fc
    initial = (air_start.airspeed_kt, air_start.altitude_ft, air_start.heading_deg)
    engage_s = computer.engage_s
    if realtime_factor is not None and not (realtime_factor > 0 and math.isfinite(realtime_factor)):
        raise ValueError(f"realtime_factor: expected a finite number > 0, got {realtime_factor!r}")
    if fc_process and isinstance(sim_link, DirectLink):
        raise ValueError("fc_process: the flight-control process needs the MAVLink transport, not 'direct'")
    dt = 1.0 / control_hz
    n = int(round(duration_s * control_hz)) + 1
    tr = _TruthSeries()
    se = _RowArray(_SENSOR_COLUMNS, n)
    from .sensors import SensorModel

    # the sim node's one path: the sensor model's kernel also writes the step's sensor record and HIL_SENSOR's
    # fields, which the MAVLink end packs as they are (SensorModel.sample_wire; the same frame, record and bytes)
    sample_wire = sensors.sample_wire if type(sensors) is SensorModel else None
    wire_link = getattr(type(sim_link), "takes_wire", False)
    se_arr = se.arr
    status, message = ExitStatus.COMPLETED, "turn flown to its end"
    wall_reset = time.perf_counter()
    truth = vehicle.reset(*initial)
    wall0 = time.perf_counter()  # the loop's clock starts after the air start (as the pure-JSBSim benchmark's does)
    controller = computer.make_controller(truth)
    t_first = truth.t_s
    hold = vehicle.trim_command()
    node = FcNode(fc_link, computer.estimator, controller, hold, truth.t_s + engage_s, n)
    trim_bank_deg = math.degrees(vehicle.trim_bank_rad)
    child = None
    if fc_process:
        from .fc_node import FcProcess

        child = FcProcess(node, n, watchdog_s)
    applied = hold  # pipelined: the answer to the previous tick
    truth_row = tr.rows.append  # _Series.row without its call, on the hot path
    gc_was_enabled = gc.isenabled()
    gc.disable()  # the loop makes no reference cycles; the collector's passes over a large heap cost ~1-2 %
    interrupted = False
    try:
        if child is not None:
            child.start(sim_link)
        for k in range(n):
            t = truth.t_s
            if sample_wire is None:
                frame = sensors.sample(truth)
                sim_link.send_step(k, t, frame, truth)
            else:
                frame, bits, wire = sample_wire(truth, se_arr, k)
                if wire_link:
                    sim_link.send_step(k, t, frame, truth, wire, bits)
                else:
                    sim_link.send_step(k, t, frame, truth)
            if child is None:  # the FC node's turn, then its answer applies over this step
                node.step(k, frame)
                if controller.finished:  # nothing more to fly: the run ends before this step is recorded
                    message = "the controller finished its flight"
                    break
                applied = sim_link.wait_actuators(k)
            elif k > 0:  # the child answered tick k - 1 while JSBSim ran and tick k was made: that answer flies step k
                applied = sim_link.wait_actuators(k - 1)
            if telemetry is not None:
                telemetry.update(t, truth)
            if realtime_factor is not None:  # sleep until the wall clock catches up with sim time
                ahead_s = (t - t_first) / realtime_factor - (time.perf_counter() - wall0)
                if ahead_s > 0.0:
                    time.sleep(ahead_s)
            # -- record step k (truth at t, the command applied over [t, t + dt], the sample sent at t)
            truth_row((  # raw values, in the order of _TRUTH_COLUMNS without phi_dot_deg_s (_TruthSeries.out adds it)
                t, *truth.p_ned_m.tolist(), *truth.euler_rad.tolist(), *truth.omega_b_rps.tolist(), truth.beta_rad,
                truth.alt_msl_m, truth.airspeed_mps, truth.rotor_rpm, applied.collective, applied.lateral,
                applied.longitudinal, applied.pedal,
            ))
            if sample_wire is None:
                gps = frame.gps_p_ned_m
                se.row((  # _SENSOR_COLUMNS
                    t, *frame.gyro_rps.tolist(), *frame.accel_mps2.tolist(), *(_NAN3 if gps is None else gps.tolist()),
                    math.nan if frame.baro_alt_m is None else frame.baro_alt_m,
                    math.nan if frame.airspeed_mps is None else frame.airspeed_mps,
                ))
            else:  # (row k written by the sensors' kernel)
                se.n = k + 1
            if progress is not None and k % int(control_hz) == 0:
                progress(t)
            if k == n - 1:
                break
            truth = vehicle.step(applied, dt)
    except SimulationDiverged as exc:  # includes EstimatorDiverged
        status, message = exc.status, str(exc)
    except LinkTimeout as exc:  # includes PeerStopped (the FC process ended early: it says why below)
        status, message = ExitStatus.LINK_LOST, str(exc)
    except KeyboardInterrupt:  # stop within the step, keep the run so far
        interrupted = True
        status, message = ExitStatus.INTERRUPTED, "interrupted (Ctrl-C or SIGTERM); the run so far is kept"
        if child is not None:
            child.kill()
            node.pad(len(tr.rows))
    except BaseException:  # a bug: do not leave the FC process behind
        if child is not None:
            child.kill()
        raise
    finally:
        if gc_was_enabled:
            gc.enable()
    wall = time.perf_counter() - wall0
    if child is not None and not interrupted:
        fc_status, fc_message = child.finish()
        if fc_status is not None and status in (ExitStatus.COMPLETED, ExitStatus.LINK_LOST):
            status, message = ExitStatus(fc_status), fc_message or ""
    # rows the sim and the FC both recorded (a run that ended mid-step leaves one side a row ahead)
    n_rows = min(len(tr.rows), node.ref.n)
    sensors_s = se.out(n_rows)
    sensors_s["received"] = np.array(node.received[:n_rows], dtype=float)
    flown = FlownRun(status=status, message=message, truth={**tr.out(n_rows), **node.ref.out(n_rows)},
                     estimate=node.est.out(n_rows), sensors=sensors_s, frames=node.frames,
                     link_stats=_link_stats(sim_link, node, telemetry), air_start=air_start,
                     trim_bank_deg=trim_bank_deg, turn_start_s=controller.turn_start_s, dt_s=dt,
                     airstart_wall_s=wall0 - wall_reset, loop_wall_s=wall, fc_process=fc_process,
                     controller=controller, estimator=None if fc_process else node.estimator)
    if interrupted:
        raise RunInterrupted(flown)
    return flown


def _link_stats(sim_link: SimLinkEnd, node: FcNode, gcs: Telemetry | None) -> dict[str, Any]:
    out: dict[str, Any] = {"sim": sim_link.stats.as_dict(), "fc": node.stats_dict()}
    if gcs is not None and hasattr(gcs, "stats"):
        s = gcs.stats
        out["gcs"] = s.as_dict() if hasattr(s, "as_dict") else dict(s)
    return out



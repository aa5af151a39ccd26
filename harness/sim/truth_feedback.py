"""Truth feedback as parts of the one loop: sensors that pass the truth on, an estimator that hands it over.

With :class:`TruthSensors`, a :class:`harness.sim.loop.DirectLink` and
:class:`TruthEstimator`, the controller flies on the vehicle's truth (no
noise, no filter): the controller's acceptance tests (:func:`fly_on_truth`)
and the pilot model (:mod:`harness.pilot`) fly this way, through the same
:func:`harness.sim.loop.fly` as a production run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner import Trajectory
from planner.kinematics import euler_roll_rate
from planner.units import KT_TO_MPS

from .control import ControlGains, TurnController, TurnDiagnostics, load_gains
from .evaluation import evaluate
from .loop import AirStart, DirectLink, FlightComputer, LinkPair, fly
from .types import (ActuatorCommand, Controller, ControlReference, EstimateState, RunResult, SensorFrame, TruthState,
                    Vehicle)


@dataclass(slots=True)
class TruthFrame(SensorFrame):
    """A sensor frame that carries the truth it was made from (IMU fields = true rates and specific force)."""

    truth: TruthState | None = None


class TruthSensors:
    """Sensors without noise, rates or latency: every tick carries the truth."""

    def sample(self, truth: TruthState) -> SensorFrame:
        return TruthFrame(t_s=truth.t_s, gyro_rps=truth.omega_b_rps, accel_mps2=truth.f_b_mps2, truth=truth)


def perfect_estimate(truth: TruthState) -> EstimateState:
    """Truth mapped onto an estimate (no noise): phi_dot from Euler kinematics, ay from ``f_b[1]``; the
    truth itself rides along (``EstimateState.truth``)."""
    phi, theta, _ = (float(a) for a in truth.euler_rad)
    p, q, r = (float(a) for a in truth.omega_b_rps)
    return EstimateState(t_s=truth.t_s, p_ned_m=np.array(truth.p_ned_m, dtype=float),
                         v_ned_mps=np.array(truth.v_ned_mps, dtype=float), euler_rad=np.array(truth.euler_rad, dtype=float),
                         omega_b_rps=np.array(truth.omega_b_rps, dtype=float),
                         phi_dot_rps=euler_roll_rate(p, q, r, phi, theta),
                         airspeed_mps=float(truth.airspeed_mps), ay_mps2=float(truth.f_b_mps2[1]), truth=truth)


class TruthEstimator:
    """The estimator of a truth-feedback flight computer: the truth of each :class:`TruthFrame`."""

    def update(self, frame: SensorFrame) -> EstimateState:
        truth = getattr(frame, "truth", None)
        if truth is None:
            raise TypeError("TruthEstimator needs TruthFrame samples (TruthSensors over a DirectLink)")
        return perfect_estimate(truth)


class DiagnosticsLog:
    """A controller part that keeps every :class:`TurnDiagnostics` of the :class:`TurnController` it wraps."""

    def __init__(self, controller: TurnController) -> None:
        self.inner = controller
        self.turn_start_s = controller.turn_start_s
        self.log: list[TurnDiagnostics] = []

    def command(self, est: EstimateState) -> ActuatorCommand:
        cmd = self.inner.command(est)
        assert self.inner.diagnostics is not None
        self.log.append(self.inner.diagnostics)
        return cmd

    def reference_at(self, t_s: float, engaged: bool) -> ControlReference:
        return self.inner.reference_at(t_s, engaged)

    @property
    def finished(self) -> bool:
        return self.inner.finished


def fly_on_truth(plan: Trajectory, vehicle: Vehicle | None = None, controller: Controller | None = None,
                 control_hz: float = 50.0, lead_in_s: float = 5.0, lead_out_s: float = 8.0,
                 airspeed_kt: float | None = None, altitude_ft: float = 1000.0,
                 gains: ControlGains | None = None) -> RunResult:
    """Air-start ``vehicle`` and fly ``plan`` on truth feedback through :func:`harness.sim.loop.fly`.

    The controller's acceptance run: the vehicle (default: the default
    profile's) is reset at the plan's initial speed (or ``airspeed_kt``),
    ``altitude_ft`` and initial heading; the turn starts ``lead_in_s`` later,
    on the straight line ahead; ``round((lead_in + plan + lead_out) * control_hz)``
    steps are recorded. When ``controller`` is None a :class:`TurnController`
    is built from ``gains`` (default: the profile's), and its wind estimate
    per step is added to the truth series (``wind_n_mps``, ``wind_e_mps``).
    Returns the evaluated run (no reconstruction); its acceptance metrics are
    :func:`harness.sim.evaluation.turn_metrics` of ``result.truth``.
    """
    from .jsbsim_vehicle import JsbsimVehicle

    vehicle = vehicle if vehicle is not None else JsbsimVehicle()
    v0_kt = float(plan.v[0] / KT_TO_MPS) if airspeed_kt is None else float(airspeed_kt)
    psi0 = float(plan.psi[0])
    logged: list[DiagnosticsLog] = []

    def make_controller(truth0: TruthState) -> Controller:
        if controller is not None:
            return controller
        v = v0_kt * KT_TO_MPS
        origin = truth0.p_ned_m[:2] + v * lead_in_s * np.array([math.cos(psi0), math.sin(psi0)])
        log = DiagnosticsLog(TurnController(plan, gains or load_gains(), vehicle.trim_bank_rad, truth0.t_s + lead_in_s,
                                            origin, altitude_ref_m=-truth0.p_ned_m[2], airspeed_ref_mps=v,
                                            trim_ay_mps2=vehicle.trim_ay_mps2))
        logged.append(log)
        return log

    n_steps = int(round((lead_in_s + float(plan.t[-1] - plan.t[0]) + lead_out_s) * control_hz))
    link = DirectLink()
    flown = fly(vehicle=vehicle, sensors=TruthSensors(), link=LinkPair(link, link),
                computer=FlightComputer(TruthEstimator(), make_controller),
                air_start=AirStart(v0_kt, altitude_ft, math.degrees(psi0)), control_hz=control_hz,
                duration_s=(n_steps - 1) / control_hz)
    result = evaluate(flown, plan, None)
    if logged:
        n = result.truth["t_s"].size
        for key in ("wind_n_mps", "wind_e_mps"):
            result.truth[key] = np.array([getattr(d, key) for d in logged[0].log[:n]])
    return result

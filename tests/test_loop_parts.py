"""The loop is handed its parts: fly it with a stand-in of every role (no JSBSim, no MAVLink, no filter)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.sim.loop import AirStart, DirectLink, FlightComputer, LinkPair, fly
from harness.sim.truth_feedback import TruthEstimator, TruthSensors
from harness.sim.types import (ActuatorCommand, Controller, ControlReference, EstimateState, ExitStatus, Sensors,
                           Telemetry, TruthState, Vehicle)
from planner.geodesy import GeoOrigin
from planner.units import FT_TO_M, G_MPS2, KT_TO_MPS

ROLL_RATE_PER_UNIT_RPS = math.radians(15.0)


class KinematicVehicle:
    """A coordinated point mass: lateral stick commands roll rate, the turn rate follows the bank."""

    trim_bank_rad = 0.0
    trim_ay_mps2 = 0.0

    def __init__(self) -> None:
        self.geodetic_origin = GeoOrigin(10.0, 20.0, 0.0)
        self.t = self.n = self.e = self.psi = self.phi = 0.0
        self.v = self.h = 0.0

    def reset(self, airspeed_kt: float, altitude_ft: float, heading_deg: float) -> TruthState:
        self.v, self.h, self.psi = airspeed_kt * KT_TO_MPS, altitude_ft * FT_TO_M, math.radians(heading_deg)
        return self._truth(0.0)

    def trim_command(self) -> ActuatorCommand:
        return ActuatorCommand(0.0, 0.0, 0.0, 0.0)

    def step(self, cmd: ActuatorCommand, dt_s: float) -> TruthState:
        p = cmd.lateral * ROLL_RATE_PER_UNIT_RPS
        self.phi += p * dt_s
        psi_dot = G_MPS2 * math.tan(self.phi) / self.v
        self.psi += psi_dot * dt_s
        self.n += self.v * math.cos(self.psi) * dt_s
        self.e += self.v * math.sin(self.psi) * dt_s
        self.t += dt_s
        return self._truth(p)

    def _truth(self, p: float) -> TruthState:
        r = G_MPS2 * math.tan(self.phi) / self.v * math.cos(self.phi)
        lat, lon, _ = self.geodetic_origin.ned_to_geodetic(np.array([self.n, self.e, -self.h]))
        return TruthState(t_s=self.t, p_ned_m=np.array([self.n, self.e, -self.h]),
                          v_ned_mps=np.array([self.v * math.cos(self.psi), self.v * math.sin(self.psi), 0.0]),
                          euler_rad=np.array([self.phi, 0.0, math.atan2(math.sin(self.psi), math.cos(self.psi))]),
                          omega_b_rps=np.array([p, 0.0, r]), f_b_mps2=np.array([0.0, 0.0, -G_MPS2]),
                          airspeed_mps=self.v, beta_rad=0.0, alt_msl_m=self.h, agl_m=self.h, lat_deg=lat, lon_deg=lon,
                          rotor_rpm=320.0)


class BankHold:
    """Rolls to ``bank_rad`` and holds it; finished after ``stop_s``."""

    turn_start_s = 0.0

    def __init__(self, bank_rad: float, stop_s: float) -> None:
        self.bank_rad, self.stop_s, self.t = bank_rad, stop_s, 0.0

    def command(self, est: EstimateState) -> ActuatorCommand:
        self.t = est.t_s
        lat = max(-1.0, min(1.0, 2.0 * (self.bank_rad - float(est.euler_rad[0])) / ROLL_RATE_PER_UNIT_RPS))
        return ActuatorCommand(0.0, lat, 0.0, 0.0)

    def reference_at(self, t_s: float, engaged: bool) -> ControlReference:
        return ControlReference(t_s, self.bank_rad, math.nan, math.nan, math.nan, math.nan if not engaged else 0.0)

    @property
    def finished(self) -> bool:
        return self.t >= self.stop_s - 1e-9


class CountingTelemetry:
    def __init__(self) -> None:
        self.times: list[float] = []
        self.closed = False

    def update(self, t_s: float, state: TruthState) -> None:
        self.times.append(t_s)

    def close(self) -> None:
        self.closed = True


def _fly(stop_s: float = math.inf, engage_s: float = 0.0):
    vehicle, telemetry, link = KinematicVehicle(), CountingTelemetry(), DirectLink()
    # the stand-ins fill the roles the loop's annotations name
    roles: list[tuple[object, type]] = [(vehicle, Vehicle), (TruthSensors(), Sensors), (telemetry, Telemetry),
                                        (BankHold(0.3, stop_s), Controller)]
    for part, role in roles:
        missing = [n for n in role.__annotations__ if not hasattr(part, n)] + \
                  [n for n in dir(role) if not n.startswith("_") and not hasattr(part, n)]
        assert not missing, (type(part).__name__, role.__name__, missing)
    flown = fly(vehicle=vehicle, sensors=TruthSensors(), link=LinkPair(link, link),
                computer=FlightComputer(TruthEstimator(), lambda truth0: BankHold(0.3, stop_s), engage_s),
                air_start=AirStart(70.0, 1000.0, 0.0), control_hz=50.0, duration_s=20.0, telemetry=telemetry)
    return flown, telemetry


def test_stand_in_parts_fly_a_steady_turn():
    flown, telemetry = _fly()
    assert flown.status is ExitStatus.COMPLETED
    tr = flown.truth
    assert tr["t_s"].size == 1001 and len(telemetry.times) == 1001
    assert tr["phi_deg"][-1] == pytest.approx(math.degrees(0.3), abs=0.05)
    # coordinated turn rate at that bank: psi_dot = g tan(phi) / V
    rate = np.gradient(np.unwrap(np.radians(tr["psi_deg"])), tr["t_s"])[-100:]
    assert np.mean(rate) == pytest.approx(G_MPS2 * math.tan(0.3) / (70 * KT_TO_MPS), rel=1e-3)
    assert np.all(flown.sensors["received"] == 1.0)
    assert flown.link_stats["sim"] == {"transport": "direct"}


def test_engage_holds_trim_then_a_finished_controller_ends_the_run():
    flown, telemetry = _fly(stop_s=5.0, engage_s=2.0)
    tr = flown.truth
    assert flown.status is ExitStatus.COMPLETED and "finished" in flown.message
    assert tr["t_s"][-1] == pytest.approx(4.98)  # the tick at 5 s ends the run before it is recorded
    hold = tr["t_s"] < 2.0
    assert np.all(tr["phi_deg"][hold] == 0.0) and np.all(np.isnan(tr["bank_cmd_deg"][hold]))
    assert tr["phi_deg"][-1] > 10.0
    assert len(telemetry.times) == tr["t_s"].size


def test_a_run_interrupted_in_its_first_step_is_kept_and_recorded(tmp_path, monkeypatch):
    """Ctrl-C before the first row (the test_signals SIGTERM case when the signal lands that early): the run is
    kept with no rows, and its recording is written (it once failed on numpy's reshape of a size-0 array)."""
    from harness.sim.flight import FlightConfig, run_flight, write_recording
    from harness.sim.sensors import SensorModel
    from harness.sim.types import RunInterrupted

    def interrupted(self, truth, *rec):
        raise KeyboardInterrupt

    monkeypatch.setattr(SensorModel, "sample", interrupted)
    monkeypatch.setattr(SensorModel, "sample_wire", interrupted)  # (the loop's one path)
    with pytest.raises(RunInterrupted) as info:
        run_flight(FlightConfig(heading_change_deg=30.0), transport="direct")
    result = info.value.result
    assert result is not None and result.status == ExitStatus.INTERRUPTED and len(result.truth["t_s"]) == 0
    rrd = tmp_path / "first_step.rrd"
    write_recording(result, rrd)
    assert rrd.stat().st_size > 0


def test_control_sensor_and_recorder_kernels_come_from_the_disk_cache_in_a_new_process():
    """numba's on-disk cache: after a first process (which compiles them if no cache is there), a second
    process's warm-up loads the controller's, the sensors' and the recorder's kernels and compiles none, and a
    default flight after it (its controller, sensors and records) compiles nothing more."""
    import subprocess
    import sys

    code = ("from harness.sim import flight, control_kernel as c, sensors_kernel as s, loop_kernel as l\n"
            "flight.warm_up_kernels()\n"
            "ks = (c.command, c.command_array, s.sample, s.sample_wire, l.euler_roll_rate)\n"
            "def counts():\n"
            "    return [sum(sum(k.stats.cache_misses.values()) for k in ks),"
            " sum(sum(k.stats.cache_hits.values()) for k in ks), sum(len(k.signatures) for k in ks)]\n"
            "before = counts()\n"
            "r = flight.run_flight(flight.FlightConfig(), transport='direct')\n"
            "assert r.ok, r.message\n"
            "print(*before, *counts())")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600) for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr[-2000:]
    assert runs[1].stdout.split() == ["0", "5", "5", "0", "5", "5"], runs[1].stdout  # all five from the cache, once

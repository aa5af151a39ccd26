"""Evaluation of a flown run: offline reconstruction, tracking errors, metrics -> :class:`RunResult`.

Separate from the loop (:func:`harness.sim.loop.fly` records, this judges). The
offline RTS smoother reconstructs the flown trajectory from the sensor frames
the FC received; the flown ``upsilon`` comes from that reconstruction, not
from the truth, smoothed as the demonstrations are
(:func:`tuning.postprocess.smoothed_upsilon`) so that flown and demonstrated
turns are compared like for like. The raw max-min of the reconstructed roll
rate is reported too (``upsilon_reconstructed_deg_s``).

Errors for the scenario corridors are computed on the *truth* (safety is about
what the aircraft did) against the controller's reference at the same time.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from planner import Trajectory
from tuning.postprocess import smoothed_upsilon

from .estimator import OnlineEstimator
from .smoother import reconstruct
from .loop import FlownRun
from .sensors import SensorConfig
from .types import RunResult, SimulationDiverged

UPSILON_WINDOW_BEFORE_S = 1.0
UPSILON_WINDOW_AFTER_S = 3.0
FLOWN_TURN_MARGIN_S = 4.0
ESTIMATOR_SETTLE_S = 3.0


def evaluate(flown: FlownRun, plan: Trajectory, sensor_config: SensorConfig | None) -> RunResult:
    """The :class:`RunResult` of a flown run of ``plan``: tracking errors, reconstruction, metrics.

    ``sensor_config``: the noise model the reconstruction assumes (None: no
    reconstruction, e.g. for a run on truth feedback).
    """
    a = flown.air_start
    truth_s = dict(flown.truth)
    _truth_errors(truth_s, flown.trim_bank_deg, a.altitude_ft, a.airspeed_kt, plan.duration)
    est_s = dict(flown.estimate)
    if est_s["psi_deg"].size:
        est_s["psi_deg"] = np.degrees(np.unwrap(np.radians(est_s["psi_deg"])))
    message = flown.message
    result = RunResult(status=flown.status, message=message.splitlines()[0] if message else "", plan=plan,
                       truth=truth_s, estimate=est_s, sensors=flown.sensors, link_stats=flown.link_stats)
    wall = flown.loop_wall_s
    result.metrics["sim_time_s"] = float(truth_s["t_s"][-1]) if truth_s["t_s"].size else 0.0
    result.metrics["airstart_wall_s"] = flown.airstart_wall_s
    result.metrics["loop_wall_s"] = wall
    result.metrics["real_time_factor"] = result.metrics["sim_time_s"] / wall if wall > 0 else math.nan
    t_rec = time.perf_counter()
    frames = flown.frames
    if sensor_config is not None and len(frames) > 10:
        try:
            online = flown.estimator if isinstance(flown.estimator, OnlineEstimator) else None
            result.reconstructed = reconstruct(frames, sensor_config, flown.dt_s, online=online)
        except SimulationDiverged as exc:
            result.metrics["reconstruction_error"] = str(exc).splitlines()[0]
    result.metrics["reconstruct_wall_s"] = time.perf_counter() - t_rec
    result.metrics["plan_t0_s"] = flown.turn_start_s
    result.metrics.update(compute_metrics(result, flown.turn_start_s, (a.airspeed_kt, a.altitude_ft, a.heading_deg)))
    result.metrics["exit_status"] = flown.status.value
    result.metrics["fc_process"] = flown.fc_process  # True: each command applied one control step after its tick
    return result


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


def turn_metrics(series: dict[str, np.ndarray], altitude_ft: float, airspeed_kt: float,
                 heading_change_deg: float) -> dict[str, float]:
    """The controller's acceptance metrics of a run's truth series (bank judged relative to the trim bank).

    Bank error = (phi - trim_bank) - plan phi over the turn and lead-out; the
    heading change is the final heading minus the heading at turn entry.
    """
    m = series["tau_s"] >= 0.0
    trim = series["trim_bank_deg"][0]
    e_bank = (series["phi_deg"] - trim - series["plan_phi_deg"])[m]
    beta = series["beta_deg"][m]
    i0 = int(np.argmax(m))
    dpsi = series["psi_deg"][-1] - series["psi_deg"][i0]
    return {
        "bank_err_rms_deg": float(np.sqrt(np.mean(e_bank ** 2))),
        "bank_err_max_deg": float(np.max(np.abs(e_bank))),
        "beta_rms_deg": float(np.sqrt(np.mean(beta ** 2))),
        "beta_max_deg": float(np.max(np.abs(beta))),
        "alt_err_max_ft": float(np.max(np.abs(series["alt_ft"] - altitude_ft))),
        "airspeed_err_max_kt": float(np.max(np.abs(series["airspeed_kt"] - airspeed_kt))),
        "heading_change_deg": float(dpsi),
        "heading_err_deg": float(dpsi - heading_change_deg),
        "cross_track_max_m": float(np.max(np.abs(series["cross_track_m"][m]))),
    }



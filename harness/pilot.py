"""A human-like pilot model flying the JSBSim AH-1S through turns, and the bundled demonstration logs.

The pilot is deliberately NOT :class:`harness.control.TurnController`: it has
no plan, no cross-track guidance and no integrator on sideslip. It sees the
aircraft through a delay line (reaction delay ~0.2-0.4 s) and flies each turn
from a bank-angle *intent*:

* roll-in: a minimum-jerk bank profile from wings-level to the turn's peak
  bank, at the turn's chosen peak roll rate (``s = 10 u^3 - 15 u^4 + 6 u^5``,
  peak rate ``1.875 * bank / duration``); lateral cyclic (a roll-rate command,
  ~15.5 deg/s per unit) = profile rate + a proportional bank correction;
* hold: constant bank until the heading still to go falls below the heading
  the roll-out will take, as the pilot judges it from the turn rate he sees
  (``anticipation * psi_dot * T_out / 2``, the anticipation factor drawn per
  turn, so roll-outs are early or late by a few degrees);
* roll-out: a minimum-jerk profile back to wings-level, then a gentle heading
  hold (bank proportional to heading error, limited to ~1 deg) that takes out
  the residual;
* re-bank (some turns): mid-turn the bank is eased off to ~35 % of the peak
  and put back, giving a turn with two bank peaks;
* pedal: an under-applied (50-75 %), lagged (0.8-1.4 s) feed-forward of the
  coordinated yaw rate from the bank he sees, an over-eager pedal "with the
  stick" during roll-in/out (about twice what would cancel the AH-1S's own
  roll-in sideslip) and a weak sideslip ("ball") correction, so sideslip
  reaches a degree or two in roll-in and roll-out;
* collective and longitudinal cyclic: low-gain altitude and airspeed holds on
  targets that wander (slow Ornstein-Uhlenbeck walks), a partial load-factor
  collective and a partial aft-stick in the turn, so height and speed sag
  and recover;
* stick tremor: small band-limited noise on every control.

:func:`generate_demo_logs` flies seeded flights with this pilot and writes
them as ground-station telemetry ``.tlog`` files (HEARTBEAT with
``MAV_TYPE_HELICOPTER`` 1 Hz, ATTITUDE 25 Hz, GLOBAL_POSITION_INT 10 Hz,
VFR_HUD 5 Hz), time-stamped from SIM time plus a fixed epoch so that
regeneration is byte-identical, plus ``manifest.json`` (seed, settings, the
intended and flown turns). Angles in the code are radians unless the name
says ``_deg``; bank is judged relative to the trim bank (~-1.5 deg).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from aircraft import DEFAULT_AIRCRAFT, ProfileError, profile_table
from harness.jsbsim_vehicle import JsbsimVehicle
from harness.mavlink_adapter import GeoOrigin, encode_gcs_state, encode_heartbeat
from harness.mavlink_link import TlogWriter
from harness.types import ActuatorCommand, ControlReference, EstimateState, ExitStatus, SimulationDiverged, TruthState
from planner.units import FT_TO_M, G_MPS2, KT_TO_MPS

DEFAULT_EPOCH_UNIX_S = 1717232400.0  # 2024-06-01T09:00:00Z; tlog time = epoch + flight offset + sim time
MANIFEST_NAME = "manifest.json"


def min_jerk(u: float) -> tuple[float, float]:
    """Minimum-jerk blend ``s(u)`` and ``ds/du`` for ``u`` in [0, 1] (clipped)."""
    u = min(max(u, 0.0), 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u), 30.0 * u * u * (1.0 - u) ** 2


@dataclass(frozen=True)
class PilotGains:
    """The aircraft's side of the pilot model: ``[pilot]`` of its profile (see ``aircraft/ah1s.toml``)."""

    roll_rate_per_unit_deg_s: float  # lateral cyclic is a roll-rate command
    pedal_per_yaw_rate_deg_s: float  # steady pedal per deg/s of turn yaw rate
    collective_per_g: float  # collective per extra g of load factor
    pitch_comp_per_rad_s: float  # aft stick per rad/s of turn pitch rate

    @classmethod
    def load(cls, aircraft: str | Path = DEFAULT_AIRCRAFT) -> "PilotGains":
        """``[pilot]`` of a profile (bundled name or TOML path); errors name the file and key."""
        path, table = profile_table(aircraft, "pilot")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(table) - set(names))
        if unknown:
            raise ProfileError(f"{path}: unknown key pilot.{unknown[0]} (expected one of {', '.join(names)})")
        for n in names:
            v = table.get(n)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ProfileError(f"{path}: pilot.{n} must be a positive number, got {v!r}")
        return cls(**{n: float(table[n]) for n in names})


@dataclass(frozen=True)
class PilotTraits:
    """One pilot's habits for a flight (drawn once per flight by :meth:`draw`)."""

    reaction_delay_s: float  # what the pilot perceives is this old
    bank_gain_per_s: float  # roll rate commanded per rad of bank error [1/s]
    heading_gain: float  # straight legs: bank [rad] per rad of heading error
    heading_bank_max_deg: float  # straight legs: bank correction limit
    pedal_fraction: float  # fraction of the coordinated-turn pedal applied
    pedal_lag_s: float  # first-order lag of the pedal
    pedal_beta_gain_per_deg: float  # pedal per deg of perceived sideslip (the ball)
    pedal_roll_per_deg_s: float  # pedal "with the stick": per deg/s of intended roll rate (a habit)
    collective_ff_fraction: float  # fraction of the load-factor collective applied in turns
    pitch_comp_fraction: float  # fraction of the turn aft stick applied
    altitude_gain_per_m: float
    climb_gain_per_mps: float
    speed_gain_per_mps: float
    speed_integral_per_m: float
    tremor_lateral: float  # stick-units standard deviation of the tremor
    tremor_longitudinal: float
    tremor_pedal: float
    tremor_collective: float
    tremor_time_s: float  # correlation time of the tremor

    @classmethod
    def draw(cls, rng: np.random.Generator) -> "PilotTraits":
        u = rng.uniform
        return cls(reaction_delay_s=round(float(u(0.2, 0.4)), 2), bank_gain_per_s=float(u(0.9, 1.4)),
                   heading_gain=float(u(0.3, 0.5)), heading_bank_max_deg=1.0,
                   pedal_fraction=float(u(0.5, 0.75)), pedal_lag_s=float(u(0.8, 1.4)),
                   pedal_beta_gain_per_deg=float(u(0.0015, 0.003)), pedal_roll_per_deg_s=float(u(0.014, 0.022)), collective_ff_fraction=float(u(0.6, 0.9)),
                   pitch_comp_fraction=float(u(0.75, 0.95)), altitude_gain_per_m=float(u(0.004, 0.007)),
                   climb_gain_per_mps=float(u(0.03, 0.05)), speed_gain_per_mps=float(u(0.02, 0.035)),
                   speed_integral_per_m=float(u(0.002, 0.004)), tremor_lateral=float(u(0.004, 0.008)),
                   tremor_longitudinal=float(u(0.003, 0.006)), tremor_pedal=float(u(0.003, 0.006)),
                   tremor_collective=float(u(0.001, 0.003)), tremor_time_s=0.15)


@dataclass(frozen=True)
class TurnStyle:
    """How the pilot means to fly one turn.

    ``heading_change_deg`` is signed (+ right). ``rebank``: ease off and re-apply
    bank mid-turn (two bank peaks). ``cut_fraction``: the log ends when this
    fraction of the heading change has been flown (0 = not cut).
    """

    heading_change_deg: float
    peak_bank_deg: float
    roll_in_rate_deg_s: float  # peak roll rate of the roll-in
    roll_out_rate_deg_s: float  # peak roll rate of the roll-out
    airspeed_kt: float
    anticipation: float  # judged roll-out lead / true lead (1 = perfect)
    straight_before_s: float  # straight leg flown before this turn
    rebank: bool = False
    cut_fraction: float = 0.0


@dataclass(frozen=True)
class FlightProfile:
    """One demonstration flight: an air start, straight legs and turns."""

    airspeed_kt: float
    altitude_ft: float
    heading_deg: float
    wind_speed_kt: float
    wind_from_deg: float
    turns: tuple[TurnStyle, ...]
    final_straight_s: float  # flown after the last turn (ignored if it is cut)


class _Ou:
    """Ornstein-Uhlenbeck walk: stationary standard deviation ``sigma``, correlation time ``tau_s``."""

    def __init__(self, rng: np.random.Generator, sigma: float, tau_s: float, dt_s: float) -> None:
        self.rng, self.a = rng, math.exp(-dt_s / tau_s)
        self.b = sigma * math.sqrt(1.0 - self.a * self.a)
        self.x = float(rng.normal(0.0, sigma))

    def step(self) -> float:
        self.x = self.a * self.x + self.b * float(self.rng.normal())
        return self.x


class HumanPilot:
    """Flies a :class:`FlightProfile` from (delayed) truth; one :meth:`command` per control step.

    ``events`` collects, per turn, the sim times and headings of roll-in,
    roll-out and the end of the roll-out (see :meth:`command`).
    """

    def __init__(self, profile: FlightProfile, traits: PilotTraits, rng: np.random.Generator, trim_bank_rad: float,
                 dt_s: float, start: TruthState, gains: PilotGains | None = None) -> None:
        self.profile, self.tr, self.rng, self.dt = profile, traits, rng, dt_s
        self.gains = gains or PilotGains.load()
        self.trim_bank = trim_bank_rad
        self._buf: deque[tuple[TruthState, float]] = deque(maxlen=max(1, int(round(traits.reaction_delay_s / dt_s))) + 1)
        self._psi_prev, self._psi_unwrapped = float(start.euler_rad[2]), float(start.euler_rad[2])
        self._hdg_wander = _Ou(rng, math.radians(1.0), 25.0, dt_s)
        self._alt_wander = _Ou(rng, 4.0 * FT_TO_M, 30.0, dt_s)
        self._spd_wander = _Ou(rng, 0.6 * KT_TO_MPS, 20.0, dt_s)
        self._tremor = [_Ou(rng, s, traits.tremor_time_s, dt_s) for s in
                        (traits.tremor_collective, traits.tremor_lateral, traits.tremor_longitudinal, traits.tremor_pedal)]
        self.alt_ref_m = float(start.alt_msl_m)
        self.psi_ref = self._psi_unwrapped
        self.spd_ref_mps = profile.airspeed_kt * KT_TO_MPS
        self._spd_cmd_mps = self.spd_ref_mps
        self._i_long = 0.0
        self._pedal = 0.0
        self._k = 0  # turn index
        self._phase = "straight"
        self._phase_t0 = 0.0
        self._phase_end = profile.turns[0].straight_before_s if profile.turns else profile.final_straight_s
        self._bank_from = self._bank_to = 0.0
        self._phase_T = 1.0
        self._rebanked = False
        self._turn: TurnStyle | None = None  # the turn being flown
        self._sign = 1.0  # +1 right, -1 left
        self._psi_entry = self._psi_final = self.psi_ref  # unwrapped headings [rad]
        self._peak = 0.0  # bank to return to after a re-bank [rad]
        self._blend_t0 = -1e9
        self.done = False
        self.events: list[dict[str, float]] = []

    # -- perception -----------------------------------------------------------
    def _perceive(self, s: TruthState) -> tuple[TruthState, float]:
        psi = float(s.euler_rad[2])
        self._psi_unwrapped += math.atan2(math.sin(psi - self._psi_prev), math.cos(psi - self._psi_prev))
        self._psi_prev = psi
        self._buf.append((s, self._psi_unwrapped))
        return self._buf[0]

    # -- bank intent ------------------------------------------------------------
    def _transition(self, t: float, to_rad: float, rate_deg_s: float, phase: str) -> None:
        cur = self._bank_now(t)[0]
        self._bank_from, self._bank_to = cur, to_rad
        self._phase_T = max(1.0, 1.875 * abs(math.degrees(to_rad - cur)) / rate_deg_s)
        self._phase, self._phase_t0 = phase, t

    def _bank_now(self, t: float) -> tuple[float, float]:
        """(bank intent relative to trim [rad], its rate [rad/s]) of the current turn phase."""
        if self._phase in ("roll_in", "roll_out", "rebank_down", "rebank_up"):
            s, ds = min_jerk((t - self._phase_t0) / self._phase_T)
            d = self._bank_to - self._bank_from
            return self._bank_from + d * s, d * ds / self._phase_T
        if self._phase in ("hold", "rebank_low"):
            return self._bank_to, 0.0
        return 0.0, 0.0

    def _schedule(self, t: float, psi_p: float, psi_dot_p: float) -> None:
        """Advance the turn state machine at sim time ``t`` from the perceived heading and its rate."""
        turns = self.profile.turns
        if self._phase == "straight":
            if self._k < len(turns):
                nxt = turns[self._k]
                # change speed early in the leg, at a human ~1 kt/s
                self.spd_ref_mps = nxt.airspeed_kt * KT_TO_MPS
            if t >= self._phase_end:
                if self._k >= len(turns):
                    self.done = True
                    return
                ts = turns[self._k]
                self._turn = ts
                self._sign = 1.0 if ts.heading_change_deg >= 0 else -1.0
                self._psi_entry = self.psi_ref
                self._psi_final = self.psi_ref + math.radians(ts.heading_change_deg)
                self._rebanked = not ts.rebank
                self.events.append({"t_roll_in_s": t, "psi_entry_deg": math.degrees(self._psi_entry),
                                    "psi_final_deg": math.degrees(self._psi_final)})
                self._transition(t, self._sign * math.radians(ts.peak_bank_deg), ts.roll_in_rate_deg_s, "roll_in")
            return
        ts = self._turn
        assert ts is not None
        to_go = self._sign * (self._psi_final - psi_p)
        flown = self._sign * (psi_p - self._psi_entry)
        if ts.cut_fraction > 0 and flown >= ts.cut_fraction * abs(math.radians(ts.heading_change_deg)):
            self.events[-1]["t_cut_s"] = t
            self.done = True
            return
        elapsed = t - self._phase_t0
        if self._phase in ("roll_in", "hold", "rebank_up") or (self._phase in ("rebank_down", "rebank_low")
                                                               and to_go < math.radians(20.0)):
            bank = abs(self._bank_now(t)[0])
            t_out = max(1.0, 1.875 * math.degrees(bank) / ts.roll_out_rate_deg_s)
            lead = ts.anticipation * abs(psi_dot_p) * t_out / 2.0
            if to_go <= lead:
                self.events[-1]["t_roll_out_s"] = t
                self._transition(t, 0.0, ts.roll_out_rate_deg_s, "roll_out")
                return
        if self._phase in ("roll_in", "rebank_up") and elapsed >= self._phase_T:
            self._phase = "hold"
        elif self._phase == "hold" and not self._rebanked and flown >= 0.35 * abs(math.radians(ts.heading_change_deg)):
            self._rebanked = True
            self.events[-1]["t_rebank_s"] = t
            self._peak = self._bank_to
            self._transition(t, 0.35 * self._bank_to, ts.roll_out_rate_deg_s, "rebank_down")
        elif self._phase == "rebank_down" and elapsed >= self._phase_T:
            self._phase, self._phase_t0 = "rebank_low", t
        elif self._phase == "rebank_low" and elapsed >= 2.0:
            self._transition(t, self._peak, ts.roll_in_rate_deg_s, "rebank_up")
        elif self._phase == "roll_out" and elapsed >= self._phase_T:
            self.events[-1]["t_roll_out_end_s"] = t
            self.psi_ref = self._psi_final
            self._k += 1
            self._phase, self._phase_t0, self._blend_t0 = "straight", t, t
            self._phase_end = t + (turns[self._k].straight_before_s if self._k < len(turns)
                                   else self.profile.final_straight_s)

    # -- control ------------------------------------------------------------------
    def command(self, truth: TruthState) -> ActuatorCommand:
        """Stick, pedal and collective for the next control step from the current truth."""
        tr, dt = self.tr, self.dt
        s, psi_p = self._perceive(truth)
        t = float(truth.t_s)
        phi_p, theta_p = float(s.euler_rad[0]) - self.trim_bank, float(s.euler_rad[1])
        v_p = max(float(s.airspeed_mps), 15.0)
        psi_dot_p = G_MPS2 * math.tan(phi_p) / v_p  # what the pilot reads off bank and speed
        self._schedule(t, psi_p, psi_dot_p)
        hdg_w, alt_w, spd_w = self._hdg_wander.step(), self._alt_wander.step(), self._spd_wander.step()
        tremor = [o.step() for o in self._tremor]

        bank_i, bank_rate_i = self._bank_now(t)
        if self._phase == "straight":
            blend = min(1.0, (t - self._blend_t0) / 3.0)
            lim = math.radians(tr.heading_bank_max_deg)
            e_psi = self.psi_ref + hdg_w - psi_p
            bank_i = blend * float(np.clip(tr.heading_gain * e_psi, -lim, lim))
        lateral = (math.degrees(bank_rate_i + tr.bank_gain_per_s * (bank_i - phi_p)) / self.gains.roll_rate_per_unit_deg_s
                   + tremor[1])

        # pedal: under-applied, lagged coordination + a weak ball correction (+ pedal yaws the nose LEFT)
        r_coord_deg_s = math.degrees(G_MPS2 * math.sin(phi_p) * math.cos(theta_p) / v_p)
        target = (-tr.pedal_fraction * self.gains.pedal_per_yaw_rate_deg_s * r_coord_deg_s
                  - tr.pedal_beta_gain_per_deg * math.degrees(float(s.beta_rad))
                  - tr.pedal_roll_per_deg_s * math.degrees(bank_rate_i))
        self._pedal += (target - self._pedal) * dt / tr.pedal_lag_s
        pedal = self._pedal + tremor[3]

        # collective: altitude (targets wander)
        e_h = self.alt_ref_m + alt_w - float(s.alt_msl_m)
        hdot = -float(s.v_ned_mps[2])
        cphi = max(math.cos(phi_p), 0.5)
        collective = (tr.altitude_gain_per_m * e_h - tr.climb_gain_per_mps * hdot
                      + tr.collective_ff_fraction * self.gains.collective_per_g * (1.0 / cphi - 1.0) + tremor[0])

        # longitudinal: airspeed (+ = forward stick); the speed target moves at ~1 kt/s
        step = 1.0 * KT_TO_MPS * dt
        self._spd_cmd_mps += float(np.clip(self.spd_ref_mps - self._spd_cmd_mps, -step, step))
        e_v = self._spd_cmd_mps + spd_w - float(s.airspeed_mps)
        self._i_long = float(np.clip(self._i_long + tr.speed_integral_per_m * e_v * dt, -0.5, 0.5))
        q_turn = G_MPS2 * math.tan(phi_p) / v_p * math.sin(phi_p) * math.cos(theta_p)
        longitudinal = (tr.speed_gain_per_mps * e_v + self._i_long
                        - tr.pitch_comp_fraction * self.gains.pitch_comp_per_rad_s * q_turn + tremor[2])
        c = lambda x: float(np.clip(x, -1.0, 1.0))  # noqa: E731
        return ActuatorCommand(collective=c(collective), lateral=c(lateral), longitudinal=c(longitudinal),
                               pedal=c(pedal))


# ---------------------------------------------------------------- flights and logs
@dataclass(frozen=True)
class TelemetryRates:
    """Ground-station message rates [Hz]; each must divide the control rate."""

    heartbeat_hz: float = 1.0
    attitude_hz: float = 25.0
    position_hz: float = 10.0
    vfr_hud_hz: float = 5.0


@dataclass
class FlightResult:
    """A flown :class:`FlightProfile`: truth series at the control rate and the pilot's per-turn events.

    ``series`` keys: t_s, phi_deg, theta_deg, psi_deg (unwrapped), phi_dot_deg_s
    (Euler roll rate), beta_deg, alt_ft, airspeed_kt, north_m, east_m.
    """

    profile: FlightProfile
    traits: PilotTraits
    trim_bank_deg: float
    series: dict[str, np.ndarray]
    events: list[dict[str, float]]


class PilotController:
    """:class:`HumanPilot` as the controller part of a truth-feedback flight computer (it flies on the truth)."""

    turn_start_s = math.nan  # no plan

    def __init__(self, pilot: HumanPilot) -> None:
        self.pilot = pilot

    def command(self, est: EstimateState) -> ActuatorCommand:
        if est.truth is None:
            raise TypeError("PilotController flies on the truth: use harness.truth_feedback.TruthEstimator")
        return self.pilot.command(est.truth)

    def reference_at(self, t_s: float, engaged: bool) -> ControlReference:
        return ControlReference(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)

    @property
    def finished(self) -> bool:
        return self.pilot.done


class _Sink:
    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.packets.append(bytes(buf))


class DemoTelemetry:
    """The telemetry part that writes a flight as a ground-station ``.tlog`` (HEARTBEAT, ATTITUDE,
    GLOBAL_POSITION_INT, VFR_HUD at ``rates``), from sim time only.

    ``time_boot_ms`` = ``boot_offset_s`` + sim time; tlog record time =
    ``epoch_unix_s`` + sim time + a "radio latency" of 5-25 ms drawn from
    ``rng`` per step (non-decreasing). Called once per control step.
    """

    def __init__(self, path: str | Path, rng: np.random.Generator, origin: GeoOrigin, control_hz: float,
                 rates: TelemetryRates, epoch_unix_s: float, boot_offset_s: float) -> None:
        self.every = {}
        for name in ("heartbeat_hz", "attitude_hz", "position_hz", "vfr_hud_hz"):
            n = control_hz / getattr(rates, name)
            if abs(n - round(n)) > 1e-9 or round(n) < 1:
                raise ValueError(f"TelemetryRates.{name}={getattr(rates, name):g} does not divide "
                                 f"control_hz={control_hz:g}")
            self.every[name] = int(round(n))
        self.rng, self.origin, self.boot_offset_s = rng, origin, boot_offset_s
        self.sink = _Sink()
        self.mav = mavlink2.MAVLink(self.sink, srcSystem=1, srcComponent=1)
        self.writer = TlogWriter(path)
        self.epoch_us = int(round(epoch_unix_s * 1e6))
        self.last_us = 0
        self.i = 0

    def update(self, t_s: float, state: TruthState) -> None:
        i, every, mav = self.i, self.every, self.mav
        self.i += 1
        msgs = []
        if i % every["heartbeat_hz"] == 0:
            msgs.append(encode_heartbeat(mav))
        due = [i % every[k] == 0 for k in ("attitude_hz", "position_hz", "vfr_hud_hz")]
        if any(due):
            # encode_gcs_state truncates to ms: hand it whole ms (+ a hair) so 40 ms stays 40 ms
            t_boot_s = round((state.t_s + self.boot_offset_s) * 1000.0) / 1000.0 + 1e-7
            gcs = encode_gcs_state(mav, t_boot_s, state, self.origin)  # ATTITUDE, GPI, VFR_HUD
            msgs.extend(m for m, d in zip(gcs, due) if d)
        t_us = self.epoch_us + int(round(state.t_s * 1e6)) + int(self.rng.integers(5_000, 25_000))
        for m in msgs:
            mav.send(m)
            self.last_us = max(self.last_us + 1, t_us)
            self.writer.write(self.last_us, self.sink.packets.pop())

    def close(self) -> None:
        self.writer.close()


def fly_profile(profile: FlightProfile, traits: PilotTraits, rng: np.random.Generator,
                tlog_path: str | Path | None = None, epoch_unix_s: float = DEFAULT_EPOCH_UNIX_S,
                boot_offset_s: float = 120.0, control_hz: float = 50.0, rates: TelemetryRates = TelemetryRates(),
                max_duration_s: float = 900.0, aircraft: str | Path = DEFAULT_AIRCRAFT) -> FlightResult:
    """Air-start the aircraft and let :class:`HumanPilot` fly ``profile`` through :func:`harness.loop.fly`
    on truth feedback; with ``tlog_path``, :class:`DemoTelemetry` writes the flight. Nothing depends on the
    wall clock.
    """
    from harness.loop import AirStart, DirectLink, FlightComputer, LinkPair, fly
    from harness.truth_feedback import TruthEstimator, TruthSensors

    dt = 1.0 / control_hz
    vehicle = JsbsimVehicle.from_profile(aircraft, wind_speed_kt=profile.wind_speed_kt,
                                         wind_from_deg=profile.wind_from_deg)
    gains = PilotGains.load(aircraft)
    pilots: list[HumanPilot] = []

    def make_controller(truth0: TruthState) -> PilotController:
        pilots.append(HumanPilot(profile, traits, rng, vehicle.trim_bank_rad, dt, truth0, gains))
        return PilotController(pilots[0])

    telemetry = (DemoTelemetry(tlog_path, rng, vehicle.geodetic_origin, control_hz, rates, epoch_unix_s, boot_offset_s)
                 if tlog_path is not None else None)
    link = DirectLink()
    try:
        flown = fly(vehicle=vehicle, sensors=TruthSensors(), link=LinkPair(link, link),
                    computer=FlightComputer(TruthEstimator(), make_controller),
                    air_start=AirStart(profile.airspeed_kt, profile.altitude_ft, profile.heading_deg),
                    control_hz=control_hz, duration_s=max_duration_s, telemetry=telemetry)
    finally:
        if telemetry is not None:
            telemetry.close()
    if flown.status is not ExitStatus.COMPLETED:
        raise SimulationDiverged(f"pilot flight: {flown.message}", flown.status)
    tr = flown.truth
    series = {"t_s": tr["t_s"], "phi_deg": tr["phi_deg"], "theta_deg": tr["theta_deg"],
              "psi_deg": np.degrees(np.unwrap(np.radians(tr["psi_deg"]))), "phi_dot_deg_s": tr["phi_dot_deg_s"],
              "beta_deg": tr["beta_deg"], "alt_ft": tr["alt_ft"], "airspeed_kt": tr["airspeed_kt"],
              "north_m": tr["x_m"], "east_m": tr["y_m"]}
    return FlightResult(profile, traits, flown.trim_bank_deg, series, pilots[0].events)


# ---------------------------------------------------------------- the demonstration set
@dataclass(frozen=True)
class DemoSettings:
    """What :func:`generate_demo_logs` draws flights from (all recorded in the manifest)."""

    n_flights: int = 3
    turns_per_flight: int = 6  # complete turns, before the final cut turn
    odd_turns_per_flight: int = 1  # of those, turns of 45/135/180 deg (the rest ~90 deg)
    rebank_every: int = 2  # flights 0, rebank_every, ... contain one re-bank turn (0 = none)
    cut_last_turn: bool = True  # every flight ends mid-turn
    bank_deg: tuple[float, float] = (15.0, 35.0)
    airspeed_kt: tuple[float, float] = (60.0, 85.0)
    roll_rate_deg_s: tuple[float, float] = (3.5, 8.0)
    straight_s: tuple[float, float] = (12.0, 20.0)
    first_straight_s: tuple[float, float] = (15.0, 25.0)
    wind_max_kt: float = 5.0
    control_hz: float = 50.0

    def __post_init__(self) -> None:
        if self.n_flights < 1 or self.turns_per_flight < 1:
            raise ValueError(f"DemoSettings: n_flights and turns_per_flight must be >= 1, got "
                             f"{self.n_flights}, {self.turns_per_flight}")
        if not 0 <= self.odd_turns_per_flight <= self.turns_per_flight:
            raise ValueError(f"DemoSettings: odd_turns_per_flight={self.odd_turns_per_flight} not in "
                             f"0..turns_per_flight={self.turns_per_flight}")


def draw_profile(rng: np.random.Generator, settings: DemoSettings, flight_index: int) -> FlightProfile:
    """One seeded flight: air start, straight leg, turns (~90 deg, a few 45/135/180), maybe a re-bank, a cut turn."""
    st = settings
    n = st.turns_per_flight
    sizes = [90.0] * (n - st.odd_turns_per_flight) + [float(rng.choice([45.0, 135.0, 180.0]))
                                                      for _ in range(st.odd_turns_per_flight)]
    order = rng.permutation(n)
    sizes = [sizes[int(k)] for k in order]
    rebank_at = -1
    if st.rebank_every > 0 and flight_index % st.rebank_every == 0:
        cands = [k for k, d in enumerate(sizes) if d >= 90.0]
        if cands:
            rebank_at = int(rng.choice(cands))
            if sizes[rebank_at] < 135.0:
                sizes[rebank_at] = 135.0  # room for two bank peaks before the roll-out
    v_kt = float(rng.uniform(*st.airspeed_kt))
    v0 = v_kt
    turns = []
    for k in range(n + (1 if st.cut_last_turn else 0)):
        cut = k == n
        size = 90.0 if cut else sizes[k]
        sign = float(rng.choice([-1.0, 1.0]))
        v_new = float(np.clip(v_kt + rng.normal(0.0, 8.0), *st.airspeed_kt))
        lo, hi = st.first_straight_s if k == 0 else st.straight_s
        straight = max(float(rng.uniform(lo, hi)), abs(v_new - v_kt) / 1.0 + 8.0)  # time to change speed
        bank = float(rng.uniform(*st.bank_deg))
        if size <= 45.0:
            bank = min(bank, 22.0)
        # faster rolls into steeper banks (humans roll to a bank in a similar time)
        frac = (bank - st.bank_deg[0]) / max(st.bank_deg[1] - st.bank_deg[0], 1e-9)
        r_lo, r_hi = st.roll_rate_deg_s
        rin = float(np.clip(r_lo + (r_hi - r_lo) * (0.6 * frac + 0.4 * rng.uniform()), r_lo, r_hi))
        rout = float(np.clip(rin * rng.uniform(0.8, 1.25), r_lo, r_hi))
        turns.append(TurnStyle(heading_change_deg=sign * size, peak_bank_deg=round(bank, 2),
                               roll_in_rate_deg_s=round(rin, 2), roll_out_rate_deg_s=round(rout, 2),
                               airspeed_kt=round(v_new, 2), anticipation=round(float(rng.normal(1.0, 0.08)), 3),
                               straight_before_s=round(straight, 2), rebank=k == rebank_at,
                               cut_fraction=round(float(rng.uniform(0.35, 0.6)), 3) if cut else 0.0))
        v_kt = v_new
    return FlightProfile(airspeed_kt=round(v0, 2), altitude_ft=float(round(rng.uniform(800.0, 1500.0), -1)),
                         heading_deg=float(round(rng.uniform(0.0, 360.0), 1)),
                         wind_speed_kt=round(float(rng.uniform(0.0, st.wind_max_kt)), 2),
                         wind_from_deg=float(round(rng.uniform(0.0, 360.0))), turns=tuple(turns),
                         final_straight_s=round(float(rng.uniform(*st.straight_s)), 2))


def turn_summary(result: FlightResult) -> list[dict[str, Any]]:
    """Per turn: intent, and what was flown (heading change, peak bank, speed, sideslip, upsilon).

    Heading change = heading 8 s after the roll-out ends minus heading 2 s
    before the roll-in (or at the end of the log for a cut turn). Upsilon is
    max - min of the true Euler roll rate from roll-in to the end of the roll-out,
    raw and after a 0.5 s moving average.
    """
    s, out = result.series, []
    t = s["t_s"]
    for style, ev in zip(result.profile.turns, result.events):
        a = ev["t_roll_in_s"]
        b = ev.get("t_roll_out_end_s", float(t[-1]))
        i0 = int(np.searchsorted(t, a - 2.0))
        i1 = min(int(np.searchsorted(t, b + 8.0)), len(t) - 1)
        m = (t >= a) & (t <= b)
        mi = (t >= a) & (t <= a + 1.875 * style.peak_bank_deg / style.roll_in_rate_deg_s)
        k = max(1, int(round(0.5 / float(np.median(np.diff(t))))))
        pd = s["phi_dot_deg_s"][m]
        smooth = np.convolve(pd, np.ones(k) / k, mode="valid") if pd.size > k else pd
        out.append({
            "intended_heading_change_deg": style.heading_change_deg, "intended_peak_bank_deg": style.peak_bank_deg,
            "intended_airspeed_kt": style.airspeed_kt, "roll_in_rate_deg_s": style.roll_in_rate_deg_s,
            "roll_out_rate_deg_s": style.roll_out_rate_deg_s, "rebank": style.rebank, "cut": style.cut_fraction > 0,
            "t_roll_in_s": round(a, 3), "t_end_s": round(b, 3),
            "flown_heading_change_deg": round(float(s["psi_deg"][i1] - s["psi_deg"][i0]), 3),
            "flown_peak_bank_deg": round(float(np.max(np.abs(s["phi_deg"][m] - result.trim_bank_deg))), 3),
            "flown_mean_airspeed_kt": round(float(np.mean(s["airspeed_kt"][m])), 3),
            "beta_rms_roll_in_deg": round(float(np.sqrt(np.mean(s["beta_deg"][mi] ** 2))), 3),
            "beta_max_deg": round(float(np.max(np.abs(s["beta_deg"][m]))), 3),
            "alt_range_ft": round(float(np.ptp(s["alt_ft"][m])), 3),
            "upsilon_true_deg_s": round(float(np.ptp(pd)), 3),
            "upsilon_smoothed_deg_s": round(float(np.ptp(smooth)), 3),
        })
    return out


def generate_demo_logs(out_dir: str | Path, seed: int = 7, n_flights: int = 3, turns_per_flight: int = 6,
                       settings: DemoSettings | None = None, epoch_unix_s: float = DEFAULT_EPOCH_UNIX_S,
                       aircraft: str | Path = DEFAULT_AIRCRAFT) -> list[Path]:
    """Fly ``n_flights`` seeded pilot flights and write ``flight_<k>.tlog`` + ``manifest.json`` into ``out_dir``.

    Deterministic: the same arguments give byte-identical files (tlog times are
    ``epoch_unix_s`` + one hour per flight + sim time; no wall clock). ``settings``
    overrides everything but ``n_flights``/``turns_per_flight`` when given.
    Returns the tlog paths (the manifest is ``out_dir / "manifest.json"``).
    """
    st = dataclasses.replace(settings or DemoSettings(), n_flights=int(n_flights), turns_per_flight=int(turns_per_flight))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    root = np.random.SeedSequence(int(seed))
    paths, flights = [], []
    for k, child in enumerate(root.spawn(st.n_flights)):
        rng = np.random.default_rng(child)
        traits = PilotTraits.draw(rng)
        profile = draw_profile(rng, st, k)
        path = out / f"flight_{k}.tlog"
        res = fly_profile(profile, traits, rng, path, epoch_unix_s=epoch_unix_s + 3600.0 * k,
                         control_hz=st.control_hz, aircraft=aircraft)
        paths.append(path)
        flights.append({"file": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                        "bytes": path.stat().st_size, "duration_s": round(float(res.series["t_s"][-1]), 3),
                        "trim_bank_deg": round(res.trim_bank_deg, 4), "traits": dataclasses.asdict(traits),
                        "profile": {f.name: getattr(profile, f.name) for f in dataclasses.fields(profile)
                                    if f.name != "turns"},
                        "turns": turn_summary(res)})
    manifest = {"format": "heliturn-pilot-demos", "version": 1, "seed": int(seed), "generator": "harness.pilot",
                "settings": dataclasses.asdict(st), "epoch_unix_s": epoch_unix_s,
                "telemetry_rates_hz": dataclasses.asdict(TelemetryRates()), "aircraft": Path(str(aircraft)).stem,
                "flights": flights}
    (out / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return paths

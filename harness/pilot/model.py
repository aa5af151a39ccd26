"""A human-like pilot model flying the JSBSim AH-1S through turns, and the bundled demonstration logs.

The pilot is deliberately NOT :class:`harness.sim.control.TurnController`: it has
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
  and put back, giving a turn with two bank lobes (one turn to extraction:
  the bank never comes back near level between them);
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
import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aircraft import DEFAULT_AIRCRAFT, ProfileError, profile_table
from harness.sim.types import ActuatorCommand, ControlReference, EstimateState, TruthState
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
class PilotController:
    """:class:`HumanPilot` as the controller part of a truth-feedback flight computer (it flies on the truth)."""

    turn_start_s = math.nan  # no plan

    def __init__(self, pilot: HumanPilot) -> None:
        self.pilot = pilot

    def command(self, est: EstimateState) -> ActuatorCommand:
        if est.truth is None:
            raise TypeError("PilotController flies on the truth: use harness.sim.truth_feedback.TruthEstimator")
        return self.pilot.command(est.truth)

    def reference_at(self, t_s: float, engaged: bool) -> ControlReference:
        return ControlReference(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)

    @property
    def finished(self) -> bool:
        return self.pilot.done

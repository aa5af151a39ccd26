"""The bundled demonstration logs: seeded pilot-model flights written as ground-station ``.tlog`` files.

(Moved from ``harness/pilot.py``.) :func:`generate_demo_logs` flies seeded
flights with :class:`harness.pilot.model.HumanPilot` through the one loop
(:func:`fly_profile`) and writes them as telemetry ``.tlog`` files
(HEARTBEAT with ``MAV_TYPE_HELICOPTER`` 1 Hz, ATTITUDE 25 Hz,
GLOBAL_POSITION_INT 10 Hz, VFR_HUD 5 Hz), time-stamped from SIM time plus a
fixed epoch so that regeneration is byte-identical, plus ``manifest.json``
(seed, settings, the intended and flown turns).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from aircraft import DEFAULT_AIRCRAFT
from harness.pilot.model import (DEFAULT_EPOCH_UNIX_S, MANIFEST_NAME, FlightProfile, HumanPilot, PilotController,
                                 PilotGains, PilotTraits, TurnStyle)
from harness.sim.jsbsim_vehicle import JsbsimVehicle
from harness.sim.mavlink_adapter import GeoOrigin, encode_gcs_state, encode_heartbeat
from harness.sim.tlog import TlogWriter
from harness.sim.types import ExitStatus, SimulationDiverged, TruthState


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
    """Air-start the aircraft and let :class:`HumanPilot` fly ``profile`` through :func:`harness.sim.loop.fly`
    on truth feedback; with ``tlog_path``, :class:`DemoTelemetry` writes the flight. Nothing depends on the
    wall clock.
    """
    from harness.sim.loop import AirStart, DirectLink, FlightComputer, LinkPair, fly
    from harness.sim.truth_feedback import TruthEstimator, TruthSensors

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
                       aircraft: str | Path = DEFAULT_AIRCRAFT,
                       on_flight: Callable[[int], None] | None = None) -> list[Path]:
    """Fly ``n_flights`` seeded pilot flights and write ``flight_<k>.tlog`` + ``manifest.json`` into ``out_dir``.

    Deterministic: the same arguments give byte-identical files (tlog times are
    ``epoch_unix_s`` + one hour per flight + sim time; no wall clock). ``settings``
    overrides everything but ``n_flights``/``turns_per_flight`` when given.
    Returns the tlog paths (the manifest is ``out_dir / "manifest.json"``). ``on_flight(k)`` is called as
    flight ``k`` has been written (the CLI's progress: :mod:`harness.ci.progress`).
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
        if on_flight is not None:
            on_flight(k)
    manifest = {"format": "heliturn-pilot-demos", "version": 1, "seed": int(seed), "generator": "harness.pilot",
                "settings": dataclasses.asdict(st), "epoch_unix_s": epoch_unix_s,
                "telemetry_rates_hz": dataclasses.asdict(TelemetryRates()), "aircraft": Path(str(aircraft)).stem,
                "flights": flights}
    (out / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return paths

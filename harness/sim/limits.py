"""The bounds of every numeric input, in one table that the CLI and the scenario schema share.

A bound says what a user can understand ("control rate 10-1000 Hz"), not
what the code happens to survive. Each one has a reason:

* rates and durations: a control rate below 10 Hz gives JSBSim steps the
  model was never flown with, and 1e9 Hz would build a loop of 4e10 steps;
  above 1000 Hz nothing changes but the run time;
* altitudes and speeds: the MAVLink messages carry altitude in mm as int32
  (+-2,147 km) and speed in cm/s as int16; the AH-1S flies below 250 kt and
  30,000 ft;
* counts (Monte Carlo samples, seeds per tuning iteration, bootstrap
  resamples, workers): each costs about a closed-loop run (~1-3 s of CPU and
  ~2.5 MB of recordings), so a count bounds time and disk; 10,000 runs is
  about 4 CPU-hours and 25 GB with every recording kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Bound:
    """``lo <= x <= hi`` (an open end excludes its value); ``integer``: whole numbers only."""

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a number"
        lo = ("(" if self.lo_open else "[") + (f"{int(self.lo)}" if self.integer else f"{self.lo:g}")
        hi = (f"{int(self.hi)}" if self.integer else f"{self.hi:g}") + (")" if self.hi_open else "]")
        return f"{kind} in {lo}, {hi}" + (f" {self.unit}" if self.unit else "")

    def holds(self, x: float) -> bool:
        if not math.isfinite(x) or x < self.lo or x > self.hi:
            return False
        return not ((self.lo_open and x == self.lo) or (self.hi_open and x == self.hi))

    def schema(self) -> dict[str, float | bool]:
        """Keyword arguments of the scenario reader's ``number``/``integer``."""
        if self.integer:
            return {"lo": int(self.lo), "hi": int(self.hi)}
        return {"lo": self.lo, "hi": self.hi, "lo_open": self.lo_open, "hi_open": self.hi_open}


MAX_RUNS = 10_000  # Monte Carlo samples per scenario (and per validate)

BOUNDS: dict[str, Bound] = {
    "control_hz": Bound(10.0, 1000.0, "Hz"),
    "airspeed_kt": Bound(0.0, 250.0, "kt", lo_open=True),
    "altitude_ft": Bound(0.0, 30000.0, "ft", lo_open=True),
    "heading_deg": Bound(0.0, 360.0, "deg", hi_open=True),
    "heading_change_deg": Bound(-180.0, 180.0, "deg", lo_open=True),
    "wind_kt": Bound(0.0, 60.0, "kt"),
    "wind_from_deg": Bound(0.0, 360.0, "deg", hi_open=True),
    "loss_pct": Bound(0.0, 99.0, "%"),
    "latency_ms": Bound(0.0, 5000.0, "ms"),
    "jitter_ms": Bound(0.0, 5000.0, "ms"),
    "watchdog_s": Bound(0.0, 600.0, "s", lo_open=True),
    "seed": Bound(0, 2**63 - 1, integer=True),
    "monte_carlo": Bound(0, MAX_RUNS, "runs per scenario", integer=True),
    "monte_carlo_count": Bound(1, MAX_RUNS, "samples", integer=True),
    "seeds": Bound(1, 100, "runs per iteration", integer=True),
    "bootstrap": Bound(0, 10_000, "resamples", integer=True),
    "workers": Bound(1, 256, "processes", integer=True),
    "nodes": Bound(10, 1000, "intervals", integer=True),
    "tolerance_deg": Bound(0.0, 180.0, "deg"),
    "max_climb_deg": Bound(0.0, 90.0, "deg"),
    "sensor_value": Bound(0.0, 1e6),  # a sensor override (rates in Hz, sigmas, latencies): 1e300 squares to inf
    "flights": Bound(1, 100, integer=True),
    "turns": Bound(1, 100, integer=True),
}

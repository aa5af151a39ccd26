"""The aircraft as data: a profile's ``[jsbsim]``, ``[airstart]`` and ``[airstart.limits]`` tables, typed.

Read through :func:`aircraft.profile_table` (the one loader); every problem is
an :class:`aircraft.ProfileError` naming the file and the key. Nothing here
knows one aircraft from another: the AH-1S is ``aircraft/ah1s.toml``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aircraft import DEFAULT_AIRCRAFT, ProfileError, check_keys, profile_table

#: names a recipe value may use instead of a number (filled in at the air start)
RUN_VALUES = ("pitch_rate_gain", "heading_rad")


@dataclass(frozen=True)
class DivergenceLimits:
    """Bounds beyond which a run is declared diverged (see :class:`harness.sim.types.SimulationDiverged`)."""

    bank_max_deg: float = 80.0
    pitch_max_deg: float = 60.0
    rate_max_deg_s: float = 200.0
    agl_min_ft: float = 8.0
    rotor_rpm_min: float = 260.0
    rotor_rpm_max: float = 380.0


@dataclass(frozen=True)
class AirstartRecipe:
    """How to air-start a JSBSim model that ``do_simple_trim`` cannot trim (see ``aircraft/ah1s.toml``).

    ``spinup_properties`` / ``engage_properties``: ``(JSBSim property, value)``
    in the order they are set; a value is a number or one of :data:`RUN_VALUES`.
    """

    model: str  # JSBSim model name
    aircraft_dir: Path | None  # folder holding <model>/<model>.xml; None = JSBSim's own
    rate_hz: float
    spinup_s: float
    pitch_rate_gain: float
    airspeed_min_kt: float
    airspeed_max_kt: float
    altitude_min_ft: float
    freeze_property: str
    trim_theta_property: str
    trim_phi_property: str
    spinup_properties: tuple[tuple[str, float | str], ...]
    engage_properties: tuple[tuple[str, float | str], ...]
    limits: DivergenceLimits


def _number(path: Path, key: str, v: Any, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
        raise ProfileError(f"{path}: {key} must be a {'positive' if positive else 'finite'} number, got {v!r}")
    return float(v)


def _string(path: Path, key: str, v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise ProfileError(f"{path}: {key} must be a non-empty string, got {v!r}")
    return v


def _properties(path: Path, key: str, v: Any) -> tuple[tuple[str, float | str], ...]:
    if not isinstance(v, list):
        raise ProfileError(f"{path}: {key} must be a list of [property, value] pairs, got {v!r}")
    out: list[tuple[str, float | str]] = []
    for i, item in enumerate(v):
        where = f"{key}[{i}]"
        if not (isinstance(item, list) and len(item) == 2):
            raise ProfileError(f"{path}: {where} must be a [property, value] pair, got {item!r}")
        name, value = _string(path, where, item[0]), item[1]
        if isinstance(value, str):
            if value not in RUN_VALUES:
                raise ProfileError(f"{path}: {where}: value {value!r} is neither a number nor one of "
                                   f"{', '.join(RUN_VALUES)}")
            out.append((name, value))
        else:
            out.append((name, _number(path, where, value)))
    return tuple(out)




_AIRSTART_KEYS = {"rate_hz", "spinup_s", "pitch_rate_gain", "airspeed_min_kt", "airspeed_max_kt", "altitude_min_ft",
                  "freeze_property", "trim_theta_property", "trim_phi_property", "spinup_properties",
                  "engage_properties", "limits"}
_LIMIT_KEYS = {"bank_max_deg", "pitch_max_deg", "rate_max_deg_s", "agl_min_ft", "rotor_rpm_min", "rotor_rpm_max"}


def load_airstart(aircraft: str | Path = DEFAULT_AIRCRAFT) -> AirstartRecipe:
    """The JSBSim model and air-start recipe of a profile (bundled name or TOML path)."""
    path, js = profile_table(aircraft, "jsbsim")
    _, a = profile_table(aircraft, "airstart")
    unknown = sorted(set(js) - {"model", "aircraft_dir"})
    if unknown:
        raise ProfileError(f"{path}: unknown key jsbsim.{unknown[0]} (expected model, aircraft_dir)")
    model = _string(path, "jsbsim.model", js.get("model"))
    aircraft_dir = None
    if "aircraft_dir" in js:
        aircraft_dir = (path.parent / _string(path, "jsbsim.aircraft_dir", js["aircraft_dir"])).resolve()
        if not (aircraft_dir / model / f"{model}.xml").is_file():
            raise ProfileError(f"{path}: jsbsim.aircraft_dir: no {model}/{model}.xml in {aircraft_dir}")
    check_keys(path, "airstart", a, _AIRSTART_KEYS)
    lim = a["limits"]
    if not isinstance(lim, dict):
        raise ProfileError(f"{path}: airstart.limits must be a table, got {lim!r}")
    check_keys(path, "airstart.limits", lim, _LIMIT_KEYS)
    num = {k: _number(path, f"airstart.{k}", a[k], positive=True)
           for k in ("rate_hz", "spinup_s", "pitch_rate_gain", "airspeed_min_kt", "airspeed_max_kt", "altitude_min_ft")}
    return AirstartRecipe(
        model=model, aircraft_dir=aircraft_dir, **num,
        freeze_property=_string(path, "airstart.freeze_property", a["freeze_property"]),
        trim_theta_property=_string(path, "airstart.trim_theta_property", a["trim_theta_property"]),
        trim_phi_property=_string(path, "airstart.trim_phi_property", a["trim_phi_property"]),
        spinup_properties=_properties(path, "airstart.spinup_properties", a["spinup_properties"]),
        engage_properties=_properties(path, "airstart.engage_properties", a["engage_properties"]),
        limits=DivergenceLimits(**{k: _number(path, f"airstart.limits.{k}", lim[k]) for k in sorted(_LIMIT_KEYS)}),
    )


def load_flight_floor(aircraft: str | Path = DEFAULT_AIRCRAFT) -> dict[str, float]:
    """``[flight_floor]`` of a profile: per turbulence level, the planned upsilon [deg/s] below which a
    flown turn does not track the plan (measured by ``benchmarks/flight_floor.py``). Empty when the
    profile has none (not measured for that aircraft)."""
    path, table = profile_table(aircraft, "flight_floor", required=False)
    out = {}
    for key, value in table.items():
        if key == "measured":
            continue
        if not key.endswith("_deg_s"):
            raise ProfileError(f"{path}: unknown key flight_floor.{key} (expected LEVEL_deg_s, e.g. calm_deg_s)")
        out[key[: -len("_deg_s")]] = _number(path, f"flight_floor.{key}", value, positive=True)
    return out


def flight_floor_note(aircraft: str | Path, turbulence: str, upsilon_deg_s: float) -> str | None:
    """A warning when ``upsilon_deg_s`` (a target or a demonstration mean) lies below what flight can
    resolve for ``aircraft`` in ``turbulence`` (``"none"`` is calm air); None when it is above, and a
    note that the floor is unknown when the profile has no measurement for that condition."""
    floors = load_flight_floor(aircraft)
    level = "calm" if turbulence == "none" else turbulence
    floor = floors.get(level)
    if floor is None:
        return (f"the flight floor of {Path(str(aircraft)).stem} in {level} air is not measured "
                "(benchmarks/flight_floor.py): whether flight resolves this upsilon is unknown")
    if upsilon_deg_s < floor:
        return (f"upsilon {upsilon_deg_s:.3g} deg/s lies below the flight floor of {Path(str(aircraft)).stem} in "
                f"{level} air ({floor:.3g} deg/s planned): flown turns do not track plans this gentle, so a "
                "flown result here rests on the closed loop's own roll activity")
    return None

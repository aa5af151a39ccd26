"""Learned-weights files (TOML) with provenance.

Layout::

    [weights]            wt, ws, log10_ratio, smoothness (the cost's smoothness term the weights were
                         learned with; a file without it predates the choice: phi_ddot_sq)
    [result]             method, match, source, converged, identifiable, saturation, message,
                         upsilon_target_deg_s, upsilon_learned_deg_s, percentage_error, profile_rms,
                         planner_solves
    [bootstrap]          n, seed, confidence, log10_ratio_lo/hi, upsilon_lo/hi_deg_s, identifiable,
                         saturated_end, demos_upsilon_std_deg_s               (with tune --bootstrap)
    [criterion]          epsilon_deg_s (or epsilon_sigmas), accepted
    [validation]         k, train_error_pct, test_error_pct           (when cross-validated)
    [provenance]         demo_set_hash, demo_files, heliturn_version, created_utc, seeds, ...
    [piecewise."90"]     wt, ws, ...   one table per heading-change class (optional)

A scenario or ``heliturn fly --weights`` reads ``[weights]`` only; piecewise
tables are picked by :func:`load_weights` with ``heading_change_deg``.
Weights are only comparable under the same smoothness term:
:func:`check_smoothness` refuses a file learned under another term than the
planner that is about to use it.
"""

from __future__ import annotations

import datetime as _dt
import math
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from planner import DEFAULT_SMOOTHNESS, SMOOTHNESS_TERMS, Weights
from planner.atomic import write_text

from .demos import heliturn_version


def _clean(d: dict[str, Any]) -> dict[str, Any]:
    """TOML has no null: drop None values, stringify what TOML cannot hold."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, dict):
            out[str(k)] = _clean(v)
        elif isinstance(v, float) and not math.isfinite(v):
            out[str(k)] = str(v)
        elif isinstance(v, (list, tuple)):
            out[str(k)] = [(_clean(x) if isinstance(x, dict) else x) for x in v if x is not None]
        elif hasattr(v, "item"):
            out[str(k)] = v.item()
        else:
            out[str(k)] = v
    return out


def write_weights(path: str | Path, weights: Weights, result: dict[str, Any] | None = None,
                  provenance: dict[str, Any] | None = None, criterion: dict[str, Any] | None = None,
                  validation: dict[str, Any] | None = None,
                  piecewise: dict[float, dict[str, Any]] | None = None,
                  smoothness: str = DEFAULT_SMOOTHNESS, bootstrap: dict[str, Any] | None = None) -> Path:
    path = Path(path)
    prov = {"heliturn_version": heliturn_version(),
            "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")}
    prov.update(provenance or {})
    doc: dict[str, Any] = {
        "weights": {"wt": float(weights.w_t), "ws": float(weights.w_s), "log10_ratio": float(weights.log10_ratio),
                    "smoothness": smoothness},
    }
    if result:
        doc["result"] = result
    if criterion:
        doc["criterion"] = criterion
    if validation:
        doc["validation"] = validation
    if bootstrap:
        doc["bootstrap"] = bootstrap
    doc["provenance"] = prov
    if piecewise:
        doc["piecewise"] = {f"{cls:g}": v for cls, v in sorted(piecewise.items())}
    return write_text(path, tomli_w.dumps(_clean(doc)))


def read_weights_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"{path}: weights file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a weights file (not UTF-8 text)") from None
    except RecursionError:
        raise ValueError(f"{path}: not a weights file (nested too deeply to read)") from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def load_weights(path: str | Path, heading_change_deg: float | None = None) -> Weights:
    """``[weights]`` of a learned-weights file, or the piecewise table nearest the heading change."""
    doc = read_weights_file(path)
    table = doc.get("weights")
    if heading_change_deg is not None and isinstance(doc.get("piecewise"), dict) and doc["piecewise"]:
        try:
            classes = {float(k): v for k, v in doc["piecewise"].items()}
        except ValueError:
            bad = next(k for k in doc["piecewise"] if not _is_number(k))
            raise ValueError(f"{path}: piecewise.{bad}: expected a heading class in deg (a number)") from None
        best = min(classes, key=lambda c: abs(abs(heading_change_deg) - c))
        table = classes[best]
    if not isinstance(table, dict):
        raise ValueError(f"{path}: missing [weights] table")
    for key in ("wt", "ws"):
        if key not in table:
            raise ValueError(f"{path}: missing key weights.{key}")
        if isinstance(table[key], bool) or not isinstance(table[key], (int, float)):
            raise ValueError(f"{path}: weights.{key} must be a number, got {table[key]!r}")
    try:
        return Weights(float(table["wt"]), float(table["ws"]))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


class AircraftMismatch(ValueError):
    """A weights file learned for another aircraft than the one that would fly it."""


def _aircraft_name(profile: str) -> str:
    """A bundled profile name, or a profile TOML path's stem (``aircraft/ah1s.toml`` is ``ah1s``)."""
    return Path(profile).stem if profile.endswith(".toml") else profile


def check_aircraft(path: str | Path, aircraft: str) -> None:
    """Raise :class:`AircraftMismatch` if the weights in ``path`` were learned for another aircraft
    (``provenance.aircraft``; a file without one is taken as it is)."""
    prov = read_weights_file(path).get("provenance")
    learned = prov.get("aircraft") if isinstance(prov, dict) else None
    if isinstance(learned, str) and _aircraft_name(learned) != _aircraft_name(aircraft):
        raise AircraftMismatch(f"{path}: weights learned for aircraft {learned!r}, this run flies {aircraft!r} "
                               f"(give --allow-aircraft-mismatch to fly them anyway)")


class SmoothnessMismatch(ValueError):
    """A weights file learned under another smoothness term than the planner that would use it."""


def weights_smoothness(doc: dict[str, Any], path: str | Path = "weights file") -> str:
    """The smoothness term a read weights file was learned with (``weights.smoothness``; default if absent)."""
    table = doc.get("weights")
    term = table.get("smoothness", DEFAULT_SMOOTHNESS) if isinstance(table, dict) else DEFAULT_SMOOTHNESS
    if term not in SMOOTHNESS_TERMS:
        raise ValueError(f"{path}: weights.smoothness: expected one of {', '.join(SMOOTHNESS_TERMS)}, got {term!r}")
    return str(term)


def check_smoothness(path: str | Path, planner_smoothness: str = DEFAULT_SMOOTHNESS) -> str:
    """Raise :class:`SmoothnessMismatch` unless the file at ``path`` was learned with ``planner_smoothness``.

    Returns the file's term. One line, naming the file, the key and both terms.
    """
    term = weights_smoothness(read_weights_file(path), path)
    if term != planner_smoothness:
        raise SmoothnessMismatch(
            f"{path}: weights.smoothness is {term!r} but this planner uses {planner_smoothness!r}: "
            "weights are only comparable under the same smoothness term (re-tune with the planner's term)")
    return term


def bootstrap_section(path: str | Path) -> dict[str, Any] | None:
    """The ``[bootstrap]`` table of a weights file (the learned ratio's confidence interval), or None."""
    table = read_weights_file(path).get("bootstrap")
    return dict(table) if isinstance(table, dict) else None

"""Demonstration sets: processed turns with their provenance, as JSON files; and the
self-generated sets of paper section 3.5 (Table 1).

File schema (``"format": "heliturn-demoset", "version": 1``)::

    {
      "format": "heliturn-demoset",
      "version": 1,
      "kind": "flight" | "self-generated",
      "created_utc": "2026-01-01T00:00:00+00:00",
      "heliturn_version": "0.1.0",
      "seed": 0 | null,
      "sources": [{"path": "...", "sha256": "<hex>"}],
      "extraction": {...},          # settings of tuning.extract (free-form)
      "postprocess": {...},         # settings of tuning.postprocess (free-form)
      "notes": ["..."],
      "content_sha256": "<hex>",    # hash of the demonstrations only (see DemoSet.content_hash)
      "demonstrations": [Trajectory.to_dict(), ...]
    }

``content_sha256`` covers the demonstrations' arrays and meta, not the
timestamp or provenance, so the same turns give the same hash whenever and
wherever they were made; :meth:`DemoSet.load` checks it.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from planner.types import Trajectory, TurnRequest, Weights, jsonable
from planner.atomic import write_text

FORMAT = "heliturn-demoset"
VERSION = 1
_ARRAYS = ("t", "x", "y", "z", "psi", "phi", "phi_dot", "v")

# Paper Table 1: per-trajectory (w_t, w_s) of the three self-generated sets
TABLE1_SETS: dict[str, tuple[Weights, ...]] = {
    "set1": tuple(Weights(*w) for w in (
        (0.0886, 999.9114), (0.0928, 999.9071), (0.0847, 999.9152), (0.1103, 999.8896), (0.0953, 999.9046),
        (0.1131, 999.8868), (0.1028, 999.8971), (0.0864, 999.9135), (0.0921, 999.9078), (0.0945, 999.9054))),
    "set2": tuple(Weights(*w) for w in (
        (10.6407, 989.3592), (10.9920, 989.0079), (10.2267, 989.7732), (10.7380, 989.2619), (10.5624, 989.4375),
        (10.4123, 989.5876), (10.3371, 989.6628), (10.6074, 989.3925), (10.4064, 989.5935), (10.3274, 989.6725))),
    "set3": tuple(Weights(*w) for w in (
        (999.3089, 0.6910), (999.4328, 0.5671), (999.4407, 0.5592), (999.6965, 0.3034), (999.7513, 0.2486),
        (999.5622, 0.4377), (999.5690, 0.4309), (999.9741, 0.0258), (999.6770, 0.3229), (999.0806, 0.9193))),
}
"""Set 1 length-light (smoothness-heavy), set 2 in between, set 3 length-heavy."""
TABLE1_LEARNED: dict[str, Weights] = {"set1": Weights(0.0887, 999.9113), "set2": Weights(9.8783, 990.1217),
                                      "set3": Weights(929.7884, 70.2116)}
TABLE1_PERCENT_ERROR: dict[str, float] = {"set1": 1.33e-4, "set2": 0.0026, "set3": 1.56e-4}


def heliturn_version() -> str:
    """The installed distribution's version, else the checkout's pyproject version, else "unknown"."""
    try:
        return importlib.metadata.version("heliturn")
    except importlib.metadata.PackageNotFoundError:
        pass
    pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
    try:
        import tomllib
        with pyproject.open("rb") as fh:
            return str(tomllib.load(fh)["project"]["version"]) + "+checkout"
    except (OSError, KeyError, ValueError):
        return "unknown"


def file_sha256(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def source_entry(path: str | os.PathLike[str]) -> dict[str, str]:
    """``{"path", "sha256"}`` of a source log."""
    return {"path": str(path), "sha256": file_sha256(path)}


def _demo_payload(demo: Trajectory) -> dict[str, Any]:
    return {**{k: getattr(demo, k).tolist() for k in _ARRAYS}, "meta": jsonable(demo.meta)}


@dataclass(frozen=True, eq=False)
class DemoSet:
    """Processed demonstrations and where they came from.

    ``demonstrations`` are :class:`Trajectory` s whose ``phi_dot`` is the profile
    ``upsilon`` is taken from (for flight data: the smoothed one from
    :mod:`tuning.postprocess`).
    """

    demonstrations: tuple[Trajectory, ...]
    kind: str = "flight"
    sources: tuple[dict[str, str], ...] = ()
    extraction: dict[str, Any] = field(default_factory=dict)
    postprocess: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None
    created_utc: str = ""
    heliturn_version: str = ""
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "demonstrations", tuple(self.demonstrations))
        object.__setattr__(self, "sources", tuple(dict(s) for s in self.sources))
        object.__setattr__(self, "notes", tuple(self.notes))
        if not self.created_utc:
            object.__setattr__(self, "created_utc", datetime.now(timezone.utc).isoformat(timespec="seconds"))
        if not self.heliturn_version:
            object.__setattr__(self, "heliturn_version", heliturn_version())
        if self.kind not in ("flight", "self-generated"):
            raise ValueError(f"DemoSet.kind must be 'flight' or 'self-generated', got {self.kind!r}")
        for i, d in enumerate(self.demonstrations):
            if not isinstance(d, Trajectory):
                raise ValueError(f"DemoSet.demonstrations[{i}] is a {type(d).__name__}, not a Trajectory")

    def __len__(self) -> int:
        return len(self.demonstrations)

    # -- statistics ---------------------------------------------------------
    def upsilons(self) -> np.ndarray:
        """Upsilon of every demonstration [rad/s]."""
        return np.array([d.upsilon for d in self.demonstrations])

    @property
    def mean_upsilon(self) -> float:
        """Mean upsilon [rad/s] (nan for an empty set)."""
        u = self.upsilons()
        return float(np.mean(u)) if u.size else math.nan

    @property
    def std_upsilon(self) -> float:
        """Sample standard deviation of upsilon [rad/s] (ddof=1; 0 for one demonstration)."""
        u = self.upsilons()
        return float(np.std(u, ddof=1)) if u.size > 1 else 0.0

    def content_hash(self) -> str:
        """sha256 of the demonstrations' arrays and meta (canonical JSON; provenance excluded)."""
        blob = json.dumps([_demo_payload(d) for d in self.demonstrations], sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    # -- files --------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT, "version": VERSION, "kind": self.kind, "created_utc": self.created_utc,
            "heliturn_version": self.heliturn_version, "seed": self.seed, "sources": list(self.sources),
            "extraction": jsonable(self.extraction), "postprocess": jsonable(self.postprocess),
            "notes": list(self.notes), "content_sha256": self.content_hash(),
            "summary": {"count": len(self), "mean_upsilon_deg_s": math.degrees(self.mean_upsilon) if len(self) else None,
                        "std_upsilon_deg_s": math.degrees(self.std_upsilon)},
            "demonstrations": [d.to_dict() for d in self.demonstrations],
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        return write_text(path, json.dumps(self.to_dict(), indent=1, allow_nan=False))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "DemoSet":
        """Read a file written by :meth:`save`; a bad file raises ValueError naming the file and field."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: cannot read demonstration set: {exc}") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
        except RecursionError:
            raise ValueError(f"{path}: not a demonstration set (JSON nested too deeply to read)") from None
        return cls.from_dict(data, str(path))

    @classmethod
    def from_dict(cls, data: Any, where: str = "demonstration set") -> "DemoSet":
        if not isinstance(data, dict):
            raise ValueError(f"{where}: top level must be an object")
        if data.get("format") != FORMAT:
            raise ValueError(f"{where}: field format must be {FORMAT!r}, got {data.get('format')!r}")
        if data.get("version") != VERSION:
            raise ValueError(f"{where}: field version must be {VERSION}, got {data.get('version')!r}")
        demos_raw = data.get("demonstrations")
        if not isinstance(demos_raw, list):
            raise ValueError(f"{where}: field demonstrations must be a list")
        demos = []
        for i, d in enumerate(demos_raw):
            if not isinstance(d, dict):
                raise ValueError(f"{where}: field demonstrations[{i}] must be an object")
            for k in _ARRAYS:
                arr = d.get(k)
                if not isinstance(arr, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        for x in arr):
                    raise ValueError(f"{where}: field demonstrations[{i}].{k} must be a list of numbers")
            try:
                demos.append(Trajectory.from_dict(d))
            except ValueError as exc:
                raise ValueError(f"{where}: field demonstrations[{i}]: {exc}") from None
        for key, typ in (("sources", list), ("extraction", dict), ("postprocess", dict), ("notes", list)):
            if key in data and not isinstance(data[key], typ):
                raise ValueError(f"{where}: field {key} must be a {typ.__name__}")
        for i, s in enumerate(data.get("sources", [])):
            if not (isinstance(s, dict) and isinstance(s.get("path"), str) and isinstance(s.get("sha256"), str)):
                raise ValueError(f"{where}: field sources[{i}] must be {{'path': str, 'sha256': str}}")
        seed = data.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ValueError(f"{where}: field seed must be an integer or null, got {seed!r}")
        try:
            out = cls(tuple(demos), kind=data.get("kind", "flight"), sources=tuple(data.get("sources", [])),
                      extraction=dict(data.get("extraction", {})), postprocess=dict(data.get("postprocess", {})),
                      seed=seed, created_utc=str(data.get("created_utc", "")),
                      heliturn_version=str(data.get("heliturn_version", "")), notes=tuple(data.get("notes", [])))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        expected = data.get("content_sha256")
        if expected is not None and expected != out.content_hash():
            raise ValueError(f"{where}: field content_sha256 does not match the demonstrations (file altered?)")
        return out


def _weights_list(weights: Weights | Sequence[Weights], spread: float, count: int,
                  seed: int | None) -> list[Weights]:
    if isinstance(weights, Weights):
        if not (math.isfinite(spread) and spread >= 0):
            raise ValueError(f"spread must be a finite number >= 0 (std of log10(w_t/w_s)), got {spread!r}")
        if not isinstance(count, int) or count < 1:
            raise ValueError(f"count must be a positive integer, got {count!r}")
        if seed is None:
            raise ValueError("seed is required when the weights are drawn around a centre")
        rng = np.random.default_rng(seed)
        total = weights.w_t + weights.w_s
        centre = float(np.clip(weights.log10_ratio, -12, 12))
        return [Weights.from_log10_ratio(centre + spread * float(z), total) for z in rng.standard_normal(count)]
    out = list(weights)
    if not out or not all(isinstance(w, Weights) for w in out):
        raise ValueError("weights must be a Weights or a non-empty sequence of Weights")
    return out


def generate_self_set(weights: Weights | Sequence[Weights], request: TurnRequest, planner: Any, *,
                      spread: float = 0.02, count: int = 10, seed: int | None = None,
                      name: str = "") -> DemoSet:
    """Plan one demonstration per weight pair (paper section 3.5, Table 1).

    Parameters
    ----------
    weights : Weights or sequence of Weights
        Either the per-trajectory weights (e.g. ``TABLE1_SETS["set2"]``), or a
        centre from which ``count`` weights are drawn with
        ``log10(w_t/w_s) ~ Normal(log10(centre ratio), spread)`` and
        ``w_t + w_s`` kept at the centre's sum, from ``numpy.random.default_rng(seed)``.
    request : TurnRequest
    planner : TurnPlanner (anything with ``.plan(request, weights) -> PlanResult``)
    spread : float
        Std of ``log10(w_t / w_s)`` (only with a centre). Table 1's sets spread ~0.02-0.06.
    count, seed : only with a centre; seed is required then and written to the set.
    name : label written into each demonstration's meta (``"set"``).

    Each demonstration's meta holds ``w_t``, ``w_s``, ``log10_ratio``,
    ``saturation`` (the planner's word: ``"roll_rate"``, ``"duration"`` or None),
    ``bank_at_limit`` (peak bank within 0.5 % of the envelope's bank limit),
    solver status, iterations and the request. Planned with cold starts, so
    the result does not depend on what the planner solved before.
    """
    wl = _weights_list(weights, spread, count, seed)
    demos = []
    envelope = getattr(planner, "envelope", None)
    for i, w in enumerate(wl):
        res = planner.plan(request, w, warm=False)
        tr = res.trajectory
        bank_limit = envelope.effective_bank_max_rad if envelope is not None else math.inf
        meta = {"kind": "self-generated", "id": f"{name or 'self'}-{i + 1}", "set": name, "index": i,
                "w_t": w.w_t, "w_s": w.w_s, "log10_ratio": w.log10_ratio, "saturation": res.saturation,
                "bank_at_limit": bool(tr.max_bank >= 0.995 * bank_limit), "solver_status": res.solver_status,
                "iterations": res.iterations, "airspeed_kt": request.airspeed_kt,
                "heading_change_deg": request.heading_change_deg,
                "direction": request.direction, "source": "planner"}
        demos.append(Trajectory(tr.t, tr.x, tr.y, tr.z, tr.psi, tr.phi, tr.phi_dot, tr.v, meta=meta))
    extraction = {"request": {"airspeed_kt": request.airspeed_kt, "heading_change_deg": request.heading_change_deg,
                              "altitude_ft": request.altitude_ft, "speed_band_kt": request.speed_band_kt},
                  "planner_nodes": getattr(planner, "nodes", None),
                  "envelope": getattr(envelope, "name", None),
                  "weights": "drawn around a centre" if isinstance(weights, Weights) else "given per trajectory",
                  "spread_log10": spread if isinstance(weights, Weights) else None}
    return DemoSet(tuple(demos), kind="self-generated", extraction=extraction,
                   postprocess={"steps": "none (planner output is already a clean coordinated turn)"},
                   seed=seed if isinstance(weights, Weights) else None,
                   notes=(f"self-generated set {name}".strip(),))


__all__ = ["DemoSet", "FORMAT", "TABLE1_LEARNED", "TABLE1_PERCENT_ERROR", "TABLE1_SETS", "VERSION",
           "file_sha256", "generate_self_set", "heliturn_version", "source_entry"]

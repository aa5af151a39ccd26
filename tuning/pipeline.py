"""From flight logs on disk to a demonstration set on disk, and from demonstrations to learned weights.

``extract_demos``: read each log, cut out the turns near the requested
heading change, mirror left turns onto right ones (the paper pools turns of one
heading change), post-process (section 3.3) and collect the provenance.
``learn_weights``: tune on a demonstration set with a trajectory source.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from aircraft import DEFAULT_AIRCRAFT
from planner import KT_TO_MPS, Trajectory, TurnPlanner, TurnRequest, load_envelope

from .demos import DemoSet, heliturn_version, source_entry
from .extract import CATEGORIES, SegmentConfig, extract_turns
from .logs import flights_from_paths, read_log
from .postprocess import PostprocessConfig, postprocess
from .record import FlightRecord, LogFormatError
from .tuners import PlannerSource, TrajectorySource, TuneResult, accepts, cross_validate, tune
from .weights_file import write_weights


class NoUsableTurns(ValueError):
    """The logs contain no turn that survives extraction and post-processing.

    A readable log without a usable turn is a result, not an input error:
    ``extraction`` holds the whole report (every candidate and why it was
    rejected); it is None when the demonstration set itself is empty.
    """

    def __init__(self, message: str, extraction: "Extraction | None" = None):
        super().__init__(message)
        self.extraction = extraction


@dataclass
class Extraction:
    demo_set: DemoSet | None  # None when no turn was kept
    rows: list[dict[str, Any]]  # one per candidate turn: found, kept/discarded and why
    raw: list[Trajectory] = field(default_factory=list)  # kept candidates before post-processing
    processed: list[Trajectory] = field(default_factory=list)
    records: list[FlightRecord] = field(default_factory=list)  # one per flight read, in order
    flights: list[str] = field(default_factory=list)  # the label of each flight (file, or CSV set)
    trim_bank_deg: list[float] = field(default_factory=list)  # per flight: the bank of its straight flight
    heading_change_deg: float = 90.0
    tolerance_deg: float = 15.0

    @property
    def turns_found(self) -> int:
        return len(self.rows)

    @property
    def turns_kept(self) -> int:
        return sum(r["kept"] for r in self.rows)

    def reason_counts(self) -> dict[str, int]:
        """How many candidates ended in each verdict category (:data:`tuning.extract.CATEGORIES`), most first."""
        counts = Counter(r["category"] for r in self.rows)
        return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))

    def summary_line(self) -> str:
        """One line: what was found, kept, and why the rest was rejected (by count)."""
        where = ", ".join(self.flights) if len(self.flights) <= 3 else f"{len(self.flights)} flights"
        head = (f"{self.turns_kept} of {self.turns_found} candidate turns kept near "
                f"{self.heading_change_deg:g} +- {self.tolerance_deg:g} deg in {where}")
        rejected = {k: v for k, v in self.reason_counts().items() if k != "kept"}
        if not self.rows:
            return head + ": no bank excursion or yawing stretch in the log"
        if not rejected:
            return head
        return head + "; rejected: " + ", ".join(f"{v} {CATEGORIES.get(k, k)}" for k, v in rejected.items())

    def to_json(self) -> dict[str, Any]:
        ds = self.demo_set
        return {"turns_found": self.turns_found, "turns_kept": self.turns_kept,
                "heading_change_deg": self.heading_change_deg, "tolerance_deg": self.tolerance_deg,
                "flights": [{"flight": f, "source": r.source, "format": r.format, "duration_s": float(r.t[-1]),
                             "samples": len(r), "trim_bank_deg": trim, "notes": list(r.notes)}
                            for f, r, trim in zip(self.flights, self.records, self.trim_bank_deg)],
                "rejected_by_reason": {k: v for k, v in self.reason_counts().items() if k != "kept"},
                "turns": self.rows,
                "upsilon_mean_deg_s": math.degrees(ds.mean_upsilon) if ds is not None and len(ds) else None,
                "upsilon_std_deg_s": math.degrees(ds.std_upsilon) if ds is not None and len(ds) > 1 else None}


def extract_demos(paths: Sequence[str | Path], heading_change_deg: float = 90.0, tolerance_deg: float = 15.0,
                  direction: str = "any", mirror_left: bool = True,
                  segment_config: SegmentConfig = SegmentConfig(),
                  post_config: PostprocessConfig = PostprocessConfig(),
                  aircraft: str | None = None) -> Extraction:
    """Logs -> post-processed demonstrations.

    ``paths`` are log files, folders and mavlogdump CSV files, grouped into
    flights by :func:`tuning.logs.flights_from_paths`. ``aircraft`` (a profile
    name or TOML path) is recorded in the set as the demonstrating aircraft,
    whose envelope the tuner then plans in; extraction itself depends on no
    aircraft.

    Raises
    ------
    LogFormatError
        A log that cannot be read.
    NoUsableTurns
        The logs were read but no turn survived; ``.extraction`` has the report.
    """
    if not paths:
        raise ValueError("no flight logs given")
    rows: list[dict[str, Any]] = []
    candidates: list[Trajectory] = []
    row_of: dict[int, dict[str, Any]] = {}
    sources = []
    records: list[FlightRecord] = []
    trims: list[float] = []
    flights = flights_from_paths(paths)
    for flight in flights:
        rec = read_log(list(flight.paths) if len(flight.paths) > 1 else flight.paths[0])
        records.append(rec)
        sources.extend(source_entry(p) for p in flight.paths)
        report = extract_turns(rec, heading_change_deg=heading_change_deg, tolerance_deg=tolerance_deg,
                               config=segment_config, direction=direction)
        trims.append(report.trim_bank_deg)
        for c in report.candidates:
            row = {"flight": flight.label, "source": rec.source, "t_start_s": c.t_start_s, "t_end_s": c.t_end_s,
                   "heading_change_deg": c.heading_change_deg, "peak_bank_deg": c.peak_bank_deg,
                   "mean_speed_kt": c.mean_speed_mps / KT_TO_MPS,
                   "flight_path_angle_deg": c.flight_path_angle_deg,
                   "coordination_ratio": c.coordination_ratio if math.isfinite(c.coordination_ratio) else None,
                   "upsilon_deg_s": None, "kept": bool(c.kept), "category": c.category, "reason": c.reason}
            rows.append(row)
            if c.kept and c.demonstration is not None:
                d = c.demonstration
                if mirror_left and d.delta_psi < 0:
                    d = d.mirrored()
                    d.meta["mirrored"] = True
                row_of[len(candidates)] = row
                candidates.append(d)
    processed, prep = postprocess(candidates, post_config)
    ids = list(prep.steps.keys())
    discarded = prep.discarded
    by_id = {d.meta.get("id"): d for d in processed}
    for i, did in enumerate(ids):
        row = row_of[i]
        if did in discarded:
            r = discarded[did]
            row["kept"] = False
            row["category"] = "postprocess"
            row["reason"] = f"post-processing ({r.step}): {r.reason}"
        elif did in by_id:
            row["upsilon_deg_s"] = math.degrees(by_id[did].upsilon)
            row["reason"] = row["reason"] or "kept"
    extraction = Extraction(None, rows, raw=candidates, processed=list(processed), records=records,
                            flights=[f.label for f in flights], trim_bank_deg=trims,
                            heading_change_deg=heading_change_deg,
                            tolerance_deg=tolerance_deg)
    if not processed:
        raise NoUsableTurns(f"no usable turns: {extraction.summary_line()}", extraction)
    settings = {"heading_change_deg": heading_change_deg, "tolerance_deg": tolerance_deg,
                "direction": direction, "mirror_left": mirror_left, **_plain(asdict(segment_config))}
    if aircraft is not None:
        settings["aircraft"] = _aircraft_ref(aircraft)
    extraction.demo_set = DemoSet(
        demonstrations=tuple(processed), kind="flight", sources=tuple(sources), extraction=settings,
        postprocess=_plain(asdict(post_config)), heliturn_version=heliturn_version(),
    )
    return extraction


def _aircraft_ref(aircraft: str) -> str:
    """A bundled profile name as it is; a TOML path made absolute, so the set can be tuned from anywhere."""
    return str(Path(aircraft).resolve()) if aircraft.endswith(".toml") or os.sep in aircraft else aircraft


def demo_aircraft(demos: DemoSet, default: str = DEFAULT_AIRCRAFT) -> str:
    """The demonstrating aircraft recorded in a set (see :func:`extract_demos`), else ``default``."""
    value = demos.extraction.get("aircraft")
    return value if isinstance(value, str) and value else default


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (v if isinstance(v, (int, float, str, bool)) or v is None else str(v)) for k, v in d.items()}


def demo_request(demos: DemoSet, altitude_ft: float = 1000.0) -> TurnRequest:
    """The turn the demonstrations fly: their mean heading change and mean speed."""
    dpsi = float(np.mean([math.degrees(d.delta_psi) for d in demos.demonstrations]))
    v = float(np.mean([np.mean(d.v) for d in demos.demonstrations]))
    dpsi = float(np.clip(round(dpsi, 1), -179.9, 180.0))
    return TurnRequest(airspeed_kt=round(v / KT_TO_MPS, 1), heading_change_deg=dpsi, altitude_ft=altitude_ft)


def learn_weights(demos: DemoSet, *, method: str = "bracket", source: TrajectorySource | None = None,
                  request: TurnRequest | None = None, aircraft: str = DEFAULT_AIRCRAFT, nodes: int = 100,
                  epsilon_sigmas: float = 1.0, cv_folds: int = 5, source_name: str = "planned",
                  on_iteration: Callable[[dict], None] | None = None,
                  extra_provenance: dict[str, Any] | None = None) -> tuple[TuneResult, dict[str, Any]]:
    """Tune on ``demos``; returns the result and the learned-weights document sections."""
    if len(demos) == 0:
        raise NoUsableTurns("the demonstration set is empty")
    request = request or demo_request(demos)
    planner = TurnPlanner(load_envelope(aircraft), nodes)
    src = source or PlannerSource(planner, request)
    ups = demos.upsilons()
    res = tune(float(np.mean(ups)), src, method, on_iteration=on_iteration)
    validation = None
    if len(ups) >= 2 and cv_folds >= 2:
        cv = cross_validate(ups, lambda: PlannerSource(planner, request), k=cv_folds, method="bracket")
        validation = {"k": cv["k"], "train_error_pct": cv["train_error_pct"], "test_error_pct": cv["test_error_pct"],
                      "on": "planned turns"}
    sections = {
        "result": {k: v for k, v in res.summary().items() if v is not None} | {"source": source_name},
        "criterion": criterion_section(res, ups, epsilon_sigmas),
        "validation": validation,
        "provenance": {"demo_set_hash": demos.content_hash(), "demo_sources": [dict(s) for s in demos.sources],
                       "demonstrations": len(demos), "request_airspeed_kt": request.airspeed_kt,
                       "request_heading_change_deg": request.heading_change_deg, "aircraft": aircraft,
                       "nodes": nodes} | (extra_provenance or {}),
    }
    return res, sections


def criterion_section(res: TuneResult, demo_upsilons: Sequence[float], epsilon_sigmas: float = 1.0) -> dict[str, Any]:
    """The paper's acceptance criterion for a tuning result, as written into the weights file."""
    ups = np.asarray(demo_upsilons, dtype=float)
    if ups.size > 1:
        ok, diff, eps = accepts(res.upsilon_learned, ups, epsilon_sigmas=epsilon_sigmas)
    else:  # one demonstration has no spread: the criterion is the tuner's own convergence
        ok, diff, eps = res.converged, abs(res.upsilon_learned - float(ups.mean())), 0.0
    return {"rule": "|upsilon(generated) - mean(upsilon(demos))| <= epsilon", "epsilon_sigmas": epsilon_sigmas,
            "epsilon_deg_s": math.degrees(eps), "difference_deg_s": math.degrees(diff), "accepted": bool(ok)}


def save_learned(path: str | Path, res: TuneResult, sections: dict[str, Any]) -> Path:
    return write_weights(path, res.weights, result=sections["result"], provenance=sections["provenance"],
                         criterion=sections["criterion"], validation=sections["validation"])


__all__ = ["Extraction", "LogFormatError", "NoUsableTurns", "demo_aircraft", "demo_request", "extract_demos",
           "learn_weights",
           "criterion_section", "save_learned"]

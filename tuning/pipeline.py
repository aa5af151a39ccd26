"""From flight logs on disk to a demonstration set on disk, and from demonstrations to learned weights.

``extract_demos``: read each log, cut out the turns near the requested
heading change, mirror left turns onto right ones (the paper pools turns of one
heading change), post-process (section 3.3) and collect the provenance.
``learn_weights``: tune on a demonstration set with a trajectory source.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from planner import KT_TO_MPS, Trajectory, TurnPlanner, TurnRequest, load_envelope

from .demos import DemoSet, heliturn_version, source_entry
from .extract import SegmentConfig, extract_turns
from .logs import read_log
from .postprocess import PostprocessConfig, postprocess
from .record import LogFormatError
from .tuners import PlannerSource, TrajectorySource, TuneResult, accepts, cross_validate, tune
from .weights_file import write_weights


class NoUsableTurns(ValueError):
    """The logs contain no turn that survives extraction and post-processing."""


@dataclass
class Extraction:
    demo_set: DemoSet
    rows: list[dict[str, Any]]  # one per candidate turn: found, kept/discarded and why
    raw: list[Trajectory] = field(default_factory=list)  # kept candidates before post-processing
    processed: list[Trajectory] = field(default_factory=list)

    @property
    def turns_found(self) -> int:
        return len(self.rows)

    @property
    def turns_kept(self) -> int:
        return sum(r["kept"] for r in self.rows)

    def to_json(self) -> dict[str, Any]:
        return {"turns_found": self.turns_found, "turns_kept": self.turns_kept, "turns": self.rows,
                "upsilon_mean_deg_s": math.degrees(self.demo_set.mean_upsilon) if len(self.demo_set) else None,
                "upsilon_std_deg_s": math.degrees(self.demo_set.std_upsilon) if len(self.demo_set) > 1 else None}


def extract_demos(paths: Sequence[str | Path], heading_change_deg: float = 90.0, tolerance_deg: float = 15.0,
                  direction: str = "any", mirror_left: bool = True,
                  segment_config: SegmentConfig = SegmentConfig(),
                  post_config: PostprocessConfig = PostprocessConfig()) -> Extraction:
    """Logs -> post-processed demonstrations. Raises LogFormatError for a bad log, NoUsableTurns for none."""
    if not paths:
        raise ValueError("no flight logs given")
    rows: list[dict[str, Any]] = []
    candidates: list[Trajectory] = []
    row_of: dict[int, dict[str, Any]] = {}
    sources = []
    for p in paths:
        rec = read_log(p)
        sources.append(source_entry(p))
        report = extract_turns(rec, heading_change_deg=heading_change_deg, tolerance_deg=tolerance_deg,
                               config=segment_config, direction=direction)
        for c in report.candidates:
            row = {"source": str(p), "t_start_s": c.t_start_s, "t_end_s": c.t_end_s,
                   "heading_change_deg": c.heading_change_deg, "peak_bank_deg": c.peak_bank_deg,
                   "mean_speed_kt": c.mean_speed_mps / KT_TO_MPS, "upsilon_deg_s": None, "kept": bool(c.kept),
                   "reason": c.reason}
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
            row["reason"] = f"post-processing ({r.step}): {r.reason}"
        elif did in by_id:
            row["upsilon_deg_s"] = math.degrees(by_id[did].upsilon)
            row["reason"] = row["reason"] or "kept"
    if not processed:
        found = len(rows)
        raise NoUsableTurns(
            f"no usable {heading_change_deg:g} deg turns in {', '.join(str(p) for p in paths)} "
            f"({found} candidate turn(s), none kept"
            + (f": first rejected because {rows[0]['reason']}" if rows else "") + ")")
    demo_set = DemoSet(
        demonstrations=tuple(processed), kind="flight", sources=tuple(sources),
        extraction={"heading_change_deg": heading_change_deg, "tolerance_deg": tolerance_deg,
                    "direction": direction, "mirror_left": mirror_left, **_plain(asdict(segment_config))},
        postprocess=_plain(asdict(post_config)), heliturn_version=heliturn_version(),
    )
    return Extraction(demo_set, rows, raw=candidates, processed=list(processed))


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (v if isinstance(v, (int, float, str, bool)) or v is None else str(v)) for k, v in d.items()}


def demo_request(demos: DemoSet, altitude_ft: float = 1000.0) -> TurnRequest:
    """The turn the demonstrations fly: their mean heading change and mean speed."""
    dpsi = float(np.mean([math.degrees(d.delta_psi) for d in demos.demonstrations]))
    v = float(np.mean([np.mean(d.v) for d in demos.demonstrations]))
    dpsi = float(np.clip(round(dpsi, 1), -179.9, 180.0))
    return TurnRequest(airspeed_kt=round(v / KT_TO_MPS, 1), heading_change_deg=dpsi, altitude_ft=altitude_ft)


def learn_weights(demos: DemoSet, *, method: str = "bracket", source: TrajectorySource | None = None,
                  request: TurnRequest | None = None, aircraft: str = "ah1s", nodes: int = 100,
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


__all__ = ["Extraction", "LogFormatError", "NoUsableTurns", "demo_request", "extract_demos", "learn_weights",
           "criterion_section", "save_learned"]

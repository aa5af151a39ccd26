"""Learning weights past the paper: a chosen smoothness term, a chosen matcher, and a bootstrap interval.

:func:`learn` is what ``heliturn tune`` calls. With the defaults (smoothness
``phi_ddot_sq``, ``match="upsilon"``, no bootstrap) it is exactly
:func:`tuning.pipeline.learn_weights`, plus the profile RMS of the answer. With
another smoothness term every planned turn, the cross-validation included,
uses that term. ``match="profile"`` fits the demonstrations' mean time-aligned
profile (:mod:`tuning.profile`). ``bootstrap=N`` resamples the demonstrations
N times with replacement and tunes on each resample (:func:`bootstrap`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from aircraft import DEFAULT_AIRCRAFT
from planner import DEFAULT_SMOOTHNESS, Trajectory, TurnPlanner, TurnRequest, Weights, load_envelope
from planner.nlp import check_smoothness

from .demos import DemoSet
from .profile import ProfileSource, match_profile, mean_profile, profile_rms
from .tuners import LOG10_RATIO_MAX, LOG10_RATIO_MIN, PlannerSource, TrajectorySource, TuneResult, cross_validate, tune
from .weights_file import write_weights

MATCHES = ("upsilon", "profile")
CONFIDENCE = 0.95
_END_TOLERANCE_DECADES = 0.01


def _check_match(match: str) -> str:
    if match not in MATCHES:
        raise ValueError(f"unknown match {match!r} (expected one of {', '.join(MATCHES)})")
    return match


def fit_once(demos: Sequence[Trajectory], planner: TurnPlanner, request: TurnRequest, *, method: str = "bracket",
             match: str = "upsilon", initial: Weights = Weights(500.0, 500.0),
             on_iteration: Callable[[dict], None] | None = None) -> TuneResult:
    """Tune on ``demos`` with planned turns, by upsilon or by profile; both figures are filled in."""
    ups = float(np.mean([d.upsilon for d in demos]))
    ref = mean_profile(demos)
    if _check_match(match) == "profile":
        return match_profile(ups, ProfileSource(planner, request, ref), initial=initial, on_iteration=on_iteration)
    res = tune(ups, PlannerSource(planner, request), method, initial=initial, on_iteration=on_iteration)
    res.profile_rms = profile_rms(planner.plan(request, res.weights).trajectory, ref)
    return res


def bootstrap(demos: Sequence[Trajectory], planner: TurnPlanner, request: TurnRequest, n: int, *, seed: int = 0,
              method: str = "bracket", match: str = "upsilon", start: Weights | None = None,
              confidence: float = CONFIDENCE,
              on_resample: Callable[[TuneResult], None] | None = None) -> dict[str, Any]:
    """Confidence interval of ``log10(w_t/w_s)`` and of the learned upsilon by resampling the demonstrations.

    Each of the ``n`` resamples draws ``len(demos)`` demonstrations with
    replacement from ``numpy.random.default_rng(seed)`` and is tuned like the
    full set (each search starts from ``start``, the full set's answer, so it
    needs few solves). The interval is the percentile interval at
    ``confidence``. When a resample's answer is not identifiable or the
    interval reaches an end of the ratio range, the result is *not
    identifiable* and ``saturated_end`` names the bound ("roll_rate",
    "duration"). ``on_resample`` is called with each resample's result as it
    is done (the CLI's progress).
    """
    if not isinstance(n, int) or isinstance(n, bool) or n < 2:
        raise ValueError(f"bootstrap needs an integer number of resamples >= 2, got {n!r}")
    if len(demos) < 2:
        raise ValueError(f"bootstrap needs at least 2 demonstrations, got {len(demos)}")
    rng = np.random.default_rng(seed)
    start = start or Weights(500.0, 500.0)
    lrs, ups, ends = [], [], []
    solves = 0
    for _ in range(n):
        idx = rng.integers(0, len(demos), len(demos))
        r = fit_once([demos[i] for i in idx], planner, request, method=method, match=match, initial=start)
        solves += r.solves
        lrs.append(float(np.clip(r.weights.log10_ratio, LOG10_RATIO_MIN, LOG10_RATIO_MAX)))
        ups.append(r.upsilon_learned)
        if not r.identifiable:
            ends.append(r.saturation or "unknown")
        if on_resample is not None:
            on_resample(r)
    a = (1.0 - confidence) / 2.0
    lo, hi = (float(q) for q in np.quantile(lrs, [a, 1.0 - a]))
    u_lo, u_hi = (float(q) for q in np.quantile(ups, [a, 1.0 - a]))
    if not ends and lo - LOG10_RATIO_MIN < _END_TOLERANCE_DECADES:
        ends.append("duration")
    if not ends and LOG10_RATIO_MAX - hi < _END_TOLERANCE_DECADES:
        ends.append("roll_rate")
    end = max(set(ends), key=ends.count) if ends else None
    demo_ups = np.array([d.upsilon for d in demos])
    return {
        "n": n, "seed": seed, "confidence": confidence, "match": match,
        "log10_ratio_lo": lo, "log10_ratio_hi": hi, "log10_ratio_median": float(np.median(lrs)),
        "upsilon_lo_deg_s": math.degrees(u_lo), "upsilon_hi_deg_s": math.degrees(u_hi),
        "upsilon_width_deg_s": math.degrees(u_hi - u_lo),
        "demos_upsilon_std_deg_s": math.degrees(float(np.std(demo_ups, ddof=1))),
        "demos_upsilon_range_deg_s": math.degrees(float(np.ptp(demo_ups))),
        "identifiable": end is None, "saturated_end": end,
        "not_identifiable_resamples": len(ends) if end is not None else 0,
        "planner_solves": solves,
    }


def learn(demos: DemoSet, *, method: str = "bracket", match: str = "upsilon", smoothness: str = DEFAULT_SMOOTHNESS,
          bootstrap_n: int = 0, seed: int = 0, source: TrajectorySource | None = None,
          request: TurnRequest | None = None, aircraft: str = DEFAULT_AIRCRAFT, nodes: int = 100,
          source_name: str = "planned", on_iteration: Callable[[dict], None] | None = None,
          extra_provenance: dict[str, Any] | None = None,
          on_resample: Callable[[TuneResult], None] | None = None) -> tuple[TuneResult, dict[str, Any]]:
    """Tune on ``demos``; returns the result and the learned-weights document sections (see the module docstring).

    ``on_resample``: called after each bootstrap resample (see :func:`bootstrap`).

    ``source`` (a flown source) is only accepted with the default smoothness and
    match and without bootstrap: it flies turns planned with the default term
    and scores them by upsilon.
    """
    from .pipeline import NoUsableTurns, criterion_section, demo_request, learn_weights

    check_smoothness(smoothness)
    _check_match(match)
    if source is not None and (smoothness != DEFAULT_SMOOTHNESS or match != "upsilon"):
        raise ValueError(f"a flown source flies the default smoothness term ({DEFAULT_SMOOTHNESS}) matched by "
                         f"upsilon; got smoothness {smoothness!r}, match {match!r}")
    if source is not None and bootstrap_n:
        raise ValueError("bootstrap resamples planned turns only: it is not available with a flown source")
    if len(demos) == 0:
        raise NoUsableTurns("the demonstration set is empty")
    request = request or demo_request(demos)
    planner = TurnPlanner(load_envelope(aircraft), nodes, smoothness=smoothness)
    trajs = list(demos.demonstrations)
    ups = demos.upsilons()
    provenance = (extra_provenance or {}) | {"match": match, "smoothness": smoothness}
    if match == "upsilon":
        own = smoothness != DEFAULT_SMOOTHNESS  # the pipeline's cross-validation plans with the default term
        res, sections = learn_weights(
            demos, method=method, source=source if source is not None or not own else PlannerSource(planner, request),
            request=request, aircraft=aircraft, nodes=nodes, cv_folds=0 if own else 5, source_name=source_name,
            on_iteration=on_iteration, extra_provenance=provenance)
        if own and len(ups) >= 2:
            cv = cross_validate(ups, lambda: PlannerSource(planner, request), k=5, method="bracket")
            sections["validation"] = {"k": cv["k"], "train_error_pct": cv["train_error_pct"],
                                      "test_error_pct": cv["test_error_pct"], "on": "planned turns"}
        res.match = "upsilon"
        res.profile_rms = profile_rms(planner.plan(request, res.weights).trajectory, mean_profile(trajs))
    else:
        res = fit_once(trajs, planner, request, method=method, match="profile", on_iteration=on_iteration)
        sections = {
            "criterion": criterion_section(res, ups),
            "validation": None,
            "provenance": {"demo_set_hash": demos.content_hash(), "demo_sources": [dict(s) for s in demos.sources],
                           "demonstrations": len(demos), "request_airspeed_kt": request.airspeed_kt,
                           "request_heading_change_deg": request.heading_change_deg, "aircraft": aircraft,
                           "nodes": nodes} | provenance,
        }
    boot = None
    if bootstrap_n:
        boot = bootstrap(trajs, planner, request, bootstrap_n, seed=seed, method=method, match=match,
                         start=res.weights, on_resample=on_resample)
        if not boot["identifiable"]:
            res.identifiable = False
            res.converged = False
            res.saturation = boot["saturated_end"]
            res.message = (f"the {100 * boot['confidence']:g} % bootstrap interval of log10(w_t/w_s) "
                           f"[{boot['log10_ratio_lo']:.4g}, {boot['log10_ratio_hi']:.4g}] reaches the "
                           f"{boot['saturated_end']} bound: weights are not identifiable")
    sections["result"] = ({k: v for k, v in res.summary().items() if v is not None}
                          | {"source": source_name, "smoothness": smoothness})
    sections["bootstrap"] = boot
    sections["smoothness"] = smoothness
    return res, sections


def interval_report(boot: dict[str, Any] | None, demo_upsilons_deg_s: Sequence[float] | None) -> dict[str, Any] | None:
    """What ``validate`` says about a weights file's bootstrap interval (``[bootstrap]``), or None without one.

    ``wider_than_demos`` compares the interval's width in upsilon with the
    demonstrations' spread, ``max - min`` of their upsilons (spread as in
    upsilon itself): weights whose plausible upsilons span more than the
    pilot's own turn-to-turn variation are not pinned down by the data,
    whatever the flights show.
    """
    if not boot:
        return None
    lo, hi = boot.get("upsilon_lo_deg_s"), boot.get("upsilon_hi_deg_s")
    out: dict[str, Any] = {k: boot.get(k) for k in ("n", "confidence", "log10_ratio_lo", "log10_ratio_hi",
                                                    "upsilon_lo_deg_s", "upsilon_hi_deg_s", "identifiable",
                                                    "saturated_end")}
    spread = None
    ups = np.asarray(demo_upsilons_deg_s if demo_upsilons_deg_s is not None else [], dtype=float)
    if ups.size > 1:
        spread = float(np.ptp(ups))
    elif boot.get("demos_upsilon_range_deg_s") is not None:
        spread = float(boot["demos_upsilon_range_deg_s"])
    width = float(hi - lo) if lo is not None and hi is not None else None
    out["upsilon_width_deg_s"] = width
    out["demos_upsilon_spread_deg_s"] = spread
    out["wider_than_demos"] = bool(width is not None and spread is not None and width > spread)
    conf = 100 * float(boot.get("confidence", CONFIDENCE))
    line = (f"{conf:g} % bootstrap interval ({boot.get('n')} resamples): log10(w_t/w_s) "
            f"[{boot.get('log10_ratio_lo', math.nan):.4f}, {boot.get('log10_ratio_hi', math.nan):.4f}], upsilon "
            f"[{lo:.3f}, {hi:.3f}] deg/s")
    if not boot.get("identifiable", True):
        line += f"; it reaches the {boot.get('saturated_end')} bound: the weights are not identifiable"
    if out["wider_than_demos"]:
        line += (f"; the interval ({width:.3f} deg/s) is wider than the demonstrations' spread "
                 f"(max - min {spread:.3f} deg/s): the demonstrations do not pin these weights down")
    out["line"] = line
    return out


def save(path: str | Path, res: TuneResult, sections: dict[str, Any]) -> Path:
    """Write the learned-weights file of :func:`learn` (with its smoothness term and bootstrap interval)."""
    return write_weights(path, res.weights, result=sections["result"], provenance=sections["provenance"],
                         criterion=sections["criterion"], validation=sections["validation"],
                         smoothness=sections["smoothness"], bootstrap=sections.get("bootstrap"))


__all__ = ["CONFIDENCE", "MATCHES", "bootstrap", "fit_once", "interval_report", "learn", "save"]

"""The weights-validation report: Markdown + PNG plots (+ the runs' .rrd files next to it)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from planner.atomic import atomic_write, write_text

if TYPE_CHECKING:
    from .reporting import Outcome
    from .validate import ValidationResult

FIG_DPI = 110  # with the figure sizes below: 1100-1400 px wide, readable without zooming


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> None:
    """Lay out, write ``fig`` as PNG replaced whole (never half a picture) and free it."""
    fig.tight_layout()
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, dpi=FIG_DPI, format="png")
    plt.close(fig)


def plot_upsilon_distribution(outcomes: Sequence[Outcome], demo_upsilons_deg_s: Sequence[float] | None,
                              path: Path, epsilon_deg_s: float | None = None) -> Path:
    plt = _plt()
    flown = [o.metrics.get("upsilon_flown_deg_s") for o in outcomes]
    flown = [f for f in flown if f is not None and math.isfinite(f)]
    fig, ax = plt.subplots(figsize=(10, 6))
    data, labels = [], []
    if demo_upsilons_deg_s:
        data.append(list(demo_upsilons_deg_s))
        labels.append(f"demonstrations (n={len(demo_upsilons_deg_s)})")
    if flown:
        data.append(flown)
        labels.append(f"flown: reconstructed, smoothed like the demos (n={len(flown)})")
    if data:
        ax.boxplot(data, tick_labels=labels, showmeans=True)
        for i, d in enumerate(data, start=1):
            ax.scatter(np.full(len(d), i) + np.random.default_rng(i).uniform(-0.08, 0.08, len(d)), d, s=14,
                       alpha=0.6, zorder=3)
        failed = [o.metrics.get("upsilon_flown_deg_s") for o in outcomes if not o.passed]
        failed = [f for f in failed if f is not None and math.isfinite(f)]
        if failed and flown:
            ax.scatter(np.full(len(failed), len(data)), failed, marker="x", s=60, color="tab:red", zorder=4,
                       label=f"failed runs (n={len(failed)})")
    if demo_upsilons_deg_s and epsilon_deg_s is not None:
        mu = float(np.mean(demo_upsilons_deg_s))
        ax.axhspan(mu - epsilon_deg_s, mu + epsilon_deg_s, color="tab:green", alpha=0.12,
                   label=f"criterion: mean(demos) ± ε = {mu:.2f} ± {epsilon_deg_s:.2f} deg/s")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=10)
    ax.set_ylabel("upsilon = max - min roll rate [deg/s]")
    ax.set_title("Flown turns (upsilon reconstructed and smoothed) vs demonstrations")
    ax.grid(alpha=0.3)
    _save(plt, fig, path)
    return path


def plot_profiles(outcomes: Sequence[Outcome], demos: Sequence[Any] | None, path: Path) -> Path:
    """Bank and roll-rate profiles of the flown turns over the demonstrations' (peaks aligned)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(11, 8), sharex=True)
    for d in demos or []:
        sgn = 1.0 if d.delta_psi >= 0 else -1.0
        t_pk = d.t[int(np.argmax(np.abs(d.phi)))]
        axes[0].plot(d.t - t_pk, sgn * np.degrees(d.phi), color="tab:blue", alpha=0.35, lw=1)
        axes[1].plot(d.t - t_pk, sgn * np.degrees(d.phi_dot), color="tab:blue", alpha=0.35, lw=1)
    for o in outcomes:
        p = o.profiles
        if not p.get("tau_s"):
            continue
        tau = np.asarray(p["tau_s"])
        bank = np.asarray(p["bank_deg"])
        sgn = 1.0 if float(np.sum(bank)) >= 0 else -1.0
        t_pk = tau[int(np.argmax(np.abs(bank)))]
        color = "tab:red" if o.passed else "black"
        axes[0].plot(tau - t_pk, sgn * bank, color=color, alpha=0.6, lw=1)
        if p.get("roll_rate_deg_s"):
            axes[1].plot(tau - t_pk, sgn * np.asarray(p["roll_rate_deg_s"]), color=color, alpha=0.6, lw=1)
    axes[0].set_ylabel("bank (turn direction +) [deg]")
    axes[1].set_ylabel("roll rate [deg/s]")
    axes[1].set_xlabel("time from bank peak [s]")
    axes[0].set_title("blue: demonstrations (post-processed), red: flown (passed), black: flown (FAILED)\n"
                      "flown roll rate: Kalman-smoother reconstruction, before the demos' polynomial smoothing",
                      fontsize=11)
    for a in axes:
        a.grid(alpha=0.3)
    _save(plt, fig, path)
    return path


def _numeric_checks(outcomes: Sequence[Outcome]) -> list[tuple[str, str]]:
    """(check name, unit) of every numeric check any run has, in first-seen order (the exit status is not one)."""
    seen: dict[str, str] = {}
    for o in outcomes:
        for c in o.checks:
            if isinstance(c.get("bound"), (int, float)) and not isinstance(c.get("bound"), bool):
                seen.setdefault(c["name"], c.get("unit", ""))
    return list(seen.items())


def check_label(name: str, unit: str) -> str:
    """A check's name as a reader wants it: ``airspeed_error_max_kt`` -> ``airspeed error max [kt]``."""
    base = name
    for suffix in ("_deg_s", "_deg", "_ft", "_kt", "_m", "_pct", "_s"):
        if base.endswith(suffix):
            base = base[: -len(suffix)]
            break
    return f"{base.replace('_', ' ')} [{unit}]" if unit else base.replace("_", " ")


def plot_margins(outcomes: Sequence[Outcome], path: Path) -> Path | None:
    """One panel per checked metric: every run's value, its limit (dashed line) and failed runs marked."""
    from .reporting import check_margin

    checks = _numeric_checks(outcomes)
    if not checks:
        return None
    plt = _plt()
    ncol = 2 if len(checks) > 1 else 1
    nrow = math.ceil(len(checks) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(14, 3.6 * nrow), squeeze=False)
    x = np.arange(len(outcomes))
    names = [o.name for o in outcomes] if len(outcomes) <= RUN_NAMES_ON_AXIS else []
    for k, (name, unit) in enumerate(checks):
        ax = axes[k // ncol][k % ncol]
        vals, lims, ok = [], [], []
        for o in outcomes:
            c = next((c for c in o.checks if c["name"] == name), None)
            v = c.get("value") if c else None
            vals.append(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan)
            lims.append(float(c["bound"]) if c else math.nan)
            ok.append(bool(c["passed"]) if c else True)
        vals_a, lims_a, ok_a = np.array(vals), np.array(lims), np.array(ok)
        ax.step(x, lims_a, where="mid", color="tab:red", ls="--", lw=1.5, label="limit")
        ax.scatter(x[ok_a], vals_a[ok_a], color="tab:green", s=28, zorder=3, label="passed")
        if (~ok_a).any():
            ax.scatter(x[~ok_a], np.nan_to_num(vals_a[~ok_a], nan=np.nanmax(lims_a)), color="tab:red", marker="X",
                       s=80, zorder=4, label="FAILED")
        margins = [check_margin({"value": v, "bound": b}) for v, b in zip(vals, lims)]
        finite = [m for m in margins if m is not None]
        worst = min(finite) if finite else None
        ax.set_title(check_label(name, unit) + (f": smallest margin {worst:+.3f} {unit}" if worst is not None else ""),
                     fontsize=11)
        ax.set_ylabel(unit)
        ax.set_ylim(bottom=0.0, top=max(np.nanmax(lims_a), np.nanmax(vals_a) if np.isfinite(vals_a).any() else 0) * 1.15)
        if len(x) <= RUN_NAMES_ON_AXIS:
            ax.set_xticks(x)
            ax.set_xticklabels(names, rotation=60, ha="right", fontsize=7)
        else:
            ax.set_xlabel("run (suite order, as in the report's table)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    for k in range(len(checks), nrow * ncol):
        axes[k // ncol][k % ncol].set_visible(False)
    fig.suptitle("Every checked metric of every run against its limit (margin = limit - value)", fontsize=13)
    _save(plt, fig, path)
    return path


NEAR_LIMIT_FRACTION = 0.05  # a check passed within 5 % of its limit is listed as a close call
CLOSE_CALLS_LISTED = 50  # the report lists the closest ones (a bounded heap: 1,000 runs may have hundreds)
RUN_NAMES_ON_AXIS = 80  # more runs than this: the margins plot numbers them instead of naming each


def _cell(c: dict[str, Any] | None) -> str:
    """``value / limit (margin)``, three decimals or as many as it takes to tell value from limit (5.9995 /
    6.0000); a failed check in bold."""
    from .expect import format_value_and_limit
    from .reporting import check_margin

    if c is None:
        return "-"
    v, b = c.get("value"), c.get("bound")
    m = check_margin(c)
    if m is None:
        text = f"{'-' if v is None else v} / {b}"
    else:
        a, bb = format_value_and_limit(float(v), float(b))
        d = max(3, len(a.partition(".")[2]))
        text = f"{float(v):.{d}f} / {float(b):.{d}f} ({m:+.{d}f})"
    return text if c["passed"] else f"**{text} FAIL**"


def close_calls(outcomes: Sequence[Outcome], fraction: float = NEAR_LIMIT_FRACTION, limit: int | None = None
                ) -> list[str]:
    """One line per passed check whose margin is under ``fraction`` of its limit, closest first (the
    ``limit`` closest only, when given)."""
    from .expect import format_value_and_limit
    from .reporting import check_margin

    import heapq

    def rows():
        for o in outcomes:
            for c in o.checks:
                m = check_margin(c)
                if m is None or not c["passed"] or not c["bound"] or m >= fraction * abs(float(c["bound"])):
                    continue
                a, b = format_value_and_limit(float(c["value"]), float(c["bound"]))
                d = len(a.partition(".")[2])
                yield (m / abs(float(c["bound"])),
                       f"{o.name}: {check_label(c['name'], c['unit'])} {a} within limit {b} by {m:.{d}f} "
                       f"{c['unit']} ({100 * m / abs(float(c['bound'])):.2g} % of the limit)")

    if limit is None:
        return [line for _, line in sorted(rows())]
    return [line for _, line in heapq.nsmallest(limit, rows())]  # a bounded heap, however many runs


def write_validation_report(report_dir: Path, result: ValidationResult, *, weights: Any, weights_file: Path,
                            demo_upsilons_deg_s: Sequence[float] | None, demos: Sequence[Any] | None,
                            demos_path: Path | None) -> Path:
    outcomes = result.outcomes
    report_dir.mkdir(parents=True, exist_ok=True)
    p1 = plot_upsilon_distribution(outcomes, demo_upsilons_deg_s, report_dir / "upsilon_distribution.png",
                                   result.epsilon_deg_s)
    p2 = plot_profiles(outcomes, demos, report_dir / "profiles.png")
    p3 = plot_margins(outcomes, report_dir / "margins.png")
    title = result.verdict + (" (not a GO: no dispersed runs)" if result.nominal else "")
    lines = [
        f"# Weights validation: {title}",
        "",
        f"- weights file: `{weights_file}` (w_t = {weights.w_t:.6g}, w_s = {weights.w_s:.6g}, "
        f"log10(w_t/w_s) = {weights.log10_ratio:.4f})",
        f"- demonstrations: `{demos_path}`" if demos_path else "- demonstrations: none given",
        f"- runs: {len(outcomes)}, passed {sum(o.passed for o in outcomes)}, "
        f"failed {sum(not o.passed for o in outcomes)}",
        "",
        "## What the verdict rests on",
        "",
    ]
    if result.nominal:
        lines += ["- **a nominal check**: `--monte-carlo 0` flew each scenario once, undispersed. That is not a "
                  "GO; a GO needs dispersed runs (`--monte-carlo N`, N >= 1).", ""]
    else:
        lines += [f"- {result.monte_carlo} dispersed runs per scenario ({len(result.seeds)} scenarios): each "
                  "scenario's own `[monte_carlo]` dispersions, or heliturn's defaults (wind 0-10 kt from any "
                  "direction, sensor noise x0.8-1.5, airspeed +-2 kt (1 sigma), turbulence seed)", ""]
    lines += ["| scenario | run seeds |", "|---|---|"]
    lines += [f"| {name} | {' '.join(map(str, seeds))} |" for name, seeds in result.seeds.items()]
    lines += [""]
    if result.reasons:
        lines += ["## Why not go", ""] + [f"- {r}" for r in result.reasons] + [""]
    near = close_calls(outcomes, limit=CLOSE_CALLS_LISTED)
    if near:
        lines += [f"## Close calls (passed within {100 * NEAR_LIMIT_FRACTION:g} % of the limit)", ""]
        lines += [f"- {line}" for line in near]
        lines += ([f"- (the {CLOSE_CALLS_LISTED} closest are listed; every margin is in the table below)"]
                  if len(near) == CLOSE_CALLS_LISTED else []) + [""]
    crit = result.criterion
    if crit is not None:
        lines += ["## The criterion", "",
                  f"- rule: `{crit.rule}`",
                  f"- upsilon compared: {crit.upsilon_compared}; the mean is over the runs whose heading change is "
                  f"within {crit.heading_match_tolerance_deg:g} deg of the demonstrations'",
                  f"- epsilon: {crit.epsilon_sigmas:g} sigma of the demonstrations' upsilons (sample standard "
                  f"deviation), from {crit.epsilon_sigmas_from}, floored at {100 * crit.epsilon_floor_fraction:g} % "
                  "of their mean"
                  + (f" = {result.epsilon_deg_s:.3f} deg/s" if result.epsilon_deg_s is not None else ""),
                  "- each run is also held to its scenario's expectations (the table below), among them "
                  "`upsilon_epsilon_sigmas`: that run's own upsilon against the demonstrations, at the sigmas "
                  "its scenario file sets", ""]
    if result.interval:  # the weights file's bootstrap interval (tuning.method.interval_report)
        lines += ["## Uncertainty of the weights", "", f"- {result.interval['line']}", ""]
    a = result.agreement
    if a is not None:
        lines += ["## Agreement with the demonstrations", "",
                  f"- mean flown upsilon {a.flown_mean_deg_s:.3f} deg/s over {a.flown_n} runs, demonstrations "
                  f"{a.demos_mean_deg_s:.3f} ± {a.demos_std_deg_s:.3f} deg/s",
                  f"- |difference| {a.difference_deg_s:.3f} deg/s vs epsilon {a.epsilon_deg_s:.3f} deg/s "
                  f"(margin {a.epsilon_deg_s - a.difference_deg_s:+.3f} deg/s): "
                  + ("cannot be resolved in flight" if a.unresolved_in_flight else
                     ("met" if a.accepted else "NOT met")), ""]
        if a.unresolved_in_flight:
            lines[-1:-1] = [f"- not judged: {a.unresolved_in_flight}"]
    checks = _numeric_checks(outcomes)
    lines += ["## Runs", "",
              "Each checked metric as `value / limit (margin)`, margin = limit - value (negative: failed by that much).",
              "",
              "| run | seed | result | exit | " + " | ".join(check_label(n, u) for n, u in checks)
              + " | reason | recording |",
              "|" + "---|" * (6 + len(checks))]
    for o in outcomes:
        by = {c["name"]: c for c in o.checks}
        reason = "; ".join(o.failures) or ""
        rrd = o.files.get("rrd")
        lines.append(f"| {o.name} | {o.seed} | {'pass' if o.passed else '**FAIL**'} | {o.status} | "
                     + " | ".join(_cell(by.get(n)) for n, _ in checks)
                     + f" | {reason} | {Path(rrd).name if rrd else ''} |")
    lines += ["", "## Plots", ""]
    if p3 is not None:
        lines += [f"![margins: every checked metric against its limit]({p3.name})", ""]
    lines += [f"![upsilon distribution]({p1.name})", "", f"![profiles]({p2.name})", "",
              "Open a run's recording with `rerun <file>.rrd`.", ""]
    md = report_dir / "report.md"
    write_text(md, "\n".join(lines))
    return md

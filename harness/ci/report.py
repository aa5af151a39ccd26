"""The weights-validation report: Markdown + PNG plots (+ the runs' .rrd files next to it)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from planner.atomic import atomic_write, write_text

if TYPE_CHECKING:
    from .reporting import Outcome
    from .validate import Agreement


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_upsilon_distribution(outcomes: Sequence[Outcome], demo_upsilons_deg_s: Sequence[float] | None,
                              path: Path, epsilon_deg_s: float | None = None) -> Path:
    plt = _plt()
    flown = [o.metrics.get("upsilon_flown_deg_s") for o in outcomes]
    flown = [f for f in flown if f is not None and math.isfinite(f)]
    fig, ax = plt.subplots(figsize=(7, 4))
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
            ax.scatter(np.full(len(d), i) + np.random.default_rng(i).uniform(-0.08, 0.08, len(d)), d, s=10,
                       alpha=0.6, zorder=3)
    if demo_upsilons_deg_s and epsilon_deg_s is not None:
        mu = float(np.mean(demo_upsilons_deg_s))
        ax.axhspan(mu - epsilon_deg_s, mu + epsilon_deg_s, color="tab:green", alpha=0.12,
                   label=f"criterion: mean(demos) ± ε = {mu:.2f} ± {epsilon_deg_s:.2f} deg/s")
        ax.legend(loc="best", fontsize=8)
    ax.set_ylabel("upsilon = max - min roll rate [deg/s]")
    ax.set_title("Flown turns vs demonstrations")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_write(path, "wb") as fh:  # replaced whole, never half a picture
        fig.savefig(fh, dpi=90, format="png")
    plt.close(fig)
    return path


def plot_profiles(outcomes: Sequence[Outcome], demos: Sequence[Any] | None, path: Path) -> Path:
    """Bank and roll-rate profiles of the flown turns over the demonstrations' (peaks aligned)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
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
    axes[0].set_title("blue: demonstrations (post-processed), red: flown (passed), black: flown (failed)\n"
                      "flown roll rate: Kalman-smoother reconstruction, before the demos' polynomial smoothing",
                      fontsize=9)
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_write(path, "wb") as fh:  # replaced whole, never half a picture
        fig.savefig(fh, dpi=90, format="png")
    plt.close(fig)
    return path


def write_validation_report(report_dir: Path, *, go: bool, reasons: list[str], weights: Any, weights_file: Path,
                            outcomes: Sequence[Outcome], demo_upsilons_deg_s: Sequence[float] | None,
                            demos: Sequence[Any] | None, epsilon_deg_s: float | None, agreement: Agreement | None,
                            demos_path: Path | None, interval: dict[str, Any] | None = None) -> Path:
    report_dir.mkdir(parents=True, exist_ok=True)
    p1 = plot_upsilon_distribution(outcomes, demo_upsilons_deg_s, report_dir / "upsilon_distribution.png",
                                   epsilon_deg_s)
    p2 = plot_profiles(outcomes, demos, report_dir / "profiles.png")
    lines = [
        f"# Weights validation: {'GO' if go else 'NO-GO'}",
        "",
        f"- weights file: `{weights_file}` (w_t = {weights.w_t:.6g}, w_s = {weights.w_s:.6g}, "
        f"log10(w_t/w_s) = {weights.log10_ratio:.4f})",
        f"- demonstrations: `{demos_path}`" if demos_path else "- demonstrations: none given",
        f"- runs: {len(outcomes)}, passed {sum(o.passed for o in outcomes)}, "
        f"failed {sum(not o.passed for o in outcomes)}",
        "",
    ]
    if reasons:
        lines += ["## Why not go", ""] + [f"- {r}" for r in reasons] + [""]
    if interval:  # the weights file's bootstrap interval (tuning.method.interval_report)
        lines += ["## Uncertainty of the weights", "", f"- {interval['line']}", ""]
    if agreement is not None:
        lines += ["## Agreement with the demonstrations (paper's criterion on the flown turns)", "",
                  f"- mean flown upsilon {agreement.flown_mean_deg_s:.3f} deg/s, demonstrations "
                  f"{agreement.demos_mean_deg_s:.3f} ± {agreement.demos_std_deg_s:.3f} deg/s",
                  f"- |difference| {agreement.difference_deg_s:.3f} deg/s vs epsilon {agreement.epsilon_deg_s:.3f}"
                  f" deg/s: {'met' if agreement.accepted else 'NOT met'}", ""]
    lines += ["## Runs", "", "| run | result | exit | bank err max deg | sideslip max deg | alt dev max ft | "
              "upsilon flown deg/s | reason | recording |", "|---|---|---|---|---|---|---|---|---|"]
    for o in outcomes:
        m = o.metrics

        def f(k: str) -> str:
            v = m.get(k)
            return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.2f}"

        reason = "; ".join(o.failures) or ""
        rrd = o.files.get("rrd")
        rel = Path(rrd).name if rrd else ""
        lines.append(f"| {o.name} | {'pass' if o.passed else '**FAIL**'} | {o.status} | "
                     f"{f('bank_max_err_deg')} | {f('sideslip_max_deg')} | {f('altitude_max_dev_ft')} | "
                     f"{f('upsilon_flown_deg_s')} | {reason} | {rel} |")
    lines += ["", "## Plots", "", f"![upsilon distribution]({p1.name})", "", f"![profiles]({p2.name})", "",
              "Open a run's recording with `rerun <file>.rrd`.", ""]
    md = report_dir / "report.md"
    write_text(md, "\n".join(lines))
    return md

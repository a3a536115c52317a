"""Figures of the paper-000 report, drawn with matplotlib's Agg canvas (no display, no pyplot)."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .report_stats import PHASE_POINTS, EscRun, SpeedSweep, lowess

BLUE, RED = "#1f5fbf", "#c0302b"


def _save(fig: Figure, path: str) -> str:
    FigureCanvasAgg(fig)
    fig.savefig(path, format="png", dpi=110)
    return path


def fig5(sweep: SpeedSweep, path: str) -> str:
    """Box plot of EMG area per lever length, plus the no-spring box (paper Fig. 5)."""
    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    ax = fig.add_subplot()
    data = [sweep.samples[round(lv * 1000)] for lv in sweep.levers_m]
    labels = [f"{lv * 100:g}" for lv in sweep.levers_m]
    if len(sweep.no_spring):
        data.append(sweep.no_spring)
        labels.append("NS")
    pos = np.arange(1, len(data) + 1)
    ax.boxplot(data, positions=pos, widths=0.6, showfliers=True,
               flierprops={"marker": "+", "markersize": 4, "markeredgecolor": RED},
               medianprops={"color": RED})
    ax.set_xticks(pos, labels)
    opt = sweep.levers_m.index(sweep.optimum_m) + 1
    ax.axvspan(opt - 0.4, opt + 0.4, color=BLUE, alpha=0.12, lw=0)
    ax.set_xlabel("lever-arm length L (cm)")
    ax.set_ylabel("EMG area per gait cycle (MVC·s)")
    bound = " (at a bound)" if sweep.optimum_at_bound else ""
    ax.set_title(f"Baseline at {sweep.speed:.2f} m/s: lowest median at "
                 f"L = {sweep.optimum_m * 100:g} cm{bound}", fontsize=10)
    return _save(fig, path)


def fig8(sweep: SpeedSweep, path: str) -> str:
    """EMG area per cycle against lever length, with a least-squares line and Pearson's ρ over
    each two successive levers (paper Fig. 8)."""
    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    ax = fig.add_subplot()
    for lv in sweep.levers_m:
        v = sweep.samples[round(lv * 1000)]
        spread = np.linspace(-0.15, 0.15, len(v)) if len(v) > 1 else np.zeros(len(v))
        ax.plot(lv * 100 + spread, v, ".", color=BLUE, alpha=0.25, markersize=3)
    top = max(float(np.max(sweep.samples[round(lv * 1000)])) for lv in sweep.levers_m)
    for a, b, _, rho in sweep.successive_correlations():
        lever, area = sweep.pooled(a, b)
        slope, intercept = np.polyfit(lever * 100, area, 1)
        ax.plot([a * 100, b * 100], [slope * a * 100 + intercept, slope * b * 100 + intercept],
                color=RED, lw=1.6)
        ax.text(50 * (a + b), top, f"ρ = {rho:.2f}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks([lv * 100 for lv in sweep.levers_m], [f"{lv * 100:g}" for lv in sweep.levers_m])
    ax.set_xlabel("lever-arm length L (cm)")
    ax.set_ylabel("EMG area per gait cycle (MVC·s)")
    ax.set_title(f"Baseline at {sweep.speed:.2f} m/s: correlation between successive levers",
                 fontsize=10)
    return _save(fig, path)


def fig6(run: EscRun, path: str) -> str:
    """Lever length and objective per ESC iteration, speed changes marked (paper Fig. 6)."""
    it = run.iterations
    fig = Figure(figsize=(8.0, 4.2), layout="constrained")
    ax = fig.add_subplot()
    x = it["iteration"]
    ax.plot(x, it["objective"], ".", color=BLUE, ms=3, alpha=0.6, label="EMG area (3 cycles)")
    ax.plot(x, lowess(x, it["objective"]), "-", color=BLUE, lw=1.6)
    ax.set_xlabel("ESC iteration")
    ax.set_ylabel("EMG area per iteration (MVC·s)", color=BLUE)
    ax2 = ax.twinx()
    ax2.plot(x, it["lever"] * 100, ".", color=RED, ms=3, alpha=0.6, label="lever length")
    ax2.plot(x, lowess(x, it["lever"]) * 100, "-", color=RED, lw=1.6)
    ax2.set_ylabel("lever-arm length L (cm)", color=RED)
    for c in run.change_iterations:
        ax.axvline(c, color="k", ls="--", lw=1)
    speeds = " / ".join(f"{r.speed:g}" for r in run.regimes)
    ax.set_title(f"{run.label}: ESC adaptation ({speeds} m/s); dashed: speed changes",
                 fontsize=10)
    return _save(fig, path)


def fig7(run: EscRun, path: str) -> str:
    """Mean TA and soleus envelopes over the gait cycle, first vs last minute (paper Fig. 7)."""
    keys = [k for k in ("TA", "soleus") if k in run.muscles]
    regimes = sorted(run.envelopes)
    fig = Figure(figsize=(4.2 * len(keys), 3.0 * len(regimes) + 0.4), layout="constrained")
    axes = fig.subplots(len(regimes), len(keys), squeeze=False)
    phase = np.linspace(0, 100, PHASE_POINTS)
    for row, ri in enumerate(regimes):
        first, last = run.envelopes[ri]
        for col, key in enumerate(keys):
            ax = axes[row][col]
            for win, color in ((first, BLUE), (last, RED)):
                c = win.curves[key]
                if len(c) == 0:
                    continue
                m, s = c.mean(0), c.std(0)
                ax.plot(phase, m, color=color,
                        label=f"{win.label} {win.t1 - win.t0:.0f} s ({len(c)} cycles)")
                ax.fill_between(phase, m - s, m + s, color=color, alpha=0.12, lw=0)
            r = run.regimes[ri]
            ax.set_title(f"{run.muscles[key]}, regime {ri + 1} ({r.speed:g} m/s)", fontsize=9)
            ax.set_xlabel(f"gait cycle of the {run.leg} leg (%)")
            ax.set_ylabel("envelope (MVC)")
            ax.legend(fontsize=7)
    return _save(fig, path)

"""PNG figures with matplotlib (Agg): the Fig. 5 commitment grid and the trade-off plot."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fscuc.report.data import ReportData, pareto, risk


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def commitment_png(d: ReportData, pmax: np.ndarray, path: Path) -> Path:
    """Fig. 5: unit × hour, hollow circle = off, filled = on with opacity = P/Pmax."""
    plt = _plt()
    names = list(d.schedules)
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 6.5), squeeze=False,
                             sharey=True)
    for ax, name in zip(axes[0], names):
        u, p = d.schedules[name]["u"], d.schedules[name]["p"]
        t_n, g_n = u.shape
        tt, gg = np.meshgrid(np.arange(t_n), np.arange(g_n), indexing="ij")
        off = u < 0.5
        # hours 0-based as the store's ``hour``; units numbered 1.. as in the text grid
        ax.scatter(gg[off] + 1, tt[off], s=60, facecolors="none", edgecolors="0.4")
        share = np.clip(np.where(off, 0, p / np.where(pmax > 0, pmax, 1)), 0, 1)
        colors = np.zeros((int((~off).sum()), 4))
        colors[:, 2] = 0.6
        colors[:, 3] = 0.15 + 0.85 * share[~off]
        ax.scatter(gg[~off] + 1, tt[~off], s=60, c=colors, edgecolors="navy")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("unit")
        ax.set_xticks(range(1, g_n + 1))
        ax.invert_yaxis()
    axes[0][0].set_ylabel("hour (0-based)")
    fig.suptitle(f"{d.study['name']} ({d.study['study_hash']}): commitment, "
                 f"opacity = P/Pmax", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def tradeoff_points(d: ReportData) -> list[tuple[str, float, float, float]]:
    """``(case, cost k$, solve s, risk)`` of every case with a schedule cost and a known risk
    (see :func:`fscuc.report.data.risk`: unchecked trips count as violations; a case whose
    re-simulation is missing is not placed, rather than placed at zero risk)."""
    out = []
    for c in d.cases:
        r = risk(d, c)[0] if c["objective"] is not None else None
        if r is not None:
            out.append((c["item"], c["objective"] / 1e3, c["wall_s"] or 0.0, r))
    return out


def tradeoff_png(d: ReportData, path: Path) -> Path:
    """Each case: simulated violations against UC cost and against solve time; Pareto marked."""
    plt = _plt()
    pts = tradeoff_points(d)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
    names = [p[0] for p in pts]
    cost, wall, risk_ = [p[1] for p in pts], [p[2] for p in pts], [p[3] for p in pts]
    front = pareto(list(zip(cost, risk_)))
    for ax, xs, xlabel in ((a1, cost, "UC cost (k$)"), (a2, wall, "solve time (s)")):
        for name, x, r, f in zip(names, xs, risk_, front):
            ax.scatter([x], [r], s=70, marker="*" if f else "o",
                       color="crimson" if f else "steelblue")
            ax.annotate(name, (x, r), fontsize=7, xytext=(4, 4), textcoords="offset points")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("simulated violations + unchecked (unit-hours)" if d.validated
                      else "false-secure rate")
        ax.grid(alpha=0.3)
    if any(front):
        line = sorted((x, r) for x, r, f in zip(cost, risk_, front) if f)
        a1.plot(*zip(*line), color="crimson", lw=1, alpha=0.6)
    fig.suptitle(f"{d.study['name']} ({d.study['study_hash']}): conservativeness vs cost "
                 f"(★ Pareto)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

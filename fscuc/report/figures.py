"""PNG figures with matplotlib (Agg): the Fig. 5 commitment grid, the trade-off plot, each
case's simulated nadir by hour, and the closed loops' convergence."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fscuc.report.data import ReportData, pareto, risk

#: one marker per validation simulator, in the order of a case's validations
SIM_MARKERS = "os^Dv<>"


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
        bad = np.flatnonzero(d.schedules[name].get("violation", np.zeros(t_n, bool)))
        ax.scatter(np.full(len(bad), g_n + 0.9), bad, s=50, marker="<", color="red")
        sim = d.schedules[name].get("simulator")
        ax.set_title(d.schedules[name].get("label", name)
                     + (f"\n◀ violation ({sim})" if len(bad) else ""), fontsize=9)
        ax.set_xlabel("unit")
        ax.set_xticks(range(1, g_n + 1))
        ax.set_xlim(0.4, g_n + 1.4)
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


def _label_groups(ax, xs: list[float], ys: list[float], tol: float = 0.04
                  ) -> list[tuple[float, float, list[int]]]:
    """The points' indices grouped where they would overlap (within ``tol`` of the axes'
    span, greedily in index order): one label per group, so no two labels collide on a
    point."""
    ax.autoscale_view()
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    sx, sy = (x1 - x0) or 1.0, (y1 - y0) or 1.0
    groups: list[tuple[float, float, list[int]]] = []
    for i, (x, y) in enumerate(zip(xs, ys)):
        for gx, gy, members in groups:
            if abs(x - gx) / sx < tol and abs(y - gy) / sy < tol:
                members.append(i)
                break
        else:
            groups.append((x, y, [i]))
    return groups


def tradeoff_png(d: ReportData, path: Path) -> Path:
    """Each case: simulated violations against UC cost and against solve time; Pareto marked.
    Points are numbered, the names in the legend: names beside the points overlapped."""
    plt = _plt()
    from matplotlib.lines import Line2D

    pts = tradeoff_points(d)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.4), layout="constrained")
    names = [p[0] for p in pts]
    cost, wall, risk_ = [p[1] for p in pts], [p[2] for p in pts], [p[3] for p in pts]
    front = pareto(list(zip(cost, risk_)))
    for ax, xs, xlabel in ((a1, cost, "UC cost (k$)"), (a2, wall, "solve time (s)")):
        for x, r, f in zip(xs, risk_, front):
            ax.scatter([x], [r], s=70, marker="*" if f else "o",
                       color="crimson" if f else "steelblue")
        for gx, gy, members in _label_groups(ax, xs, risk_):
            ax.annotate(",".join(str(i + 1) for i in members), (gx, gy), fontsize=8,
                        xytext=(5, 5), textcoords="offset points")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("simulated violations + unchecked (unit-hours)" if d.validated
                      else "false-secure rate")
        ax.grid(alpha=0.3)
    if any(front):
        line = sorted((x, r) for x, r, f in zip(cost, risk_, front) if f)
        a1.plot(*zip(*line), color="crimson", lw=1, alpha=0.6)
    handles = [Line2D([], [], ls="", marker="*" if f else "o",
                      color="crimson" if f else "steelblue", label=f"{i + 1} {n}")
               for i, (n, f) in enumerate(zip(names, front))]
    if handles:
        fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    fig.suptitle(f"{d.study['name']} ({d.study['study_hash']}): conservativeness vs cost "
                 f"(★ Pareto)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _panels(n: int, width: float, height: float, per_row: int = 3):
    """``n`` subplots, ``per_row`` to a row, as a flat list (the spare ones hidden)."""
    plt = _plt()
    cols = max(1, min(per_row, n))
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False,
                             layout="constrained")
    flat = list(axes.flat)
    for ax in flat[n:]:
        ax.set_visible(False)
    return plt, fig, flat[:n]


def nadir_png(d: ReportData, path: Path) -> Path:
    """Each case's final schedule: every hour's lowest simulated nadir against the limit, a
    violating hour red, one marker per simulator."""
    from matplotlib.lines import Line2D

    cases = [c for c in d.cases if c["validations"]]
    plt, fig, axes = _panels(len(cases), 4.2, 3.2)
    limit = d.study["limit_hz"]
    sims: list[str] = []
    for ax, c in zip(axes, cases):
        vals = c["validations"]
        for j, v in enumerate(vals):
            if v["simulator"] not in sims:
                sims.append(v["simulator"])
            mk = SIM_MARKERS[sims.index(v["simulator"]) % len(SIM_MARKERS)]
            hs = [h for h in v["hourly"] if h["nadir_hz"] is not None]
            # side by side when several simulators checked the same hours
            dx = 0.15 * (j - (len(vals) - 1) / 2)
            for bad, color in ((False, "steelblue"), (True, "red")):
                sel = [h for h in hs if bool(h["violation"]) == bad]
                ax.scatter([h["hour"] + dx for h in sel], [h["nadir_hz"] for h in sel], s=28,
                           marker=mk, color=color)
        ax.axhline(limit, color="0.3", ls="--", lw=1)
        ax.set_title(c["item"] + (f" (round {c['round']})" if c.get("rounds_planned") else ""),
                     fontsize=9)
        ax.set_xlabel("hour (0-based)")
        ax.set_ylabel("min nadir (Hz)")
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], ls="", marker=SIM_MARKERS[i % len(SIM_MARKERS)], color="0.4",
                      label=s) for i, s in enumerate(sims)]
    handles += [Line2D([], [], ls="", marker="o", color="red", label="violation"),
                Line2D([], [], color="0.3", ls="--", label=f"limit {limit} Hz")]
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    fig.suptitle(f"{d.study['name']} ({d.study['study_hash']})\nsimulated minimum nadir by "
                 f"hour (final round)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def convergence_png(d: ReportData, cases: list[dict], path: Path) -> Path:
    """Each closed-loop case: its rounds' simulated violation hours (per simulator) and UC
    cost."""
    plt, fig, axes = _panels(len(cases), 4.6, 3.4)
    for ax, c in zip(axes, cases):
        rounds = [r["round"] for r in c["rounds"]]
        sims = sorted({v["simulator"] for r in c["rounds"] for v in r["validations"]})
        for i, sim in enumerate(sims):
            hours = [next((v["violation_hours"] for v in r["validations"]
                           if v["simulator"] == sim), np.nan) for r in c["rounds"]]
            ax.plot(rounds, hours, marker=SIM_MARKERS[i % len(SIM_MARKERS)], color="crimson",
                    label=f"violation hours ({sim})")
        for r in c["rounds"]:
            if r["objective"] is None:  # nothing to plot: say why
                ax.text(r["round"], 0.5, f"no schedule\n({r['status']})", fontsize=7,
                        ha="center", va="center", color="0.3", rotation=90,
                        transform=ax.get_xaxis_transform())
        ax.set_xlabel("round")
        ax.set_ylabel("violation hours", color="crimson")
        ax.set_xticks(rounds)
        ax.set_xlim(-0.3, max(rounds) + 0.3)
        ax.set_ylim(bottom=0)
        cost = ax.twinx()
        cost.plot(rounds, [np.nan if r["objective"] is None else r["objective"] / 1e3
                           for r in c["rounds"]], marker="s", ls="--", color="steelblue",
                  label="UC cost")
        cost.set_ylabel("UC cost (k$)", color="steelblue")
        state = ("converged" if c["loop_converged"]
                 else f"not converged, {c['round']}/{c['rounds_planned']}")
        ax.set_title(f"{c['item']} ({state})", fontsize=9)
        ax.grid(alpha=0.3)
        lines = ax.get_lines() + cost.get_lines()
        ax.legend(lines, [ln.get_label() for ln in lines], fontsize=7, loc="best")
    fig.suptitle(f"{d.study['name']} ({d.study['study_hash']})\nclosed loops by round",
                 fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

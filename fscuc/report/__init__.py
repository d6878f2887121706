"""Reports from the store: rich terminal tables, Markdown, and PNG figures."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fscuc.report.data import collect, plugin_versions, resolve_study
from fscuc.report.tables import (CASE_COLUMNS, FIDELITY_COLUMNS, PREDICTOR_COLUMNS, SECURITY_COLUMNS, case_rows,
                                 contradictions, fidelity_rows, header_lines, predictor_rows,
                                 security_rows,
                                 tradeoff_rows)

__all__ = ["render_terminal", "render_markdown", "render_pngs", "resolve_study"]


def _grid_text(u: np.ndarray, p: np.ndarray, pmax: np.ndarray) -> list[str]:
    """Fig. 5 in text: one row per hour, ○ = off, ●/◕/◑/◔ = on with shade = P/Pmax."""
    glyphs = "◔◑◕●"
    lines = ["hour " + " ".join(f"{g + 1:>2}" for g in range(u.shape[1]))]
    for t in range(u.shape[0]):
        cells = []
        for g in range(u.shape[1]):
            if u[t, g] < 0.5:
                cells.append(" ○")
            else:
                share = p[t, g] / pmax[g] if pmax[g] else 0
                cells.append(" " + glyphs[min(3, int(share * 4 - 1e-9))])
        lines.append(f"{t + 1:>4} " + " ".join(cells))
    return lines


def _pmax(d) -> np.ndarray | None:
    import tomllib

    from fscuc.system.case import load_system

    try:
        raw = tomllib.loads(d.study["toml"]).get("system", {"case": "ieee39-wind"})
        return load_system(raw, Path(d.study["path"]).parent).units.pmax_mw
    except Exception:
        return None


def render_terminal(db_path: str, study_hash: str) -> None:
    from rich.console import Console
    from rich.table import Table

    import sys

    d = collect(db_path, study_hash)
    # Wide tables: do not squeeze them to 80 columns when the output is a file or a pipe.
    con = Console(width=None if sys.stdout.isatty() else 180)
    for line in header_lines(d):
        con.print(line, highlight=False)
    con.print(f"[dim]plugins: {plugin_versions(d.run)}[/]", highlight=False)
    if d.models:
        t = Table(*PREDICTOR_COLUMNS, title="Predictors (test split; cf. paper Tables 1-3)")
        for row in predictor_rows(d):
            t.add_row(*row)
        con.print(t)
    if d.cases:
        t = Table(*CASE_COLUMNS, title=f"UC cases: cost and computation (baseline "
                                       f"{d.baseline_case!r})")
        for row in case_rows(d):
            t.add_row(*row)
        con.print(t)
        t = Table(*SECURITY_COLUMNS, title="UC cases: security (predicted, and re-simulated "
                                           "closed loop)")
        for row in security_rows(d):
            t.add_row(*row)
        con.print(t)
        cols, rows = tradeoff_rows(d)
        t = Table(*cols, title="Conservativeness vs cost (★ = Pareto front)")
        for row in rows:
            t.add_row(*row)
        con.print(t)
    if d.fidelity:
        t = Table(*FIDELITY_COLUMNS, title="Simulator fidelity (same operating points)")
        for row in fidelity_rows(d):
            t.add_row(*row)
        con.print(t)
    pmax = _pmax(d)
    if d.schedules and pmax is not None:
        grids = [(name, _grid_text(s["u"], s["p"], pmax)) for name, s in d.schedules.items()]
        t = Table(*[name for name, _ in grids], title="Commitment (○ off; ◔◑◕● on, shade = "
                                                      "P/Pmax)")
        t.add_row(*["\n".join(g) for _, g in grids])
        con.print(t)
    for line in contradictions(d):
        con.print(f"[yellow]note:[/] {line}", highlight=False)
    for f in d.failures:
        con.print(f"[red]failed:[/] {f['stage']} {f['item']!r} in plugin {f['plugin']!r}: "
                  f"{f['error']}", highlight=False)
    for m in d.missing:
        con.print(f"[yellow]missing:[/] {m} (not computed yet, or failed)", highlight=False)


def _md_table(cols: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def render_markdown(db_path: str, study_hash: str) -> str:
    d = collect(db_path, study_hash)
    parts = [f"# fscuc report: {d.study['name']}", ""]
    parts += [f"- {line}" for line in header_lines(d)]
    parts += [f"- plugins: {plugin_versions(d.run)}", ""]
    if d.models:
        parts += ["## Predictors (test split)", "", _md_table(PREDICTOR_COLUMNS,
                                                              predictor_rows(d)), ""]
    if d.cases:
        parts += [f"## UC cases: cost and computation (baseline `{d.baseline_case}`)", "",
                  _md_table(CASE_COLUMNS, case_rows(d)), "",
                  "## UC cases: security (predicted, and re-simulated closed loop)", "",
                  _md_table(SECURITY_COLUMNS, security_rows(d)), ""]
        cols, rows = tradeoff_rows(d)
        parts += ["## Conservativeness vs cost", "", _md_table(cols, rows), ""]
    if d.fidelity:
        parts += ["## Simulator fidelity (same operating points)", "",
                  _md_table(FIDELITY_COLUMNS, fidelity_rows(d)), ""]
    pmax = _pmax(d)
    if d.schedules and pmax is not None:
        parts += ["## Commitment (○ off; ◔◑◕● on, shade = P/Pmax)", ""]
        for name, s in d.schedules.items():
            parts += [f"### {name}", "", "```", *_grid_text(s["u"], s["p"], pmax), "```", ""]
    parts += [f"- note: {x}" for x in contradictions(d)]
    parts += [f"- failed: {f['stage']} `{f['item']}` in `{f['plugin']}`: {f['error']}"
              for f in d.failures]
    parts += [f"- missing: {m}" for m in d.missing]
    return "\n".join(parts) + "\n"


def render_pngs(db_path: str, study_hash: str, out_dir: str) -> list[str]:
    from fscuc.report.figures import commitment_png, tradeoff_png

    d = collect(db_path, study_hash)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    pmax = _pmax(d)
    if d.schedules and pmax is not None:
        written.append(commitment_png(d, pmax, out / f"{d.study['name']}-commitment.png"))
    if d.cases:
        written.append(tradeoff_png(d, out / f"{d.study['name']}-tradeoff.png"))
    return [str(p) for p in written]

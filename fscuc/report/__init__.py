"""Reports from the store: rich terminal tables, Markdown, and PNG figures."""
from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.text import Text

from fscuc.report.data import collect, plugin_versions, resolve_study
from fscuc.report.layout import Spec, make_console, print_panels, print_table
from fscuc.report.tables import (CASE_COLUMNS, FIDELITY_COLUMNS, LOOP_COLUMNS, PREDICTOR_COLUMNS,
                                 SECURITY_COLUMNS, case_rows, contradictions, fidelity_rows,
                                 header_lines, loop_cases, loop_rows, loop_summary, loop_title,
                                 predictor_rows, security_rows, tradeoff_rows)

__all__ = ["render_terminal", "render_markdown", "render_pngs", "resolve_study"]


GRID_TITLE = ("Commitment (rows: hour, 0-based as the store's `hour`; columns: unit, 1-based = "
              "store `unit` + 1; ○ off, ◔◑◕● on, shade = P/Pmax; ✗ = a violation hour by the "
              "first simulator)")
VIOLATION_MARK = " ✗"


def _grid_text(u: np.ndarray, p: np.ndarray, pmax: np.ndarray, units: range | None = None,
               violation: np.ndarray | None = None) -> list[Text]:
    """Fig. 5 in text: one row per hour, ○ = off, ●/◕/◑/◔ = on with shade = P/Pmax; a
    violation hour's number in red and ✗ at the row's end."""
    glyphs = "◔◑◕●"
    units = units if units is not None else range(u.shape[1])
    lines = [Text("hour " + " ".join(f"{g + 1:>2}" for g in units))]
    for t in range(u.shape[0]):
        cells = []
        for g in units:
            if u[t, g] < 0.5:
                cells.append(" ○")
            else:
                share = p[t, g] / pmax[g] if pmax[g] else 0
                cells.append(" " + glyphs[min(3, int(share * 4 - 1e-9))])
        bad = violation is not None and bool(violation[t])
        line = Text()  # Text(style=) would colour the whole row
        line.append(f"{t:>4}", style="bold red" if bad else "")
        line.append(" " + " ".join(cells))
        if bad:
            line.append(VIOLATION_MARK, style="bold red")
        lines.append(line)
    return lines


def _grid_panels(schedules: dict, pmax: np.ndarray, width: int) -> list[tuple[str, list[Text]]]:
    """Each case's grid as a panel no wider than the console: with more units than fit, the
    units are split into ranges, each range shown for every case side by side."""
    n_units = len(pmax)
    # "hour", 3 characters a unit and the violation mark, in a bordered cell
    per_panel = max(1, (width - 8 - len(VIOLATION_MARK)) // 3)
    panels = []
    for lo in range(0, n_units, per_panel):
        units = range(lo, min(n_units, lo + per_panel))
        suffix = "" if len(units) == n_units else f" (units {lo + 1}-{units[-1] + 1})"
        panels += [(s.get("label", name) + suffix,
                    _grid_text(s["u"], s["p"], pmax, units, s.get("violation")))
                   for name, s in schedules.items()]
    return panels


def _pmax(d) -> np.ndarray | None:
    import tomllib

    from fscuc.system.case import load_system

    try:
        raw = tomllib.loads(d.study["toml"]).get("system", {"case": "ieee39-wind"})
        return load_system(raw, Path(d.study["path"]).parent).units.pmax_mw
    except Exception:
        return None


# Which columns each table keeps at a narrow width, by name (see layout.Spec): the columns
# themselves come from fscuc.report.tables, which may grow new ones.
PREDICTOR_SPEC = Spec(
    essential=("predictor", "loss", "false-secure %"),
    optional=("MAE Hz", "margin Hz", "conservative %", "R²", "false-alarm %", "max over Hz",
              "type", "hidden", "train s", "params"))
CASE_SPEC = Spec(
    essential=("case", "status", "UC cost $"),
    optional=("round", "vs base", "predictor", "solve s", "gap %", "criterion", "formulation",
              "binaries", "1st inc s", "exact err", "folded"))
LOOP_SPEC = Spec(
    essential=("round", "added points", "UC cost $", "viol. hours (sim)", "round s"),
    optional=("prev MAE Hz", "prev bias Hz", "back-off", "pinned", "vs base", "min nadir Hz (sim)",
              "solve s", "train s", "loop s", "gap %"))
SECURITY_SPEC = Spec(
    essential=("case", "viol. hours (sim)"),
    optional=("violations (sim)", "coverage %", "near ties", "min nadir Hz (sim)",
              "mean KE GW·s", "false-secure %", "min pred", "shed MWh"))
TRADEOFF_SPEC = Spec(
    essential=("case", "UC cost $", "simulated violations"),
    optional=("Pareto", "false-secure %", "solve s"))
FIDELITY_SPEC = Spec(
    essential=("points", "simulator", "vs reference", "MAE Hz"),
    optional=("bias Hz", "max |err| Hz", "corr", "n", "both converged"))


def render_terminal(db_path: str, study_hash: str, *, wide: bool = False,
                    console: Console | None = None) -> None:
    """The report on the terminal.  Tables fit the console's width (COLUMNS, else the
    terminal, else 180 columns); ``wide`` shows every column, stacking rows that do not fit.
    """
    d = collect(db_path, study_hash)
    con = console or make_console(wide)
    for line in header_lines(d):
        con.print(line, highlight=False)
    con.print(f"[dim]plugins: {plugin_versions(d.run)}[/]", highlight=False)
    show = partial(print_table, con, wide=wide)
    if d.models:
        show("Predictors (test split; cf. paper Tables 1-3)", PREDICTOR_COLUMNS,
             predictor_rows(d), PREDICTOR_SPEC)
    if d.cases:
        show(f"UC cases: cost and computation (baseline {d.baseline_case!r})", CASE_COLUMNS,
             case_rows(d), CASE_SPEC)
        show("UC cases: security (predicted, and re-simulated closed loop)", SECURITY_COLUMNS,
             security_rows(d), SECURITY_SPEC)
        cols, rows = tradeoff_rows(d)
        show("Conservativeness vs cost (★ = Pareto front)", cols, rows, TRADEOFF_SPEC)
        for c in loop_cases(d):
            show(loop_title(c), LOOP_COLUMNS, loop_rows(d, c), LOOP_SPEC)
            con.print(loop_summary(c), highlight=False)
    if d.fidelity:
        show("Simulator fidelity (same operating points)", FIDELITY_COLUMNS, fidelity_rows(d),
             FIDELITY_SPEC)
    pmax = _pmax(d)
    if d.schedules and pmax is not None:
        print_panels(con, GRID_TITLE, _grid_panels(d.schedules, pmax, con.width))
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
        for c in loop_cases(d):
            parts += [f"## {loop_title(c)}", "", _md_table(LOOP_COLUMNS, loop_rows(d, c)), "",
                      loop_summary(c), ""]
    if d.fidelity:
        parts += ["## Simulator fidelity (same operating points)", "",
                  _md_table(FIDELITY_COLUMNS, fidelity_rows(d)), ""]
    pmax = _pmax(d)
    if d.schedules and pmax is not None:
        parts += [f"## {GRID_TITLE}", ""]
        for name, s in d.schedules.items():
            grid = _grid_text(s["u"], s["p"], pmax, violation=s.get("violation"))
            parts += [f"### {s.get('label', name)}", "", "```", *(line.plain for line in grid),
                      "```", ""]
    parts += [f"- note: {x}" for x in contradictions(d)]
    parts += [f"- failed: {f['stage']} `{f['item']}` in `{f['plugin']}`: {f['error']}"
              for f in d.failures]
    parts += [f"- missing: {m}" for m in d.missing]
    return "\n".join(parts) + "\n"


def render_pngs(db_path: str, study_hash: str, out_dir: str) -> list[str]:
    from fscuc.report.figures import commitment_png, convergence_png, nadir_png, tradeoff_png

    d = collect(db_path, study_hash)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = d.study["name"]
    written = []
    pmax = _pmax(d)
    if d.schedules and pmax is not None:
        written.append(commitment_png(d, pmax, out / f"{name}-commitment.png"))
    if d.cases:
        written.append(tradeoff_png(d, out / f"{name}-tradeoff.png"))
    if any(c["validations"] for c in d.cases):
        written.append(nadir_png(d, out / f"{name}-nadir.png"))
    if loop_cases(d):
        written.append(convergence_png(d, loop_cases(d), out / f"{name}-convergence.png"))
    return [str(p) for p in written]

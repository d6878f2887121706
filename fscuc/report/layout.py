"""Tables that fit the terminal without ever cutting a number or a name.

rich squeezes a table that is wider than the console by shrinking its columns until every cell
reads ``0.…``.  Here the widths are decided before rich sees the table: every column is at
least as wide as its longest cell (free-text columns, such as error messages, fold instead),
columns are dropped by importance when they do not all fit, and when not even the essential
ones fit each row is printed as a block of ``column: value`` lines.
"""
from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from rich.cells import cell_len
from rich.console import Console
from rich.table import Column, Table
from rich.text import Text

# Without a terminal (a pipe, a file, CI) there is no width to respect: wide enough for every
# table of the default study, as before this module existed.
PIPE_WIDTH = 180
# --wide without a terminal: as wide as the widest table needs (rich does not pad lines).
UNBOUNDED_WIDTH = 1000
# A folding column narrower than this reads as a column of syllables.
FOLD_MIN = 12

Cell = str | Text


@dataclass(frozen=True)
class Spec:
    """Which columns of a table matter, by name, so columns added later still show.

    ``essential`` columns are always shown (else the rows are stacked); columns named nowhere
    here come next, since a column new to this module is news a reader should see; then the
    ``optional`` ones in this order, as long as they fit.  ``fold`` names free-text columns
    whose cells may wrap onto several lines."""
    essential: tuple[str, ...]
    optional: tuple[str, ...] = ()
    fold: tuple[str, ...] = ()


def make_console(wide: bool = False) -> Console:
    """The report's console: COLUMNS when given, else the terminal, else a fixed width."""
    columns = os.environ.get("COLUMNS", "")
    if columns.isdigit() and int(columns) > 0:
        return Console(width=int(columns))
    if sys.stdout.isatty():
        return Console()
    return Console(width=UNBOUNDED_WIDTH if wide else PIPE_WIDTH)


def _text(cell: Cell) -> Text:
    # Cells are data, not markup: a plugin's error text may well contain "[...]".
    return cell if isinstance(cell, Text) else Text(str(cell))


def _width(cell: Cell) -> int:
    return max((cell_len(line) for line in _text(cell).plain.split("\n")), default=0)


def _longest_word(header: str) -> int:
    return max((cell_len(w) for w in header.split()), default=0)


def _overhead(n: int) -> int:
    """Borders and padding of a rich table of ``n`` columns: │ x │ y │."""
    return 3 * n + 1


@dataclass(frozen=True)
class _Col:
    index: int
    header: str
    least: int    # narrowest width that cuts nothing (a header may wrap between its words)
    natural: int  # the width with every header on one line
    fold: bool


def _measure(columns: Sequence[str], rows: Sequence[Sequence[Cell]], fold: set[str]
             ) -> list[_Col]:
    out = []
    for i, header in enumerate(columns):
        cells = max((_width(r[i]) for r in rows), default=0)
        natural = max(cells, cell_len(header))
        least = max(_longest_word(header), min(cells, FOLD_MIN) if header in fold else cells)
        out.append(_Col(i, header, least, natural, header in fold))
    return out


def _header_lines(header: str, width: int) -> int:
    """Lines ``header`` takes when wrapped between words to ``width`` (as rich wraps it)."""
    lines, used = 1, 0
    for word in header.split():
        w = cell_len(word)
        if used and used + 1 + w > width:
            lines, used = lines + 1, w
        else:
            used += w + (1 if used else 0)
    return lines


def _flatter(c: _Col, width: int, lines: int) -> int:
    """The narrowest width from ``width`` on at which ``c``'s header takes under ``lines``."""
    while width < c.natural and _header_lines(c.header, width) >= lines:
        width += 1
    return width


def fit(cols: Sequence[_Col], width: int) -> list[int] | None:
    """Column widths for a table no wider than ``width``, or None when it cannot fit.

    Spare room first lowers the header row (the tallest wrapped header sets its height: widening
    any other column would gain nothing), then widens the folding columns."""
    room = width - _overhead(len(cols)) - sum(c.least for c in cols)
    if room < 0:
        return None
    widths = [c.least for c in cols]
    while True:
        tallest = max((_header_lines(c.header, w) for c, w in zip(cols, widths)), default=1)
        if tallest == 1:
            break
        wanted = [_flatter(c, w, tallest) if _header_lines(c.header, w) == tallest else w
                  for c, w in zip(cols, widths)]
        if sum(wanted) - sum(widths) > room:
            break
        room -= sum(wanted) - sum(widths)
        widths = wanted
    for i, c in enumerate(cols):
        extra = min(room, c.natural - widths[i]) if c.fold else 0
        widths[i] += extra
        room -= extra
    return widths


def choose(cols: Sequence[_Col], spec: Spec, width: int, wide: bool
           ) -> tuple[list[_Col], list[int]] | None:
    """The columns to show and their widths, or None for the stacked layout."""
    widths = fit(cols, width)
    if widths is not None:
        return list(cols), widths
    if wide:
        return None
    named = set(spec.essential) | set(spec.optional)
    by_name = {c.header: c for c in cols}
    kept = [by_name[h] for h in spec.essential if h in by_name]
    kept += [c for c in cols if c.header not in named]
    if fit(kept, width) is None:
        return None
    for h in spec.optional:
        if h in by_name and fit(kept + [by_name[h]], width) is not None:
            kept.append(by_name[h])
    kept.sort(key=lambda c: c.index)  # shown in the table's own order
    return kept, fit(kept, width)


def print_table(console: Console, title: str, columns: Sequence[str],
                rows: Sequence[Sequence[Cell]], spec: Spec, *, wide: bool = False,
                hint: str = "--wide shows every column") -> None:
    """``rows`` as a table that fits ``console.width``, or as stacked blocks."""
    cols = _measure(columns, rows, set(spec.fold))
    chosen = choose(cols, spec, console.width, wide)
    if chosen is None:
        print_stacked(console, title, columns, rows)
        return
    kept, widths = chosen
    # overflow="fold" everywhere: should a width ever be misjudged, a cell wraps, never "…".
    table = Table(*[Column(c.header, width=w, overflow="fold") for c, w in zip(kept, widths)],
                  title=title)
    for row in rows:
        table.add_row(*[_text(row[c.index]) for c in kept])
    console.print(table)
    hidden = [c.header for c in cols if c not in kept]
    if hidden:
        console.print(Text(f"not shown at {console.width} columns: {', '.join(hidden)} "
                           f"({hint})", style="dim"))


def print_stacked(console: Console, title: str, columns: Sequence[str],
                  rows: Sequence[Sequence[Cell]]) -> None:
    """One block per row, one ``column: value`` line per column (values fold)."""
    if title:
        console.print(Text(title, style="italic"))
    label = max((cell_len(h) for h in columns), default=0) + 1
    for row in rows:
        grid = Table.grid(padding=(0, 1))
        grid.add_column(width=min(label, console.width // 2), overflow="fold")
        grid.add_column(overflow="fold")
        for i, (header, cell) in enumerate(zip(columns, row)):
            style = "bold" if i == 0 else ""
            grid.add_row(Text(f"{header}:", style=style), _text(cell))
        console.print(grid)
        console.print()


def print_panels(console: Console, title: str, panels: Sequence[tuple[str, list[Cell]]]
                 ) -> None:
    """Preformatted text blocks (e.g. commitment grids) side by side, as many to a row as fit
    the console; a block never wraps, so the caller keeps each one narrower than the console.
    """
    if not panels:
        return
    inner = max(max(cell_len(name), *(_width(line) for line in lines))
                for name, lines in panels)
    inner = min(inner, console.width - _overhead(1))  # a very long case name folds
    per_row = max(1, (console.width - 1) // (inner + 3))
    for start in range(0, len(panels), per_row):
        group = panels[start:start + per_row]
        table = Table(*[Column(name, width=inner, overflow="fold") for name, _ in group],
                      title=title if start == 0 else None)
        table.add_row(*[Text("\n").join(_text(line) for line in lines) for _, lines in group])
        console.print(table)

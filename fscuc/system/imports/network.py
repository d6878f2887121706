"""Fit a source network to the case format: loads >= 0, every branch reactance > 0, no bus
without a branch.  Each change is recorded in ``Grid.changes`` (listed in the written file).

Series capacitors (x < 0) and zero-impedance ties are folded into the branch they are in
series with, through the bus between them when that bus has exactly two branches and no
load or generator: eliminating such a bus is exact for the DC network seen from every other
bus (the reactances of a series chain add).
"""
from __future__ import annotations

from fscuc.errors import FscucError
from fscuc.system.imports.grid import Branch, Grid


def fit_network(grid: Grid, file: str) -> None:
    """Change ``grid`` in place; raise FscucError (naming ``file``) where it cannot fit."""
    _drop_negative_loads(grid)
    _fold_series(grid, file)
    _drop_lonely_buses(grid)
    if not any(v > 0 for v in grid.loads_mw.values()):
        raise FscucError(f"{file}: the grid has no load (a case needs a positive total load)")


def _drop_negative_loads(grid: Grid) -> None:
    for bus, mw in list(grid.loads_mw.items()):
        if mw < 0:
            grid.changes.append(f"bus {bus}: net load {mw:.6g} MW (an injection) dropped: "
                                "case loads are >= 0")
        if mw <= 0:
            del grid.loads_mw[bus]


def _fold_series(grid: Grid, file: str) -> None:
    """Fold every branch with x <= 0 into a neighbour through a passive two-branch bus."""
    busy = {b for b, mw in grid.loads_mw.items() if mw > 0} | {g.bus for g in grid.generators}
    branches = list(grid.branches)
    while (bad := next((br for br in branches if br.x_pu <= 0), None)) is not None:
        for mid in (bad.bus_to, bad.bus_from):
            at = [br for br in branches if mid in (br.bus_from, br.bus_to)]
            if mid in busy or len(at) != 2:
                continue
            other = at[1] if at[0] is bad else at[0]
            ends = [b for br in at for b in (br.bus_from, br.bus_to) if b != mid]
            if len(ends) != 2 or ends[0] == ends[1]:
                continue
            merged = Branch(ends[0], ends[1], bad.x_pu + other.x_pu,
                            _series_rating(bad.rating_mw, other.rating_mw),
                            f"{bad.label} + {other.label}")
            at_index = min(branches.index(bad), branches.index(other))
            branches = [br for br in branches if br is not bad and br is not other]
            branches.insert(at_index, merged)  # keep the source's order
            grid.buses.remove(mid)
            grid.changes.append(f"{bad.label} (x = {bad.x_pu:.6g} pu) folded with "
                                f"{other.label} (x = {other.x_pu:.6g} pu) into {ends[0]}-"
                                f"{ends[1]} (x = {merged.x_pu:.6g} pu): bus {mid} removed")
            break
        else:
            raise FscucError(f"{file}: {bad.label} has x = {bad.x_pu:g} pu and no passive "
                             f"two-branch bus to fold it through; the case format needs x > 0")
    grid.branches = branches


def _series_rating(a: float | None, b: float | None) -> float | None:
    """The tighter of two ratings in series (None: unrated)."""
    rated = [r for r in (a, b) if r is not None]
    return min(rated) if rated else None


def _drop_lonely_buses(grid: Grid) -> None:
    linked = {b for br in grid.branches for b in (br.bus_from, br.bus_to)}
    used = set(grid.loads_mw) | {g.bus for g in grid.generators}
    for bus in [b for b in grid.buses if b not in linked and b not in used]:
        grid.buses.remove(bus)
        grid.changes.append(f"bus {bus}: no in-service branch, load or generator; dropped")

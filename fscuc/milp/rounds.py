"""Root rounds: the cutting loop at the root LP that every cut family shares (envelope cuts
here, the every-online-unit hull cuts in :mod:`fscuc.milp.hull`)."""
from __future__ import annotations

import time
from collections.abc import Callable

import mip

from fscuc.milp.embed import Embedding

#: ``relax(model, time_limit_s) -> OptimizationStatus``: the LP relaxation, solved in place
Relax = Callable[[mip.Model, float], mip.OptimizationStatus]


def root_rounds(m: mip.Model, max_rounds: int, budget_s: float, stall_rel: float,
                add_cuts, relax: Relax) -> tuple[list[float], int]:
    """Solve the LP, call ``add_cuts()`` (returns how many it added), repeat while the bound
    rises by >= ``stall_rel`` (relative) and cuts come, at most ``max_rounds``.  Bounded by
    the count, not by a time budget (a faster machine must not add cuts and so change the
    schedule); the budget is only a safety.  Returns the LP bounds and the cuts added."""
    t0 = time.perf_counter()
    added, bounds = 0, []
    for _ in range(int(max_rounds)):
        if time.perf_counter() - t0 > budget_s:
            break
        if relax(m, max(1.0, budget_s)) != mip.OptimizationStatus.OPTIMAL:
            break
        bounds.append(float(m.objective_value))
        if len(bounds) > 1 and bounds[-1] - bounds[-2] < stall_rel * abs(bounds[-1]):
            break
        new = add_cuts()
        added += new
        if not new:
            break
    return bounds, added


def separate_envelopes(m: mip.Model, emb: Embedding, max_rounds: int, budget_s: float,
                       relax: Relax) -> dict:
    """Root rounds of envelope cuts: add the cut (see :class:`fscuc.milp.embed.Envelope`)
    lowest at the LP point wherever it is violated, repeat while the LP bound rises.
    Returns the counts for the solve's info."""
    t0 = time.perf_counter()
    bounds, added = root_rounds(m, max_rounds, budget_s, 1e-4,
                                lambda: sum(env.separate(m) for env in emb.envelopes), relax)
    return {"envelope_cuts": sum(e.n_cuts for e in emb.envelopes), "separated_cuts": added,
            "cut_lp_bounds": bounds, "cut_s": time.perf_counter() - t0}

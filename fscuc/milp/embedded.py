"""The embedded formulations (``tight``, ``paper``): the network's copies in the MILP
(:func:`fscuc.milp.build.embed_network`), root envelope separation, the root LP, one MILP
solve from the heuristic start, and the polish of its solution."""
from __future__ import annotations

import time

from fscuc.milp.build import build
from fscuc.milp.context import UCSolve
from fscuc.milp.copy_values import exactness, mip_start_values
from fscuc.milp.deadline import FLOORS_S
from fscuc.milp.embed import FEAS_EPS_HZ
from fscuc.milp.incumbent import Start, repaired_start
from fscuc.milp.master import root_lp as lp_bound
from fscuc.milp.polish import polish_fixed
from fscuc.milp.record import (count_insecure_hours, failed_solution, model_sizes,
                               no_secure_message, solution, stored_status)
from fscuc.milp.rounds import separate_envelopes
from fscuc.milp.start import predicted
from fscuc.types import Solution


def solve_tight(ctx: UCSolve, start: Start) -> Solution:
    """``tight``: multi-input networks start from the repaired case (a) schedule."""
    if ctx.net is not None and start.base is not None:
        start = repaired_start(ctx, start)
    return solve(ctx, start)


def solve(ctx: UCSolve, start: Start) -> Solution:
    """One UC day with the network embedded (``ctx.cfg.formulation``: tight or paper; also
    no network at all, case a)."""
    cfg, info, net, deadline = ctx.cfg, ctx.info, ctx.net, ctx.deadline
    uc, emb, binfo = build(ctx.system, ctx.day, net, cfg, ctx.backend,
                           shed_cap_mw=start.shed_cap_mw, cut_deadline=deadline.at("cut_build"))
    info.update(binfo)
    m = uc.model
    sizes = model_sizes(m)
    if emb is not None:
        info.update({"copies": len(emb.copies), "copies_dropped": emb.copies_dropped,
                     "units_fixed_off": emb.units_fixed_off, "big_m": emb.big_m,
                     "envelopes_skipped": emb.info.get("envelopes_skipped", 0)})
        bad = emb.info.get("hours_no_secure") or {}
        if bad:  # proven before any solve: the bounds say no commitment there is secure
            return failed_solution("infeasible",
                                   no_secure_message(bad, ctx.bound_t, FEAS_EPS_HZ),
                                   deadline.elapsed(), info=info,
                                   neurons_total=emb.neurons_total,
                                   neurons_folded=emb.neurons_folded, **sizes)
    if emb is not None and emb.envelopes and cfg.cut_rounds > 0:
        budget = min(deadline.share_s("separation"),
                     deadline.at("root_rounds_end") - time.perf_counter())
        info.update(separate_envelopes(m, emb, cfg.cut_rounds, budget, ctx.relax))
    root_lp = lp_bound(ctx, m)
    # case (a)'s bound from the heuristic start relaxes every constrained UC: with many units
    # the solver's own can be below it (large-quick: 15,458,211 against case (a)'s optimum
    # 15,497,025)
    base_bound = start.base_bound if net is not None else None
    info.base_bound = base_bound
    start_values, start = None, start.schedule
    if start is not None:
        start_values = mip_start_values(uc, emb, net, start)
        m.start = start_values
    left = max(FLOORS_S["solver"], deadline.limit_s - deadline.elapsed())
    info.solver_offset_s = deadline.elapsed()
    res = ctx.optimize(m, left)
    if base_bound is not None and res["status"] != "infeasible":
        res = dict(res, best_bound=max(b for b in (res["best_bound"], base_bound)
                                       if b is not None))
    info.solver_s = res["wall_s"]
    info.solver_message = res.get("message", "")
    info.log = res.get("log", [])  # (wall s into the solve, bound, incumbent) if reported
    common = dict(root_lp=root_lp, info=info, neurons_total=emb.neurons_total if emb else 0,
                  neurons_folded=emb.neurons_folded if emb else 0, **sizes)
    from_start = None
    if res["objective"] is None and start is not None and res["status"] != "infeasible":
        # The solver ran out of time before taking the start in (a huge model): the start is
        # secure by the forward pass; fix its binaries and solve the LP, which also yields
        # the MILP's network outputs for the exactness check.
        from_start = polish_fixed(uc, emb, ctx.relax, deadline.lp_s(), fixed=start_values)
        info.solution_from_start = from_start is not None
    if res["objective"] is None and from_start is None:
        sol = failed_solution(stored_status(res["status"]),
                              res.get("message") or f"solver returned {res['status']}",
                              deadline.elapsed(), **common)
        sol.best_bound = res["best_bound"]
        sol.nodes = res["nodes"]
        return sol
    return _finish(ctx, uc, emb, res, from_start, start, common)


def _first_incumbent_s(ctx: UCSolve, res: dict, start) -> float | None:
    """When the first incumbent was known: the solver's, or the start's (an incumbent from
    the moment the solver starts)."""
    info = ctx.info
    first = res["first_incumbent_s"]
    if first is not None:
        first += info.solver_offset_s
    if start is not None:
        first = min(first, info.start_found_s) if first is not None else info.start_found_s
    return first


def _finish(ctx: UCSolve, uc, emb, res: dict, from_start, start, common: dict) -> Solution:
    """The solution: the solver's (polished: binaries fixed, LP re-solved) or the start's,
    with the forward pass of its schedule and the exactness of the copies."""
    cfg, info, net = ctx.cfg, ctx.info, ctx.net
    status = stored_status(res["status"])
    if from_start is not None:
        sched, y_mip, objective = from_start
        status = "feasible"
    else:
        sched = uc.schedule()
        y_mip = {c.key: float(c.output.x) for c in emb.copies} if emb else {}
        objective = res["objective"]
    if cfg.polish and from_start is None:
        polished = polish_fixed(uc, emb, ctx.relax, ctx.deadline.lp_s())
        info.polished = polished is not None
        if polished is not None:
            sched, y_mip, objective = polished
    info.incumbent_objective = res["objective"]
    if "polish_status" in uc.info:
        info.polish_status = uc.info["polish_status"]
    pn = None
    if net is not None:
        pn = predicted(net, cfg.criterion, ctx.day, sched, uc.system.units.pmax_mw)
        info.insecure_hours = count_insecure_hours(pn, ctx.bound_t)
    sol = solution(status, sched, objective, res["best_bound"], ctx.t0,
                   _first_incumbent_s(ctx, res, start), res["nodes"],
                   res.get("message", ""), **common)
    if net is not None:
        sol.predicted_nadir = pn
        sol.exactness_err = exactness(uc, emb, net, sched, y_mip)
    return sol

"""Branch-and-check for predictors that read more than the trip slot (``headroom`` and
``paper+context`` features): the exact network, embedded lazily at the commitments the
master visits.

:mod:`fscuc.milp.branch_check` relies on the network reading only the commitment and the tripped
unit's output, so that a commitment's secure set is an interval of one output.  Once the
network also reads every unit's headroom (or the load and wind), a commitment's secure set is
a region of the whole dispatch, not an interval.  Here the master is the UC (with the
eq. 3 ``mu`` tie rule for largest-unit) and, per round:

1. the master is solved; every trip the criterion asks for is evaluated on its schedule by
   the float64 forward pass of ``features()``;
2. each insecure trip ``(t, g)`` at the hour's commitment ``u*`` gets a *commitment copy*:
   the network with the commitment entries fixed to ``u*``, reading a shadow dispatch
   ``P~`` that lies in the hour's polytope for ``u*`` and equals the real dispatch when the
   hour's commitment is ``u*`` (and, largest-unit, ``mu_g = 1``)::

       |P~_k - P_k| <= Pmax_k d,   y >= bound - M d,
       d = sum_{u*_k = 1} (1 - u_tk) + sum_{u*_k = 0} u_tk  [+ 1 - mu_tg]

   At ``d = 0`` the copy is the network at the schedule's own features (exact: eqs. 8a-8g
   with neuron bounds from LPs over the polytope of ``u*``, so most neurons are stable and
   folded); at ``d >= 1`` it is relaxed (``M`` = bound minus the copy's lower bound);
3. the round's commitment is *polished*: with ``u`` (and ``mu``) fixed and a copy for every
   trip of it, the master gives the cheapest secure dispatch for that commitment.

A copy is exact at its commitment, so no trip is cut twice at one commitment; the master
without copies elsewhere is a relaxation of the constrained UC, so its bound is valid and the
loop stops when an incumbent is within ``mip_gap`` of it (or at the deadline).  Every
accepted schedule is checked by the forward pass.

Beyond 12 units (no commitment-cost bound: it enumerates commitments) a headroom master
also gets certified static envelopes per group of hours before its first solve
(:mod:`fscuc.milp.headroom_caps`), within the deadline's ``certify`` share.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from fscuc.milp import commit_costs, dc_polish, headroom_caps
from fscuc.milp.context import UCSolve
from fscuc.milp.deadline import FLOORS_S, SHARES, Deadline
from fscuc.milp.embed import FEAS_EPS_HZ, layout_of
from fscuc.milp.incumbent import Start
from fscuc.milp.lazy_copies import CopyTable, commitment_key, near_tie_gates
from fscuc.milp.master import Master, build_master, proven, root_lp, take_round
from fscuc.milp.record import (LoopOutcome, count_insecure_hours, failed_solution,
                               loop_solution, model_sizes, no_secure_message, shortfall_hz)
from fscuc.milp.repair import exact_dispatch, repair, soft_polish
from fscuc.milp.start import predicted
from fscuc.milp.trips import LAZY_FEATURE_SETS, insecure, reads_dispatch, trips
from fscuc.milp.uc import UCModel
from fscuc.system.features import largest_unit
from fscuc.types import Solution, TrainedModel


def applicable(net: TrainedModel) -> str | None:
    """Why the lazy formulation cannot be used for ``net`` (None: it can)."""
    if not reads_dispatch(net):
        return f"feature set {net.feature_set!r}: branch-and-check's 1-D intervals apply"
    return None


def secures_near_ties(formulation: str, feature_set: str) -> bool:
    """Whether ``[uc] tie_mw`` > 0 is supported: by check-lazy only so far."""
    return formulation == "check" and feature_set in LAZY_FEATURE_SETS


def _fix(uc: UCModel, sched: dict) -> list:
    """Fix u to the schedule's commitment; returns what to restore.  ``mu`` stays free: the
    polish may move which unit is the largest (each online unit's copy is gated by its mu)."""
    saved = []
    u = np.rint(sched["commitment"])
    for t in range(uc.hours):
        for g in range(uc.system.units.count):
            var = uc.u[t][g]
            saved.append((var, var.lb, var.ub))
            var.lb = var.ub = float(u[t, g])
    return saved


def _restore(saved: list) -> None:
    for var, lb, ub in saved:
        var.lb, var.ub = lb, ub


def polish(uc: UCModel, table: CopyTable, sched: dict, optimize) -> tuple[dict, float] | None:
    """The cheapest dispatch at ``sched``'s commitment with every trip of it secured: a copy
    per online unit and hour at this commitment (largest-unit: each gated by its mu, so
    whichever unit the dispatch makes the largest is secured), u fixed, the master solved;
    None if there is none (or no time)."""
    for t, g in trips(sched, "every-online-unit"):
        table.add(t, g, sched["commitment"][t])
    saved = _fix(uc, sched)
    try:
        res = optimize(uc.model)
        if res["objective"] is None:
            return None
        return uc.schedule(), float(res["objective"])
    finally:
        _restore(saved)


def linearised_polish(ctx: UCSolve, sched: dict, shed_cap_mw, limit_s: float):
    """:func:`polish` for a free-shape network: :func:`fscuc.milp.repair.soft_polish`'s
    linearised LPs at the commitment (its exact MILP has a binary per unstable neuron of
    every copy: on the Fig. 5 day's [32] networks it did not finish in the polish's share),
    every online unit's trip secured; for largest-unit, hours still short then secure only
    their largest unit.  Returns (schedule, objective) when nothing falls short, else None."""
    cfg, deadline = ctx.cfg, time.perf_counter() + limit_s
    u = np.rint(sched["commitment"]).astype(np.int8)
    args = (ctx.system, ctx.day, ctx.net, cfg, ctx.backend, u, shed_cap_mw)
    out = soft_polish(*args, limit_s, point=sched)
    if out is not None and cfg.criterion == "largest-unit" and out[2].max() > 0:
        lu = frozenset(int(t) for t in np.flatnonzero(out[2] > 0))
        out = soft_polish(*args, max(0.3, deadline - time.perf_counter()), lu_hours=lu,
                          point=out[0])
    if out is None or out[2].max() > 0:
        return None
    return out[0], out[1]


class _Loop:
    """The rounds of the module doc: one master, its insecure trips, polish and repair."""

    def __init__(self, ctx: UCSolve, uc: UCModel, table: CopyTable, secure, start_values,
                 repair_fn, repaired: set, shed_cap_mw):
        self.ctx, self.uc, self.table, self.shed_cap_mw = ctx, uc, table, shed_cap_mw
        self.secure, self.start_values, self.repair_fn = secure, start_values, repair_fn
        self.repaired = repaired

    def optimize(self, model, limit_s: float) -> dict:
        return self.ctx.optimize(model, limit_s)

    def candidate(self, entry: dict, sched: dict, res: dict, bad: list):
        """The round's secure candidate: the master's own schedule when secure, else its
        polish or (once per commitment) its repair."""
        if not bad:  # the master's own schedule is secure: optimal for the master's gap
            return sched, float(res["objective"])
        uc, table, deadline = self.uc, self.table, self.ctx.deadline
        left = deadline.left()
        limit = max(0.3, min(left, deadline.share_s("lazy_polish")))
        if left <= 0.3:
            cand = None
        elif dc_polish.applies(table.net):
            cand = linearised_polish(self.ctx, sched, self.shed_cap_mw, limit)
        else:
            cand = polish(uc, table, sched, lambda mm: self.optimize(mm, limit))
        entry["polish"] = None if cand is None else cand[1]
        key = commitment_key(sched["commitment"])
        if (cand is None or not self.secure(cand[0])) and key not in self.repaired:
            self.repaired.add(key)
            rep = self.repair_fn(sched, self.ctx.deadline)
            entry["repair"] = None if rep is None else rep[1]
            if rep is not None and self.secure(rep[0]):
                cand = rep
                for t, g in trips(rep[0], "every-online-unit"):  # the master knows it
                    table.add(t, g, rep[0]["commitment"][t])
        return cand

    def run(self, incumbent: tuple | None, lb0: float | None = None) -> LoopOutcome:
        """Until an incumbent is within ``mip_gap`` of the best bound (the masters', or
        ``lb0``: case (a)'s), no trip is insecure, or the deadline."""
        ctx, uc, table, cfg = self.ctx, self.uc, self.table, self.ctx.cfg
        lb, rounds, nodes, message = -np.inf if lb0 is None else lb0, [], 0, ""
        status = "no_incumbent"
        source = "start" if incumbent is not None else None
        m = uc.model
        if proven(incumbent, lb, cfg.mip_gap):  # the start and its bound already did it
            return LoopOutcome("optimal", incumbent, lb, rounds, nodes, message, source)
        while True:
            left = ctx.deadline.left()
            if left < FLOORS_S["master"] and rounds:
                break
            if incumbent is not None:
                m.start = self.start_values(incumbent[0])
            res = self.optimize(m, max(left, FLOORS_S["master"]))
            nodes += int(res["nodes"] or 0)
            message = res.get("message", "")
            entry, lb, stop = take_round(res, rounds, lb)
            entry["copies"] = len(table.copies)
            if stop is not None:
                status = "infeasible" if stop == "infeasible" else status
                break
            sched = uc.schedule()
            bad = insecure(table.net, uc.system, uc.day, sched, cfg.criterion, cfg.tie_mw,
                           table.bound_t)
            entry["violations"] = len(bad)
            fresh = sum(table.add(t, g, sched["commitment"][t]) for t, g in bad)
            entry["fresh"] = fresh
            cand = self.candidate(entry, sched, res, bad)
            if cand is not None and self.secure(cand[0]) and \
                    (incumbent is None or cand[1] < incumbent[1] - 1e-9):
                incumbent, source = cand, f"round {len(rounds)}"
            if proven(incumbent, lb, cfg.mip_gap):
                status = "optimal"
                break
            if not bad and res["status"] != "optimal":
                break  # the time ran out inside a master: its bound is the best there is
            if bad and not fresh:  # every copy at this point is in: solver tolerance only
                entry["repeated"] = True
                break
        if incumbent is not None and status not in ("optimal", "infeasible"):
            status = "feasible"
        return LoopOutcome(status, incumbent, lb if lb > -np.inf else None, rounds, nodes,
                           message, source)


def _start_values(ms: Master, n_units: int):
    """The master's MIP start of a schedule (largest-unit: its eq. 3 largest unit as mu)."""
    uc, mu = ms.uc, ms.mu

    def start_values(sched):
        values = uc.start_values(sched["commitment"], sched["dispatch_mw"],
                                 sched["wind_used_mw"], sched["shed_mw"])
        if mu is not None:
            top = largest_unit(sched["commitment"], sched["dispatch_mw"])
            for t in range(uc.hours):
                on = sched["commitment"][t].any()
                values += [(mu[t][g], float(on and g == top[t])) for g in range(n_units)]
        return values
    return start_values


def solve(ctx: UCSolve, starts: Start) -> Solution:
    """One UC day by lazy branch-and-check; ``starts.base``: a case (a) schedule (the
    heuristic start's), repaired before the first master."""
    system, day, net, cfg, info = ctx.system, ctx.day, ctx.net, ctx.cfg, ctx.info
    start, shed_cap_mw, base = starts.schedule, starts.shed_cap_mw, starts.base
    ms = build_master(system, day, cfg, ctx.backend, shed_cap_mw)
    tb = time.perf_counter()
    uc, mu = ms.uc, ms.mu
    gates = mu
    if mu is not None and cfg.tie_mw > 0:  # near ties are credible largest units
        gates = near_tie_gates(uc, mu, cfg.tie_mw)
    table = CopyTable(uc, net, layout_of(net, system), ms.polys, gates, bound_t=ctx.bound_t)
    hopeless = table.never_secure()
    if hopeless:  # proven before any solve
        return failed_solution("infeasible", no_secure_message(hopeless, ctx.bound_t,
                                                               FEAS_EPS_HZ),
                               ctx.deadline.elapsed(), info=info)

    if headroom_caps.applies(table.layout, system.units.count):  # certified static rows
        info.update(headroom_caps.HeadroomCaps(uc, net, table.layout, ms.polys, gates,
                                               ctx.bound_t).add(ctx.deadline.share_s("certify")))

    def secure(sched) -> bool:
        return not insecure(net, system, day, sched, cfg.criterion, cfg.tie_mw, ctx.bound_t)

    incumbent = None
    if start is not None and secure(start):
        # an incumbent only: copies at its commitment (all units on, mostly) slowed the first
        # master 2.8x on the quick study and were never where the optimum was
        incumbent = (start, float(info.start_objective or np.inf))
    info.build_s = ms.build_s + time.perf_counter() - tb
    info.solver_offset_s = ctx.deadline.elapsed()

    def repair_fn(sched, deadline: Deadline):
        # a share of what the caller's clock has left: the loop's clock ends where the
        # commitment-cost bound's time begins, which a repair once took (28 s of 45)
        cap = time.perf_counter() + SHARES["lazy_repair"] * max(0.0, deadline.left())
        return repair(system, day, net, cfg, ctx.backend, sched, shed_cap_mw, cap, uc.forced)

    repaired: set = set()
    if base is not None:  # the repair first: the first master (case a again) takes longer
        repaired.add(commitment_key(base["commitment"]))
        rep = repair_fn(base, ctx.deadline)
        info.base_repair = None if rep is None else rep[1]
        if rep is not None and secure(rep[0]) and (incumbent is None
                                                   or rep[1] < incumbent[1] - 1e-9):
            incumbent = rep
            info.incumbent_from_base_repair = True
    # the loop's bound starts at the master's root LP or case (a)'s from the start: a master
    # stopped early by its time share reports a useless one (47,557 on the quick day)
    info.base_bound = starts.base_bound
    lp = root_lp(ctx, uc.model)
    lb0 = max((b for b in (lp, starts.base_bound, ctx.cfg.bound_floor) if b is not None),
              default=None)
    why = _commit_cost_skip(ctx)
    if why is not None:
        info.update({"commit_cost_skipped": why})
    loop = _Loop(ctx, uc, table, secure, _start_values(ms, system.units.count), repair_fn,
                 repaired, shed_cap_mw)
    if why is None and info.incumbent_from_base_repair and \
            float(incumbent[0]["shed_mw"].sum()) < 1e-6:
        # the base repair's incumbent, shedding nothing: the bound first, with it for the
        # fixing, then the loop with the rest.  The loop's masters rarely beat that repair
        # (quick day, 20 s: one 12 s master returned case (a)'s commitment again and left
        # the gap at 4.3 %; the bound in those 12 s proves 0.78 %).  Otherwise the loop is
        # where the schedules come from (every-online-unit [8]: the bound first left the
        # start's shedding incumbent, gap 50.2 %, docs/milp.md)
        info.update({"commit_cost_first": True})
        pre = LoopOutcome("feasible", incumbent, lb0, [], 0, "", "start")
        pre = _commit_cost_bound(ctx, pre, shed_cap_mw, table, uc, secure,
                                 SHARES["commit_cost_loop"])
        out = loop.run(pre.incumbent, pre.best_bound)
        lb = max((b for b in (out.best_bound, pre.best_bound) if b is not None), default=None)
        out = dataclasses.replace(out, best_bound=lb, source=pre.source
                                  if out.source == "start" else out.source)
        if out.status == "feasible" and lb is not None and proven(out.incumbent, lb,
                                                                  ctx.cfg.mip_gap):
            out = dataclasses.replace(out, status="optimal")
        return _finish(ctx, out, table, uc, lp)
    # no incumbent yet: the loop first (its masters and polishes find the schedules), the
    # bound in the last part of the limit, with the loop's incumbent for its fixing
    if why is None:
        left = ctx.deadline.left()
        loop.ctx = dataclasses.replace(ctx, deadline=Deadline(
            ctx.t0, ctx.deadline.limit_s - SHARES["commit_costs"] * left))
    out = loop.run(incumbent, lb0)
    if why is None and out.status not in ("optimal", "infeasible"):
        out = _commit_cost_bound(ctx, out, shed_cap_mw, table, uc, secure,
                                 SHARES["commit_cost_polish"])
    return _finish(ctx, out, table, uc, lp)


def _commit_cost_skip(ctx: UCSolve) -> str | None:
    """Why the commitment-cost bound does not run for this solve (None: it does)."""
    if not ctx.cfg.commit_costs:
        return "commit_costs = false"
    why = commit_costs.applicable(ctx.net, ctx.system.units.count)
    if why is None and ctx.deadline.left() < commit_costs.MIN_LEFT_S:
        why = f"{ctx.deadline.left():.1f} s left, under {commit_costs.MIN_LEFT_S:g} s"
    return why


def settle_commitment(ctx: UCSolve, sched: dict, shed_cap_mw, cutoff: float | None,
                      limit_s: float, settled: bool = False):
    """:data:`fscuc.milp.commit_costs.Settle` for every-online-unit: the schedule's
    commitment polished first (an LP, or a free network's linearised LPs: a schedule in a
    second or two), then the exact dispatch MILP cut off below the better of ``cutoff`` and
    the polished cost (so it only has to prove nothing is cheaper: 3 s instead of 9 s on
    every-online-unit [8]).  No polish when ``cutoff`` is already a settled schedule's
    (1.3-2.2 s a round on every-online-unit [8], where it never beat one)."""
    end = time.perf_counter() + limit_s
    u = np.rint(sched["commitment"]).astype(np.int8)
    cand = None
    out = None if settled and cutoff is not None else \
        soft_polish(ctx.system, ctx.day, ctx.net, ctx.cfg, ctx.backend, u, shed_cap_mw,
                    max(0.3, limit_s / 3), point=sched)
    if out is not None and out[2].max() <= 0:
        cand = (out[0], out[1])
        own = commit_costs.cutoff_below(out[1], ctx.cfg.mip_gap)
        cutoff = own if cutoff is None else min(cutoff, own)
    lb, exact = exact_dispatch(ctx.system, ctx.day, ctx.net, ctx.cfg, ctx.backend, u,
                               shed_cap_mw, max(0.3, end - time.perf_counter()), cutoff)
    return lb, (exact if exact is not None else cand)


def _settles_beside_highs(backend) -> bool:
    """Whether the backend's settles may run in a thread beside the bound's HiGHS MILP:
    the bundled CBC only (HiGHS instances share one scheduler; another plugin's solver is
    unknown).  Every-online-unit [8]: the settles' 2-3.5 s a round then overlap the MILPs."""
    return getattr(backend, "solver_name", None) == "CBC"


def _commit_cost_bound(ctx: UCSolve, out: LoopOutcome, shed_cap_mw, table: CopyTable,
                       uc: UCModel, secure, keep: float) -> LoopOutcome:
    """:func:`fscuc.milp.commit_costs.bound_solve` until ``keep`` (a share) of the time left
    remains, then the bound MILP's commitment polished with the exact network (a schedule
    when ramps and lines let it be one): ``out`` with the better bound and incumbent, and
    "optimal" if the bound proves the incumbent."""
    inc = out.incumbent
    end = ctx.deadline.end - keep * max(0.0, ctx.deadline.left())
    settle = None
    if ctx.cfg.criterion == "every-online-unit":  # its exact dispatch is the criterion's
        def settle(sched, cutoff, limit_s, settled):
            return settle_commitment(ctx, sched, shed_cap_mw, cutoff, limit_s, settled)
    try:
        # the rounds may take the time kept for the polish and the loop after the bound:
        # each settles a commitment exactly (its polish included), and the loop stops at
        # once when they prove the incumbent (every-online-unit [8], 60 s: 0.013 % when
        # they had to stop at the bound's end, session 16)
        res = commit_costs.bound_solve(ctx.system, ctx.day, ctx.net, ctx.cfg, ctx.bound_t,
                                       layout_of(ctx.net, ctx.system), shed_cap_mw,
                                       None if inc is None else inc[1], end, settle=settle,
                                       nogood_end_s=ctx.deadline.end - FLOORS_S["master"],
                                       parallel_settle=_settles_beside_highs(ctx.backend))
    except Exception as exc:  # a bound is an extra: the loop's outcome stands
        ctx.info.update({"commit_cost_error": f"{type(exc).__name__}: {exc}"})
        return out
    ctx.info.update(res.info)
    source = out.source
    for cand in res.candidates:  # the no-good rounds' exact dispatches
        if secure(cand[0]) and (inc is None or cand[1] < inc[1] - 1e-9):
            inc, source = cand, "commitment costs"
    if res.schedule is not None and ctx.deadline.left() > FLOORS_S["master"] and \
            not res.info.get("commit_cost_nogood_rounds"):  # else settled exactly already
        # at most a round's polish: the exact one of a deeper free network is a MILP, which
        # once ran 19 s past a 300 s limit when it had the whole rest
        limit = max(0.3, min(ctx.deadline.left(), ctx.deadline.share_s("lazy_polish")))
        if dc_polish.applies(ctx.net):
            cand = linearised_polish(ctx, res.schedule, shed_cap_mw, limit)
        else:
            cand = polish(uc, table, res.schedule, lambda mm: ctx.optimize(mm, limit))
        ctx.info.update({"commit_cost_polish": None if cand is None else cand[1]})
        if cand is not None and secure(cand[0]) and (inc is None or cand[1] < inc[1] - 1e-9):
            inc, source = cand, "commitment costs"
    lb = out.best_bound
    if res.bound is not None and (lb is None or res.bound > lb):
        lb = res.bound
    status = "optimal" if proven(inc, lb if lb is not None else -np.inf, ctx.cfg.mip_gap) \
        else ("feasible" if inc is not None else out.status)
    return dataclasses.replace(out, status=status, best_bound=lb, incumbent=inc, source=source)


def _finish(ctx: UCSolve, out: LoopOutcome, table: CopyTable, uc: UCModel,
            root_lp_obj: float | None) -> Solution:
    info, net = ctx.info, ctx.net
    info.update({"lazy_rounds": out.rounds, "lazy_copies": len(table.copies),
                 "lazy_binaries": table.binaries, "incumbent_from": out.source,
                 "solution_from_start": out.source == "start",
                 "solver_s": sum(r["solve_s"] for r in out.rounds),
                 "solver_message": out.message})
    common = dict(neurons_total=table.neurons, neurons_folded=table.folded,
                  **model_sizes(uc.model))
    pn = None
    if out.incumbent is not None:
        # Accepted by the forward pass itself: the stored error is how far any secured
        # trip's prediction falls short of its hour's bound (0); the copies are exact where they
        # bind.
        pn = predicted(net, ctx.cfg.criterion, ctx.day, out.incumbent[0],
                       ctx.system.units.pmax_mw)
        info.insecure_hours = count_insecure_hours(pn, ctx.bound_t)
    first = info.start_found_s if out.source == "start" else None
    sol = loop_solution(out, ctx.t0, first, root_lp_obj, info, "lazy branch-and-check",
                        **common)
    if pn is not None:
        sol.predicted_nadir = pn
        sol.exactness_err = shortfall_hz(pn, ctx.bound_t)
    return sol

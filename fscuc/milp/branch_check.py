"""Branch-and-check (``[uc] formulation = "check"``, the default), for both criteria.

With the eq. (2) features (no context), the copy of unit g in hour t reads only the hour's
commitment u and g's own output P_g.  For one integer commitment the network is piecewise
linear in P_g, so the constraint "tripping g is predicted secure" is exactly
``a(u) <= P_g <= b(u)`` when the secure set of each commitment is one interval (checked, see
:func:`fscuc.milp.kinks.secure_span_1d`; ``a``, ``b`` exact from the kink points), and that
interval minus insecure gaps otherwise (:func:`fscuc.milp.kinks.secure_intervals_1d`); they
are tabled by :class:`fscuc.milp.cap_table.CapTable`.  No network is embedded.  The master
problem is the UC with valid cuts only — ``P_g <= cap u_g``, the envelope
``P_g <= alpha + beta . u`` fitted above every commitment's ``b`` — so each master is a
relaxation of the embedded model and its bound is a valid lower bound.  Each round:

1. solve the master (MIP start: the best secure schedule so far);
2. for every online (t, g) (largest-unit: the largest unit) whose output leaves
   ``[a(u*), b(u*)]`` add a cut that is exact at the master's commitment ``u*`` and valid at
   every other commitment (a small LP); an output inside a gap gets a disjunction on one new
   binary that binds at ``u*`` only;
3. fix the commitment and re-solve the dispatch LP with every online output inside its
   secure interval: if that is feasible the schedule is secure by the forward pass — an
   incumbent.  Largest-unit, when that fails or costs more than the master: keep the
   commitment and let a small MILP choose each hour's largest unit again
   (``largest_repair``; each master leaves the deadline's ``repair_reserve`` share for it).

It stops when the best incumbent is within ``mip_gap`` of the best master bound (a proof of
optimality for the embedded model, up to the 1e-6 relative rounding of ``a``, ``b``) or at the
time limit.  Finitely many commitments (and gaps) exist, so the cuts cannot cycle: a
commitment whose cut is in the master can only come back with its output inside the interval.
"""
from __future__ import annotations

import functools
import time

import mip
import numpy as np

from fscuc.milp import hull
from fscuc.milp.cap_certified import CertifiedCapTable
from fscuc.milp.cap_table import CapTable
from fscuc.milp.context import UCSolve
from fscuc.milp.deadline import FLOORS_S, SHARES
from fscuc.milp.embed import FEAS_EPS_HZ, TIE_BELOW, add_top_cut, start_values
from fscuc.milp.envelopes import largest_envelope
from fscuc.milp.incumbent import Start
from fscuc.milp.master import Master, build_master, proven, root_lp, take_round
from fscuc.milp.record import (LoopOutcome, count_insecure_hours, loop_solution, model_sizes,
                               shortfall_hz)
from fscuc.milp.rounds import root_rounds, separate_envelopes
from fscuc.milp.start import predicted, repair_schedule
from fscuc.types import Solution, TrainedModel

#: The stricter start runs only from this limit on: with 1 s sub-solves the bundled CBC
#: aborted ("double free or corruption") in 2-8 of 12 repeated 6 s solves; without them,
#: none did.  It also leaves short solves their time.
STRICTER_MIN_LIMIT_S = 100.0
#: Up to this many units the table enumerates every commitment (2^12 per hour).
MAX_ENUMERATED = 12


def applicable(net: TrainedModel, n_units: int) -> str | None:
    """Why branch-and-check cannot be used for ``net`` (None: it can)."""
    if net.feature_set == "paper+context":
        return "the predictor reads load and wind (context features): copies are not 1-D"
    if net.feature_set == "headroom":
        return "the predictor reads every unit's headroom: copies are not 1-D"
    if n_units > MAX_ENUMERATED and len(net.layers) == 1:
        # measured on large-quick's inertia floor (HiGHS, 60 s): tight 4.36 % gap, check
        # without enumeration 5.71 %
        return (f"{n_units} units and a linear predictor: tight embeds it exactly without "
                "neuron binaries")
    return None


class _Check:
    """One branch-and-check solve's master, interval table and forward-pass check."""

    def __init__(self, ctx: UCSolve, ms: Master, table: CapTable):
        self.ctx, self.ms, self.table = ctx, ms, table
        self.uc, self.m = ms.uc, ms.uc.model

    def secure(self, sched: dict) -> bool:
        """The forward pass: every trip the criterion selects is predicted secure."""
        ctx = self.ctx
        y = predicted(ctx.net, ctx.cfg.criterion, ctx.day, sched, ctx.system.units.pmax_mw)
        return count_insecure_hours(y, ctx.bound_t) == 0

    def start_values(self, sched: dict) -> list:
        """The master's MIP start of a secure schedule (mu: its selection; gap sides)."""
        uc, table = self.uc, self.table
        values = uc.start_values(sched["commitment"], sched["dispatch_mw"],
                                 sched["wind_used_mw"], sched["shed_mw"])
        if self.ms.mu is not None:
            sel = table.selection(sched)
            values += start_values(self.ms.emb, self.ctx.net, {},
                                   {t: (g[0] if g else None) for t, g in sel.items()})
        return values + table.gap_start(sched)

    def secure_polish(self, sched: dict, sel: dict):
        """Fix the commitment of ``sched`` (and the largest unit ``sel``), keep every
        selected output inside its secure interval and re-solve the LP: (schedule,
        objective), or None if that LP has no solution."""
        uc, table, m = self.uc, self.table, self.m
        bounds = table.secure_bounds(sched, sel)
        if bounds is None:
            return None
        u = sched["commitment"]
        fix = [(uc.u[t][g], float(np.rint(u[t, g]))) for t in range(uc.hours)
               for g in range(table.G)]
        if table.largest:
            for t, mu in table.mu.items():
                fix += [(v, 1.0 if g in sel[t] else 0.0) for g, v in enumerate(mu)]
                if t in table.mu_none:
                    fix.append((table.mu_none[t], 0.0 if sel[t] else 1.0))
        saved = []
        try:
            for v, val in fix:
                saved.append((v, v.lb, v.ub))
                v.lb = v.ub = val
            for (t, g), (lo, hi) in bounds.items():
                p = uc.p[t][g]
                saved.append((p, p.lb, p.ub))
                p.lb, p.ub = max(p.lb, lo), min(p.ub, hi)
            if self.ctx.relax(m, self.ctx.deadline.lp_s()) != mip.OptimizationStatus.OPTIMAL:
                return None
            return uc.schedule(), float(m.objective_value)
        finally:
            for v, lb, ub in saved:
                v.lb, v.ub = lb, ub

    def largest_repair(self, sched: dict, limit_s: float):
        """Largest-unit, when the polish with the master's largest units fails or costs more
        than the master: keep the commitment, let the MILP choose each hour's largest unit
        again (the mu tie rule stays in the model) with every online unit's exact secure
        interval gated by its mu, then polish that choice.  (schedule, objective), or None."""
        uc, table, m = self.uc, self.table, self.m
        u = sched["commitment"]
        pmax = np.asarray(uc.system.units.pmax_mw, float)
        saved, rows = [], []
        try:
            for t in range(uc.hours):
                for g in range(table.G):
                    v = uc.u[t][g]
                    saved.append((v, v.lb, v.ub))
                    v.lb = v.ub = float(np.rint(u[t, g]))
            for t in range(uc.hours):
                for g in np.nonzero(u[t] > 0.5)[0]:
                    mu, p = table.mu[t][g], uc.p[t][g]
                    i = table.lookup(t, int(g), u[t])
                    if i is None or not np.isfinite(table.b[(t, g)][i]):
                        saved.append((mu, mu.lb, mu.ub))
                        mu.ub = 0.0  # never the largest at this commitment
                        continue
                    (lo, hi), = table.secure_bounds(sched, {t: [int(g)]}).values()
                    if np.isfinite(hi):
                        rows.append(m.add_constr(p <= hi + (pmax[g] - hi) * (1 - mu)))
                    if np.isfinite(lo):
                        rows.append(m.add_constr(p >= lo * mu))
            res = self.ctx.optimize(m, limit_s, progress=False)
            if res["objective"] is None:
                return None
            found = uc.schedule()
            mu_values = table.mu_values()
        finally:
            if rows:
                m.remove(rows)
            for v, lb, ub in reversed(saved):
                v.lb, v.ub = lb, ub
        return self.secure_polish(found, table.selection(found, mu_values))

    def cut(self, sched: dict, bad: list, cut_at: set) -> int:
        """A cut per violation not cut before at its commitment (a cut is exact there);
        returns how many were added."""
        fresh = 0
        for t, g, kind in bad:
            key = (t, g, kind, np.rint(sched["commitment"][t]).astype(np.int8).tobytes())
            if key in cut_at:
                continue
            cut_at.add(key)
            fresh += bool(self.table.add_cut(t, g, sched["commitment"][t], kind))
        return fresh

    def repair(self, entry: dict, sched: dict):
        """Beyond 12 units, where the master's commitment does not polish secure: the
        start's repair rounds from it (units kept online, caps, one more unit where needed;
        :func:`fscuc.milp.start.repair_schedule`), then the polish; (schedule, objective) of
        a secure schedule or None.  At most the ``large_repair`` share of the limit."""
        ctx = self.ctx
        tq = time.perf_counter()
        budget = self.budget_s("large_repair")
        rep = None if budget < 1.0 else repair_schedule(
            ctx.system, ctx.day, ctx.net, ctx.cfg, ctx.backend, sched, budget)
        entry["large_repair_s"] = round(time.perf_counter() - tq, 3)
        if rep is None:
            entry["large_repair"] = "failed"
            return None
        pol = self.secure_polish(rep[0], self.table.selection(rep[0]))
        if pol is None or not self.secure(pol[0]) or pol[1] > rep[1]:
            pol = rep if self.secure(rep[0]) else None
        entry["large_repair"] = None if pol is None else pol[1]
        return pol

    def budget_s(self, share: str) -> float:
        """The named share of the limit, but never into the next master's floor."""
        deadline = self.ctx.deadline
        return min(deadline.left() - FLOORS_S["master"], deadline.share_s(share))

    def improve(self, incumbent: tuple, budget_s: float) -> tuple[tuple, int]:
        """Local search on a secure schedule (beyond 12 units, where repairs add units
        greedily): switch one unit off in the first or last hour of one of its online runs,
        or swap it there for a unit whose run that hour extends (:func:`_moves`; min
        up/down, ramps and the initial state are the polish LP's to refuse), polish with
        the exact intervals at the new commitment, keep the first cheaper secure one; again
        from it, until no move pays or ``budget_s`` is spent.  Returns (the best schedule
        and objective, moves kept).  wecc179-wind every-online-unit [32], CBC: the start
        15,862,427 -> 15,853,432 with switches off only, -> 15,840,963 (15 s) with swaps;
        the solve's final incumbent 15,833,821 (docs/milp.md)."""
        end = time.perf_counter() + budget_s
        best, kept, tried = incumbent, 0, set()
        pmin = np.asarray(self.uc.system.units.pmin_mw, float)
        while time.perf_counter() < end:
            u = np.rint(best[0]["commitment"]).astype(np.int8)
            found = None
            for t, g, on in _moves(u):
                if time.perf_counter() >= end:
                    break
                cand = {k: np.array(v, copy=True) for k, v in best[0].items()
                        if isinstance(v, np.ndarray)}
                cand["commitment"][t, g] = 0
                cand["dispatch_mw"][t, g] = 0.0
                if on is not None:
                    cand["commitment"][t, on] = 1
                    cand["dispatch_mw"][t, on] = pmin[on]
                code = cand["commitment"].tobytes()
                if code in tried:
                    continue
                tried.add(code)
                pol = self.secure_polish(cand, self.table.selection(cand))
                if pol is not None and pol[1] < best[1] - 1e-6 * abs(best[1]) and \
                        self.secure(pol[0]):
                    found = pol
                    break
            if found is None:
                break
            best, kept = found, kept + 1
        return best, kept

    def improved(self, incumbent: tuple, entry: dict) -> tuple:
        """:meth:`improve` within the ``large_improve`` share, logged in ``entry``."""
        ti = time.perf_counter()
        budget = self.budget_s("large_improve")
        if budget > 1.0:
            incumbent, entry["improve_moves"] = self.improve(incumbent, budget)
            entry["improved"] = incumbent[1]
        entry["improve_s"] = round(time.perf_counter() - ti, 3)
        return incumbent

    def candidate(self, entry: dict, sched: dict, sel: dict, res: dict, reserve: float):
        """The round's polished schedule; largest-unit, when it fails or costs more than
        the master, the repair of the master's commitment if that is better."""
        cfg, deadline = self.ctx.cfg, self.ctx.deadline
        pol = self.secure_polish(sched, sel)
        ok = pol is not None and self.secure(pol[0])  # one forward pass per candidate
        entry["polish"] = "infeasible" if pol is None else ("secure" if ok else "insecure")
        if not ok and isinstance(self.table, CertifiedCapTable):
            fixed = self.repair(entry, sched)  # secure or None
            if fixed is not None:
                pol, ok = fixed, True
        worse = not ok or \
            pol[1] > res["objective"] + cfg.mip_gap * abs(res["objective"]) + 1e-6
        if self.table.largest and worse and deadline.left() > 0.2:
            tq = time.perf_counter()
            # capped: a repair that will not finish must not eat the rounds' time
            cap_s = min(deadline.left(), max(reserve, 2.0))
            rep = self.largest_repair(sched, max(0.2, cap_s))
            entry["repair"] = "infeasible" if rep is None else (
                "secure" if self.secure(rep[0]) else "insecure")
            entry["repair_s"] = round(time.perf_counter() - tq, 3)
            if rep is not None and self.secure(rep[0]) and (not ok or rep[1] < pol[1]):
                pol = rep
        return pol

    def run(self, incumbent: tuple | None) -> LoopOutcome:
        """The rounds of the module doc until proven within ``mip_gap`` or the deadline.
        ``incumbent``: (schedule, objective) known secure, or None.  Returns the best
        incumbent, the best bound and the per-round log."""
        ctx, uc, table, m = self.ctx, self.uc, self.table, self.m
        lb, rounds = -np.inf, []
        status, nodes, message = "no_incumbent", 0, ""
        source = "start" if incumbent is not None else None
        seen: set = set()
        cut_at: set = set()  # (t, g, kind, commitment) already cut
        reserve = ctx.deadline.share_s("repair_reserve") if table.largest else 0.0
        # beyond 12 units each master gets a share of the time left (time to repair and
        # cut), until one stops by it with nothing to cut: the next then gets the rest
        share = isinstance(table, CertifiedCapTable)
        if share:
            # CBC's preprocessing off (HiGHS ignores the switch): wecc179-wind's first
            # every-online-unit [32] master, read from a file, was optimal in 18 s without
            # it and unfinished at 100 s with it; in the loop optimal in 38 s, against
            # 71-104 s (docs/milp.md).  Only here: the start's case (a) got worse off.
            m.preprocess = 0
        if share and incumbent is not None:
            ctx.info.start_improve = {}
            incumbent = self.improved(incumbent, ctx.info.start_improve)
        while True:
            left = ctx.deadline.left()
            if left < FLOORS_S["master"] and rounds:
                break
            left = max(left, FLOORS_S["master"])
            if incumbent is not None:
                m.start = self.start_values(incumbent[0])
            # largest-unit: a master stopped by the limit leaves time to repair its commitment
            master_left = max(FLOORS_S["master"], left - reserve) if left > 2 * reserve \
                else left
            if share:
                master_left = max(FLOORS_S["master"], SHARES["large_master"] * master_left)
            tr = time.perf_counter()
            res = ctx.optimize(m, master_left)
            nodes += int(res["nodes"] or 0)
            message = res.get("message", "")
            entry, lb, stop = take_round(res, rounds, lb)
            if stop is not None:
                status = "infeasible" if stop == "infeasible" else status
                break
            sched = uc.schedule()
            sel = table.selection(sched, table.mu_values() if table.largest else None)
            point = (np.rint(sched["commitment"]).astype(np.int8).tobytes(),
                     repr(sorted(sel.items())))
            bad = table.violations(sched, sel)
            entry["violations"] = len(bad)
            fresh = self.cut(sched, bad, cut_at)
            pol = self.candidate(entry, sched, sel, res, reserve)
            if pol is not None and self.secure(pol[0]):
                entry["repaired"] = pol[1]
                if incumbent is None or pol[1] < incumbent[1] - 1e-9:
                    incumbent, source = pol, f"round {len(rounds)}"
                    if share:
                        incumbent = self.improved(incumbent, entry)
            entry["wall_s"] = round(time.perf_counter() - tr, 3)
            if proven(incumbent, lb, ctx.cfg.mip_gap):
                status = "optimal"
                break
            if not bad and res["status"] != "optimal":
                if share and ctx.deadline.left() > FLOORS_S["master"]:
                    share = False
                    continue
                break  # the time ran out inside a master: its bound is the best there is
            if point in seen and not fresh:  # every cut at this commitment is in: only
                entry["repeated"] = True  # solver tolerance lets it back; its polish counted
                break
            seen.add(point)
        if incumbent is not None and status != "optimal" and status != "infeasible":
            status = "feasible"
        return LoopOutcome(status, incumbent, lb if lb > -np.inf else None, rounds, nodes,
                           message, source)


def stricter_start(ctx: UCSolve):
    """Largest-unit: the every-online-unit schedule (hull cuts make it fast) secures the
    largest unit's trip too, so it is a start — often far better than the heuristic one,
    whose masters' commitments rarely polish into secure schedules.  Solved by
    ``ctx.resolve`` with the deadline's ``stricter_start`` share.  (schedule, objective) or
    None."""
    info, cfg = ctx.info, ctx.cfg
    ts = time.perf_counter()
    sub = ctx.resolve(cfg.replace(
        criterion="every-online-unit",
        time_limit_s=max(FLOORS_S["stricter_start"], ctx.deadline.share_s("stricter_start")),
        stricter_start=False))
    info.stricter_start_s = time.perf_counter() - ts
    info.stricter_start_status = sub.status
    if sub.objective is None or sub.commitment is None:
        return None
    info.stricter_start_objective = sub.objective
    sched = {"commitment": sub.commitment, "dispatch_mw": sub.dispatch_mw,
             "wind_used_mw": sub.wind_used_mw, "shed_mw": sub.shed_mw}
    return sched, float(sub.objective)


def _build(ctx: UCSolve, shed_cap_mw: float | None) -> tuple[Master, CapTable]:
    """The master with its static rows: caps, floors and envelope cuts per unit and, for
    largest-unit, the hour's largest-output envelope (no mu: strong in the LP)."""
    net, info = ctx.net, ctx.info
    ms = build_master(ctx.system, ctx.day, ctx.cfg, ctx.backend, shed_cap_mw)
    tb = time.perf_counter()
    uc = ms.uc
    # beyond 12 units nothing is enumerated: intervals where visited, certified cuts
    if uc.system.units.count <= MAX_ENUMERATED:
        table = CapTable(uc, net, ms.polys, mu=ms.mu, bound_t=ctx.bound_t)
    else:
        table = CertifiedCapTable(uc, net, ms.polys, mu=ms.mu, bound_t=ctx.bound_t)
        table.deadline = ctx.deadline
    table.mu_none = ms.emb.mu_none
    info.secure_sets_with_gaps = table.holes
    info.update(table.add_static_rows(ms.emb))
    info.update(getattr(table, "info", {}))
    if ms.mu is not None:  # the hour's largest output may trip securely
        for t in range(uc.hours):
            need_hz = float(ctx.bound_t[t]) + FEAS_EPS_HZ
            env = largest_envelope(net.layers, ms.polys[t], False, need_hz, TIE_BELOW)
            if env is not None:
                add_top_cut(uc, ms.emb, t, env)
    info.build_s = ms.build_s + time.perf_counter() - tb
    info.commitments = int(sum(len(r) for r in table.rows.values()))
    return ms, table


def _root(ctx: UCSolve, ms: Master, table: CapTable) -> float | None:
    """Root rounds (hull cuts for every-online-unit, else envelope separation), bounded by
    a count; then the root LP, whose bound is kept.  Returns the root LP's objective."""
    cfg, info, m, emb = ctx.cfg, ctx.info, ms.uc.model, ms.emb
    budget = ctx.deadline.at("root_rounds_end") - time.perf_counter()
    sets = hull.hour_sets(table) if ms.mu is None and cfg.hull_rounds > 0 else {}
    if sets:  # every-online-unit: the hours' hull cuts subsume the envelope separation
        info.update(hull.separate(ms.uc, sets, cfg.hull_rounds, budget,
                                  functools.partial(root_rounds, relax=ctx.relax)))
    elif emb.envelopes and cfg.cut_rounds > 0:
        info.update(separate_envelopes(m, emb, cfg.cut_rounds, budget, ctx.relax))
    return root_lp(ctx, m)


def solve(ctx: UCSolve, starts: Start) -> Solution:
    """One UC day by branch-and-check (picked by :func:`fscuc.milp.solve.solve_uc`)."""
    cfg, info, start = ctx.cfg, ctx.info, starts.schedule
    ms, table = _build(ctx, starts.shed_cap_mw)
    root_lp = _root(ctx, ms, table)
    check = _Check(ctx, ms, table)
    incumbent = None
    if start is not None:  # the start with its dispatch re-optimised
        pol = check.secure_polish(start, table.selection(start))
        incumbent = pol if pol is not None and check.secure(pol[0]) else None
        if incumbent is None and check.secure(start):
            incumbent = (start, float(info.start_objective or np.inf))
    if ms.mu is not None and cfg.stricter_start and \
            ctx.deadline.limit_s >= STRICTER_MIN_LIMIT_S:
        stricter = stricter_start(ctx)
        if stricter is not None and check.secure(stricter[0]) and \
                (incumbent is None or stricter[1] < incumbent[1] - 1e-9):
            incumbent = stricter
            info.incumbent_from_stricter = True
    info.solver_offset_s = ctx.deadline.elapsed()
    out = check.run(incumbent)
    return _finish(ctx, ms, table, out, root_lp, start)


def _finish(ctx: UCSolve, ms: Master, table: CapTable, out: LoopOutcome, root_lp,
            start) -> Solution:
    info, net, uc = ctx.info, ctx.net, ms.uc
    info.solver_s = sum(r["solve_s"] for r in out.rounds)
    info.check_rounds = out.rounds
    info.check_cuts = table.cuts
    info.incumbent_from = out.source
    info.solution_from_start = out.source == "start"
    info.solver_message = out.message
    # as the tight formulation counts them: a copy per (hour, unit), here every one folded
    n_neurons = sum(net.hidden) * uc.hours * uc.system.units.count
    common = dict(neurons_total=n_neurons, neurons_folded=n_neurons, **model_sizes(uc.model))
    pn = None
    if out.incumbent is not None:
        pn = predicted(net, ctx.cfg.criterion, ctx.day, out.incumbent[0],
                       ctx.system.units.pmax_mw)
        info.insecure_hours = count_insecure_hours(pn, ctx.bound_t)
    first = info.start_found_s if start is not None else None
    sol = loop_solution(out, ctx.t0, first, root_lp, info, "branch-and-check", **common)
    if pn is not None:
        # No network is embedded: the schedule is accepted by the forward pass itself, so
        # the stored error is how far any secured trip's prediction falls short of its
        # hour's bound (0).
        sol.predicted_nadir = pn
        sol.exactness_err = shortfall_hz(pn, ctx.bound_t)
    return sol


def _moves(u: np.ndarray):
    """The local search's moves on ``u`` [T, G] as (hour, unit off, unit on or None): every
    run end switched off first, then each run end swapped for a unit whose own run it
    extends by that hour (online the hour before or after, offline at it)."""
    ends = _run_ends(u)
    for t, g in ends:
        yield t, g, None
    T = u.shape[0]
    for t, g in ends:
        near = np.zeros(u.shape[1], dtype=bool)
        if t > 0:
            near |= u[t - 1] > 0
        if t + 1 < T:
            near |= u[t + 1] > 0
        for k in np.flatnonzero(near & (u[t] == 0)):
            yield t, g, int(k)


def _run_ends(u: np.ndarray) -> list[tuple[int, int]]:
    """(hour, unit) of the first and the last hour of every online run of ``u`` [T, G]."""
    out = []
    T, G = u.shape
    for g in range(G):
        col = np.r_[0, u[:, g], 0]
        starts = np.flatnonzero(np.diff(col) == 1)
        stops = np.flatnonzero(np.diff(col) == -1) - 1
        for a, b in zip(starts, stops):
            out.append((int(a), g))
            if b != a:
                out.append((int(b), g))
    return out

"""The repair heuristic: a secure schedule near a given one (multi-input networks).

From a commitment (a master's, or the heuristic start's case (a) schedule): re-dispatch it
with every online unit's trip secured up to a priced shortfall (shedding off; an LP for
concave-dispatch networks), start the cheapest offline unit (capacity cost per MW) in every
hour the criterion still finds insecure, keep min up/down by only turning units on, and where
all units are on secure only the largest unit's trip (mu there).  Units are only ever added,
so it assumes more units online help: true of physically trained networks, not of random
ones.
"""
from __future__ import annotations

import time

import mip
import numpy as np

from fscuc.milp import dc_polish
from fscuc.milp import embed as em
from fscuc.milp.backoff import hour_bounds
from fscuc.milp.lazy_copies import CopyTable, near_tie_gates
from fscuc.milp.master import build_master
from fscuc.milp.settings import UCSettings
from fscuc.milp.trips import insecure, trips


#: The repair's price of a shortfall ($ per Hz and hour): 0.1 Hz costs as much as 10 MWh of
#: unserved load at the default VOLL; the repair's dispatch sheds nothing, so a shortfall
#: says the commitment needs another unit there.
SLACK_PRICE_PER_HZ = 1e6


def fill_min_up_down(on: np.ndarray, system, forced: np.ndarray) -> np.ndarray:
    """Turn units on (never off) until every start lasts its min up time and every stop its
    min down time; hours the initial state forces off stay off."""
    un = system.units
    on = np.asarray(on, dtype=np.int8).copy()
    T, G = on.shape
    for g in range(G):
        up, down = int(un.min_up_h[g]), int(un.min_down_h[g])
        prev = np.r_[int(bool(un.init_on[g])), on[:-1, g]]
        for t in range(T):
            if on[t, g] and not prev[t]:  # a start: on for `up` hours
                on[t:t + up, g] = np.where(forced[t:t + up, g] < 0, on[t:t + up, g], 1)
            prev = np.r_[int(bool(un.init_on[g])), on[:-1, g]]
        for t in range(1, T):
            if prev[t] and not on[t, g]:  # a stop: the next start at least `down` later
                nxt = np.flatnonzero(on[t:t + down, g])
                if len(nxt):
                    on[t:t + nxt[0], g] = 1
                prev = np.r_[int(bool(un.init_on[g])), on[:-1, g]]
    return on


def cheapest_off(system, u_t: np.ndarray, forced_t: np.ndarray) -> int | None:
    """The offline unit whose capacity costs least (no-load plus Pmin at its marginal cost,
    per MW of Pmax); None if none may start."""
    un = system.units
    cost = (un.cost_noload_per_h + un.cost_per_mwh * un.pmin_mw) / np.maximum(un.pmax_mw, 1e-9)
    free = np.flatnonzero((u_t < 0.5) & (forced_t >= 0))
    return None if not len(free) else int(free[np.argmin(cost[free])])


def soft_polish(system, day, net, cfg, backend, u: np.ndarray, shed_cap_mw, limit_s: float,
                 lu_hours: frozenset = frozenset(), shed_hours: frozenset = frozenset(),
                 point: dict | None = None):
    """The cheapest dispatch at commitment ``u`` with every online unit's trip secured up to
    a priced shortfall per hour (stricter than largest-unit, so good for both criteria, and
    without mu binaries: an LP for concave-dispatch networks); in ``lu_hours`` only the
    largest unit's trip (the eq. 3 mu tie rule).  In ``shed_hours`` the trips are secured
    without a shortfall, shedding load at its price where nothing else can.  A free-shape
    one-hidden-layer network is linearised at ``point`` (a schedule's ``dispatch_mw`` and
    ``wind_used_mw``; None: every online unit at Pmin) and re-linearised
    (:mod:`fscuc.milp.dc_polish`) instead of a binary per unstable neuron.  Returns
    (schedule, fuel objective, shortfall [T]) or None."""
    cfg = UCSettings.of(cfg)

    def solve_at(nets, left_s):
        return _dispatch_at(system, day, net, cfg, backend, u, shed_cap_mw, left_s,
                            lu_hours, shed_hours, nets)

    if not dc_polish.applies(net):
        return solve_at(None, limit_s)
    bound_t = hour_bounds(net, cfg, system, day)
    if point is None:
        point = {"dispatch_mw": np.zeros(u.shape), "wind_used_mw": np.zeros(
            np.asarray(day.wind_mw).shape)}

    def secured(sched):
        out = [(t, g) for t, g in trips(sched, "every-online-unit") if t not in lu_hours]
        return out + [(t, g) for t, g in trips(sched, "largest-unit", cfg.tie_mw)
                      if t in lu_hours]

    return dc_polish.polish(solve_at, secured, net, system, day, u, point, bound_t,
                            SLACK_PRICE_PER_HZ, time.perf_counter() + limit_s)


def _dispatch_model(system, day, net, cfg: UCSettings, backend, u: np.ndarray, shed_cap_mw,
                    lu_hours: frozenset, shed_hours: frozenset, nets):
    """:func:`soft_polish`'s model at commitment ``u``: ``(uc, slack)``, the objective with
    each hour's priced shortfall ``slack[t]`` (fixed to 0 in ``shed_hours``, where load is
    shed instead); ``nets``: each copy's network (None: the case's)."""
    ms = build_master(system, day, cfg.replace(criterion="every-online-unit"), backend,
                      shed_cap_mw)
    uc, m = ms.uc, ms.uc.model
    for t, var in enumerate(uc.shed):  # security bought by shedding: only where asked
        if var is not None and t not in shed_hours:
            var.ub = 0.0
    for t in lu_hours:
        em.mu_tie_rule(uc, ms.emb, t, ms.polys[t])
    gates = ms.emb.mu or None
    if gates and cfg.tie_mw > 0:
        gates = near_tie_gates(uc, gates, cfg.tie_mw, hours=sorted(lu_hours))
    slack = {t: m.add_var(f"short_{t}", lb=0.0, ub=0.0 if t in shed_hours else mip.INF)
             for t in range(uc.hours)}
    table = CopyTable(uc, net, em.layout_of(net, system), ms.polys, gates, slack=slack,
                      bound_t=hour_bounds(net, cfg, system, day))
    for t in range(uc.hours):
        for g in range(system.units.count):
            uc.u[t][g].lb = uc.u[t][g].ub = float(u[t, g])
            if u[t, g]:
                table.add(t, g, u[t], None if nets is None else nets[(t, g)])
    m.objective = m.objective + SLACK_PRICE_PER_HZ * mip.xsum(slack.values())
    return uc, slack


def _dispatch_at(system, day, net, cfg: UCSettings, backend, u: np.ndarray, shed_cap_mw,
                 limit_s: float, lu_hours: frozenset, shed_hours: frozenset, nets):
    """:func:`soft_polish`'s model, solved once."""
    cfg = UCSettings.of(cfg)
    uc, slack = _dispatch_model(system, day, net, cfg, backend, u, shed_cap_mw, lu_hours,
                                shed_hours, nets)
    res = backend.optimize(uc.model, time_limit_s=max(0.3, limit_s), mip_gap=cfg.mip_gap,
                           threads=cfg.threads)
    if res["objective"] is None:
        return None
    short = np.array([slack[t].x or 0.0 for t in range(uc.hours)])
    return uc.schedule(), float(res["objective"] - SLACK_PRICE_PER_HZ * short.sum()), short


def exact_dispatch(system, day, net, cfg, backend, u: np.ndarray, shed_cap_mw,
                   limit_s: float, cutoff: float | None = None):
    """The cheapest dispatch at commitment ``u`` with every online unit's trip secured by the
    network embedded exactly (a binary per unstable neuron; load shed where the study
    allows, within ``shed_cap_mw``), for a bound (:data:`fscuc.milp.commit_costs.Settle`):
    ``(lb, (schedule, objective) or None)``, ``lb`` bounding every such dispatch cheaper than
    ``cutoff`` (the solver's cutoff: ``cutoff`` itself when it proves there is none)."""
    cfg = UCSettings.of(cfg)
    # every hour a shedding hour: no priced shortfall, the criterion itself
    uc, _ = _dispatch_model(system, day, net, cfg, backend, u, shed_cap_mw, frozenset(),
                            frozenset(range(day.hours)), None)
    m = uc.model
    if cutoff is not None:
        m.cutoff = float(cutoff)
    res = backend.optimize(m, time_limit_s=max(0.3, limit_s), mip_gap=cfg.mip_gap,
                           threads=cfg.threads)
    if res["status"] == "infeasible":
        return (np.inf if cutoff is None else float(cutoff)), None
    lb = -np.inf if res["best_bound"] is None else float(res["best_bound"])
    if cutoff is not None:
        lb = min(lb, float(cutoff))
    if res["objective"] is None:
        return lb, None
    return lb, (uc.schedule(), float(res["objective"]))


def repair(system, day, net, cfg, backend, sched: dict, shed_cap_mw, deadline: float,
           forced: np.ndarray, max_rounds: int = 12) -> tuple[dict, float] | None:
    """From ``sched``'s commitment: re-dispatch with every trip secured, and where an hour
    cannot be, start its cheapest offline unit (min up/down kept), until every hour is.  An
    hour no unit can be added to (all on, or largest-unit with only its largest trip left)
    is secured by shedding the least load that does it (the study's VOLL; within the shed
    cap), if the study allows shedding.  ``deadline``: a ``perf_counter`` time."""
    cfg = UCSettings.of(cfg)
    u = np.rint(sched["commitment"]).astype(np.int8)
    bound_t = hour_bounds(net, cfg, system, day)
    lu_hours: set = set()  # largest-unit hours that no unit can be added to
    shed_hours: set = set()  # ... and that still are insecure: secured by shedding
    point = sched  # where a free network is linearised first: the schedule repaired
    for _ in range(max_rounds):
        left = deadline - time.perf_counter()
        if left < 0.5:
            return None
        u = fill_min_up_down(u, system, forced)
        out = soft_polish(system, day, net, cfg, backend, u, shed_cap_mw, left,
                           frozenset(lu_hours), frozenset(shed_hours), point)
        if out is None:
            return None
        polished, objective, _ = out
        point = polished
        # the study's criterion decides (the polish secured every online unit, if it could)
        bad = sorted({t for t, _ in insecure(net, system, day, polished, cfg.criterion,
                                             cfg.tie_mw, bound_t)})
        if not bad:
            return polished, objective
        progress = False
        for t in bad:
            g = cheapest_off(system, u[t], forced[t])
            if g is not None:
                u[t, g] = 1
                progress = True
            elif cfg.criterion == "largest-unit" and t not in lu_hours:
                lu_hours.add(t)  # all units on: secure only the largest unit's trip there
                progress = True
            elif cfg.shedding and t not in shed_hours:
                # a back-off or a stricter criterion can ask more than any dispatch of
                # every unit gives (quick day, hour 18: the network's best with the line
                # limits is 49.205 Hz); without this the incumbent stayed the start's,
                # which sheds in every hour it cannot secure (6.2 M against a 1.44 M bound)
                shed_hours.add(t)
                progress = True
        if not progress:
            return None
    return None

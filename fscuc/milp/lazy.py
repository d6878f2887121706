"""Branch-and-check for predictors that read more than the trip slot (``headroom`` and
``paper+context`` features): the exact network, embedded lazily at the commitments the
master visits.

:mod:`fscuc.milp.check` relies on the network reading only the commitment and the tripped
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
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import mip
import numpy as np

from fscuc.closedloop import secured_trips
from fscuc.milp import bounds as bd
from fscuc.milp import embed as em
from fscuc.milp.master import build_master, proven, take_round
from fscuc.milp.uc import UCModel
from fscuc.system.features import FeatureLayout, features, largest_unit, row_inputs
from fscuc.types import TrainedModel


#: The feature sets whose networks read more than the trip slot: the lazy formulation's.
LAZY_FEATURE_SETS = ("headroom", "paper+context")


def applicable(net: TrainedModel) -> str | None:
    """Why the lazy formulation cannot be used for ``net`` (None: it can)."""
    if net.feature_set not in LAZY_FEATURE_SETS:
        return f"feature set {net.feature_set!r}: branch-and-check's 1-D intervals apply"
    return None


def secures_near_ties(formulation: str, feature_set: str) -> bool:
    """Whether ``[uc] tie_mw`` > 0 is supported: by check-lazy only so far."""
    return formulation == "check" and feature_set in LAZY_FEATURE_SETS


@dataclass
class CopyTable:
    """The commitment copies added so far, by ``(hour, tripped unit, commitment bytes)``."""

    uc: UCModel
    net: TrainedModel
    layout: FeatureLayout
    polys: list
    mu: dict | None
    copies: set = field(default_factory=set)
    binaries: int = 0
    folded: int = 0
    neurons: int = 0
    #: the repair model's per-hour shortfall variables (Hz): copies there are soft
    slack: dict | None = None

    @property
    def need(self) -> float:
        return self.net.bound + em.FEAS_EPS_HZ

    def add(self, t: int, g: int, u_t: np.ndarray) -> bool:
        """Add the copy for trip g at hour t with commitment ``u_t``; False if present.  A
        commitment that can never be secure gets a no-good row on ``d`` instead."""
        key = (t, g, _key(u_t))
        if key in self.copies:
            return False
        uc, m = self.uc, self.uc.model
        un = uc.system.units
        G = un.count
        on = np.rint(u_t).astype(bool)
        poly = self.polys[t]
        for k in range(G):
            poly = poly.with_status(k, bool(on[k]))
        d = mip.xsum((1 - uc.u[t][k]) if on[k] else uc.u[t][k] for k in range(G))
        if self.mu is not None and t in self.mu and on.any():  # nobody online: mu_none
            d = d + (1 - self.mu[t][g])
        pre = self.bounds(poly, g if on.any() else None)
        soft = self.slack[t] if self.slack is not None else 0.0
        if pre is None or pre[-1][1][0] < self.need:  # never secure at this commitment
            if self.slack is None:
                m.add_constr(d >= 1, name=f"nogood_{t}_{g}_{len(self.copies)}")
            elif pre is not None:  # the repair (u fixed, d = 0): the hour falls this short
                m.add_constr(soft >= self.need - float(pre[-1][1][0]))
            self.copies.add(key)
            return True
        shadow = self._shadow(t, on, poly, d)
        x: list = [float(v) for v in on] + [0.0] * G
        x[G + g] = shadow["p"][g]
        # an offline unit's headroom is 0 (its shadow output is the constant 0)
        x += em.extra_columns(self.layout, [float(v) for v in on], shadow["p"],
                              uc.day.load_mw[t], shadow["wind"])
        name = f"lz{t}_{g}_{len(self.copies)}"
        y, neurons, folded = em.add_network(m, self.net, x, pre, fold=True, const_m=None,
                                            name=name)
        big = max(0.0, self.need - float(pre[-1][0][0]))
        m.add_constr(y + soft >= self.need - big * d, name=f"{name}_freq")
        self.neurons += sum(self.net.hidden)
        self.folded += folded
        self.binaries += sum(1 for layer in neurons for kind, _, _ in layer if kind == "relu")
        self.copies.add(key)
        return True

    def bounds(self, poly, g: int | None):
        """Every layer's bounds over ``poly`` with g tripped (None: nobody online, every
        slot 0); None if the region is empty."""
        G = self.uc.system.units.count
        un = self.uc.system.units
        lo, hi = bd.feature_box(poly, self.layout)
        lo[G:2 * G], hi[G:2 * G] = 0.0, 0.0
        if g is not None:
            lo[G + g], hi[G + g] = float(un.pmin_mw[g]), float(un.pmax_mw[g])
        return bd.region_bounds(self.net.layers, poly, self.layout,
                                bd.interval_forward(self.net.layers, lo, hi), trip=g)

    def never_secure(self) -> dict:
        """Presolve from the bounds: per hour, trips that are never secure get their gate
        fixed to 0 (mu_g, or u_g for every-online-unit); returns ``{hour: best upper bound}``
        for hours where no commitment can be secure."""
        uc, G = self.uc, self.uc.system.units.count
        hopeless = {}
        for t, poly in enumerate(self.polys):
            best = -np.inf
            for g in range(G):
                pre = self.bounds(poly.with_status(g, True), g)
                hi = -np.inf if pre is None else float(pre[-1][1][0])
                best = max(best, hi)
                if hi < self.need and pre is not None:  # g may not trip (be online)
                    gate = self.mu[t][g] if self.mu is not None else uc.u[t][g]
                    gate.ub = 0.0
            off = poly.all_off()
            if self.mu is not None and off.feasible():  # nobody online: zero slots
                pre = self.bounds(off, None)
                if pre is not None:
                    best = max(best, float(pre[-1][1][0]))
            # (every-online-unit counts an hour no unit can trip securely as hopeless even
            # if all of its load could be shed, as the tight formulation does)
            if best < self.need:
                hopeless[t] = best
        return hopeless

    def _shadow(self, t: int, on: np.ndarray, poly, d) -> dict:
        """Shadow dispatch (and wind) in the hour's polytope for commitment ``on``, tied to
        the real one when ``d = 0``."""
        uc, m = self.uc, self.uc.model
        un = uc.system.units
        p = []
        for k in range(un.count):
            if not on[k]:
                p.append(0.0)
                continue
            v = m.add_var(lb=float(un.pmin_mw[k]), ub=float(un.pmax_mw[k]))
            big = float(un.pmax_mw[k])
            m.add_constr(v - uc.p[t][k] <= big * d)
            m.add_constr(uc.p[t][k] - v <= big * d)
            p.append(v)
        wind = m.add_var(lb=poly.wind_lo_mw, ub=poly.wind_hi_mw)
        shed = m.add_var(lb=0.0, ub=poly.shed_max_mw)
        m.add_constr(mip.xsum(v for v in p if not isinstance(v, float)) + wind + shed
                     == poly.load_mw)
        if self.layout.wind_col is not None:  # the network reads the injected wind
            big = max(poly.wind_hi_mw, 1.0)
            m.add_constr(wind - uc.wind_expr(t) <= big * d)
            m.add_constr(uc.wind_expr(t) - wind <= big * d)
        return {"p": p, "wind": wind}


def _key(u_t: np.ndarray) -> bytes:
    return np.rint(np.asarray(u_t)).astype(np.int8).tobytes()


# -- the forward-pass check ----------------------------------------------------------------

#: Near ties: the MILP secures every unit above ``top - tie_mw - TIE_EPS_MW`` (a superset of
#: what the validation trips, ``>= top - tie_mw``, whatever the solver's tolerance).
TIE_EPS_MW = 1e-4


def trips(sched: dict, criterion: str, tie_mw: float = 0.0) -> list[tuple[int, int]]:
    """Every (hour, unit) trip the criterion secures on a schedule: the eq. (3) largest unit
    per hour (an hour with nobody online: unit 0's zero slot, as ``features()`` evaluates
    it) and, with ``tie_mw`` > 0, every online unit within it of the largest; or every
    online unit."""
    u = np.rint(sched["commitment"]).astype(np.int8)
    rows, units = secured_trips(u, sched["dispatch_mw"], criterion,
                                tie_mw + TIE_EPS_MW if tie_mw > 0 else None)
    out = {(int(t), int(g)) for t, g in zip(rows, units)}
    if criterion == "largest-unit":  # the idle hours: features() reads unit 0's zero slot
        out |= {(int(t), 0) for t in np.flatnonzero(~u.any(axis=1))}
    return sorted(out)


def trip_outputs(net: TrainedModel, system, day, sched: dict, pairs) -> np.ndarray:
    """The forward pass of ``features()`` for each (hour, tripped unit) of ``pairs``."""
    if not pairs:
        return np.zeros(0)
    t = np.array([a for a, _ in pairs])
    g = np.array([b for _, b in pairs])
    u, p = sched["commitment"][t], sched["dispatch_mw"][t]
    ctx = row_inputs(net.feature_set, np.asarray(day.load_mw)[t],
                     np.asarray(sched["wind_used_mw"])[t])
    return net.forward(features(u, p, g, feature_set=net.feature_set,
                                pmax_mw=system.units.pmax_mw, **ctx))


def insecure(net, system, day, sched, criterion, tie_mw: float = 0.0) -> list[tuple[int, int]]:
    pairs = trips(sched, criterion, tie_mw)
    y = trip_outputs(net, system, day, sched, pairs)
    return [pq for pq, v in zip(pairs, y) if v < net.bound]


def near_tie_gates(uc: UCModel, mu: dict, tie_mw: float, hours=None) -> dict:
    """Binaries nu_tg = 1 when unit g is within ``tie_mw`` of hour t's largest output (the
    mu-selected one, ``top_t``), which its copies are then gated by instead of mu:
    ``P_g - (top - tie - eps) <= Pmax_g nu_g``, ``nu_g <= u_g``, ``top = P of the mu unit``.
    mu_g = 1 gives nu_g = 1, so the eq. (3) largest unit stays secured."""
    m, un = uc.model, uc.system.units
    pmax = np.asarray(un.pmax_mw, float)
    gates = {}
    for t in (range(uc.hours) if hours is None else hours):
        top = m.add_var(f"top_{t}", lb=0.0)
        m.add_constr(top <= mip.xsum(float(pmax[g]) * mu[t][g] for g in range(un.count)))
        nu = []
        for g in range(un.count):
            m.add_constr(top >= uc.p[t][g])
            m.add_constr(top <= uc.p[t][g] + float(pmax.max()) * (1 - mu[t][g]))
            v = m.add_var(f"nu_{t}_{g}", var_type=mip.BINARY, ub=uc.u[t][g].ub)
            m.add_constr(v <= uc.u[t][g])
            # (an offline unit is relaxed: its P is 0, and an hour may have nobody online)
            m.add_constr(uc.p[t][g] - top + (tie_mw + TIE_EPS_MW) * uc.u[t][g]
                         <= float(pmax[g]) * v)
            nu.append(v)
        gates[t] = nu
    return gates


# -- rounds --------------------------------------------------------------------------------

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


# -- the repair heuristic: a secure schedule near the master's --------------------------------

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


def _cheapest_off(system, u_t: np.ndarray, forced_t: np.ndarray) -> int | None:
    """The offline unit whose capacity costs least (no-load plus Pmin at its marginal cost,
    per MW of Pmax); None if none may start."""
    un = system.units
    cost = (un.cost_noload_per_h + un.cost_per_mwh * un.pmin_mw) / np.maximum(un.pmax_mw, 1e-9)
    free = np.flatnonzero((u_t < 0.5) & (forced_t >= 0))
    return None if not len(free) else int(free[np.argmin(cost[free])])


def _soft_polish(system, day, net, cfg, backend, u: np.ndarray, shed_cap_mw, limit_s: float,
                 lu_hours: frozenset = frozenset()):
    """The cheapest dispatch at commitment ``u`` with every online unit's trip secured up to
    a priced shortfall per hour (stricter than largest-unit, so good for both criteria, and
    without mu binaries: an LP for concave-dispatch networks); in ``lu_hours`` only the
    largest unit's trip (the eq. 3 mu tie rule).  Returns (schedule, fuel objective,
    shortfall [T]) or None."""
    ms = build_master(system, day, {**cfg, "criterion": "every-online-unit"}, backend,
                      shed_cap_mw)
    uc, m = ms.uc, ms.uc.model
    for var in uc.shed:  # security bought by shedding is not a repair
        if var is not None:
            var.ub = 0.0
    for t in lu_hours:
        em.mu_tie_rule(uc, ms.emb, t, ms.polys[t])
    gates = ms.emb.mu or None
    if gates and cfg.get("tie_mw", 0.0) > 0:
        gates = near_tie_gates(uc, gates, cfg["tie_mw"], hours=sorted(lu_hours))
    slack = {t: m.add_var(f"short_{t}", lb=0.0) for t in range(uc.hours)}
    table = CopyTable(uc, net, em.layout_of(net, system), ms.polys, gates, slack=slack)
    for t in range(uc.hours):
        for g in range(system.units.count):
            uc.u[t][g].lb = uc.u[t][g].ub = float(u[t, g])
            if u[t, g]:
                table.add(t, g, u[t])
    m.objective = m.objective + SLACK_PRICE_PER_HZ * mip.xsum(slack.values())
    res = backend.optimize(m, time_limit_s=max(0.3, limit_s), mip_gap=cfg["mip_gap"],
                           threads=cfg["threads"])
    if res["objective"] is None:
        return None
    short = np.array([slack[t].x or 0.0 for t in range(uc.hours)])
    return uc.schedule(), float(res["objective"] - SLACK_PRICE_PER_HZ * short.sum()), short


def repair(system, day, net, cfg, backend, sched: dict, shed_cap_mw, deadline: float,
           forced: np.ndarray, max_rounds: int = 12) -> tuple[dict, float] | None:
    """From ``sched``'s commitment: re-dispatch with every trip secured, and where an hour
    cannot be, start its cheapest offline unit (min up/down kept), until every hour is."""
    u = np.rint(sched["commitment"]).astype(np.int8)
    lu_hours: set = set()  # largest-unit hours that no unit can be added to
    for _ in range(max_rounds):
        left = deadline - time.perf_counter()
        if left < 0.5:
            return None
        u = fill_min_up_down(u, system, forced)
        out = _soft_polish(system, day, net, cfg, backend, u, shed_cap_mw, left,
                           frozenset(lu_hours))
        if out is None:
            return None
        polished, objective, _ = out
        # the study's criterion decides (the polish secured every online unit, if it could)
        bad = sorted({t for t, _ in insecure(net, system, day, polished, cfg["criterion"],
                                             cfg.get("tie_mw", 0.0))})
        if not bad:
            return polished, objective
        progress = False
        for t in bad:
            g = _cheapest_off(system, u[t], forced[t])
            if g is not None:
                u[t, g] = 1
                progress = True
            elif cfg["criterion"] == "largest-unit" and t not in lu_hours:
                lu_hours.add(t)  # all units on: secure only the largest unit's trip there
                progress = True
        if not progress:
            return None
    return None


def run(uc: UCModel, table: CopyTable, cfg: dict, optimize, deadline: float, secure,
        incumbent: tuple | None, start_values, repair_fn=None,
        repaired: set | None = None) -> dict[str, Any]:
    """The rounds of the module doc until an incumbent is within ``mip_gap`` of the
    master's bound, no trip is insecure, or ``deadline``.  ``optimize(model, limit_s)``
    solves the master; ``secure(sched)`` is the forward-pass check; ``repair_fn(sched)``
    (once per master commitment whose polish is not secure, ``repaired`` those done) a
    repaired schedule or None."""
    repaired = set() if repaired is None else repaired
    criterion = cfg["criterion"]
    lb, rounds, nodes, message = -np.inf, [], 0, ""
    status = "no_incumbent"
    source = "start" if incumbent is not None else None
    m = uc.model
    while True:
        left = deadline - time.perf_counter()
        if left < 0.5 and rounds:
            break
        if incumbent is not None:
            m.start = start_values(incumbent[0])
        res = optimize(m, max(left, 0.5))
        nodes += int(res["nodes"] or 0)
        message = res.get("message", "")
        entry, lb, stop = take_round(res, rounds, lb)
        entry["copies"] = len(table.copies)
        if stop is not None:
            status = "infeasible" if stop == "infeasible" else status
            break
        sched = uc.schedule()
        bad = insecure(table.net, uc.system, uc.day, sched, criterion, cfg.get("tie_mw", 0.0))
        entry["violations"] = len(bad)
        fresh = sum(table.add(t, g, sched["commitment"][t]) for t, g in bad)
        entry["fresh"] = fresh
        if not bad:  # the master's own schedule is secure: optimal for the master's gap
            cand = (sched, float(res["objective"]))
        else:
            left = deadline - time.perf_counter()
            cand = polish(uc, table, sched, lambda mm: optimize(mm, max(0.3, min(
                left, 0.25 * cfg["time_limit_s"])))) if left > 0.3 else None
            entry["polish"] = None if cand is None else cand[1]
            key = _key(sched["commitment"])
            if repair_fn is not None and (cand is None or not secure(cand[0])) and \
                    key not in repaired:
                repaired.add(key)
                rep = repair_fn(sched)
                entry["repair"] = None if rep is None else rep[1]
                if rep is not None and secure(rep[0]):
                    cand = rep
                    for t, g in trips(rep[0], "every-online-unit"):  # the master knows it
                        table.add(t, g, rep[0]["commitment"][t])
        if cand is not None and secure(cand[0]) and \
                (incumbent is None or cand[1] < incumbent[1] - 1e-9):
            incumbent, source = cand, f"round {len(rounds)}"
        if proven(incumbent, lb, cfg["mip_gap"]):
            status = "optimal"
            break
        if not bad and res["status"] != "optimal":
            break  # the time ran out inside a master: its bound is the best there is
        if bad and not fresh:  # every copy at this point is in: solver tolerance only
            entry["repeated"] = True
            break
    if incumbent is not None and status not in ("optimal", "infeasible"):
        status = "feasible"
    return {"status": status, "incumbent": incumbent, "best_bound": lb if lb > -np.inf
            else None, "rounds": rounds, "nodes": nodes, "message": message,
            "source": source}


def solve(system, day, net: TrainedModel, cfg: dict, backend, progress, t0: float,
          info: dict, start: dict | None, shed_cap_mw: float | None,
          base: dict | None = None):
    """One UC day by lazy branch-and-check (``solve.solve_uc`` dispatches here); ``base``:
    a case (a) schedule (the heuristic start's), repaired before the first master."""
    from fscuc.milp.solve import _fail, solution
    from fscuc.milp.start import predicted

    deadline = t0 + cfg["time_limit_s"]
    ms = build_master(system, day, cfg, backend, shed_cap_mw)
    tb = time.perf_counter()
    criterion = cfg["criterion"]
    uc, polys, mu = ms.uc, ms.polys, ms.mu
    gates = mu
    if mu is not None and cfg.get("tie_mw", 0.0) > 0:  # near ties are credible largest units
        gates = near_tie_gates(uc, mu, cfg["tie_mw"])
    table = CopyTable(uc, net, em.layout_of(net, system), polys, gates)
    pmax = system.units.pmax_mw
    hopeless = table.never_secure()
    if hopeless:  # proven before any solve
        from fscuc.milp.solve import no_secure_message
        return _fail("infeasible", no_secure_message(hopeless, net.bound),
                     time.perf_counter() - t0, info=info)

    def secure(sched) -> bool:
        return not insecure(net, system, day, sched, criterion, cfg.get("tie_mw", 0.0))

    def start_values(sched):
        values = uc.start_values(sched["commitment"], sched["dispatch_mw"],
                                 sched["wind_used_mw"], sched["shed_mw"])
        if mu is not None:
            top = largest_unit(sched["commitment"], sched["dispatch_mw"])
            for t in range(uc.hours):
                on = sched["commitment"][t].any()
                values += [(mu[t][g], float(on and g == top[t]))
                           for g in range(system.units.count)]
        return values

    def optimize(model, limit_s):
        return backend.optimize(model, time_limit_s=limit_s, mip_gap=cfg["mip_gap"],
                                threads=cfg["threads"], progress=progress)

    incumbent = None
    if start is not None and secure(start):
        # an incumbent only: copies at its commitment (all units on, mostly) slowed the first
        # master 2.8x on the quick study and were never where the optimum was
        incumbent = (start, float(info.get("start_objective") or np.inf))
    info["build_s"] = ms.build_s + time.perf_counter() - tb
    info["solver_offset_s"] = time.perf_counter() - t0
    def repair_fn(sched):
        # 75 % of what is left: at short limits the repair is where the incumbent comes from
        # (40 % was 0.1 s short for a [32] net at 20 s on the quick day); the rounds get the rest
        cap = time.perf_counter() + 0.75 * max(0.0, deadline - time.perf_counter())
        return repair(system, day, net, cfg, backend, sched, shed_cap_mw, cap, uc.forced)

    repaired: set = set()
    if base is not None:  # the repair first: the first master (case a again) takes longer
        repaired.add(_key(base["commitment"]))
        rep = repair_fn(base)
        info["base_repair"] = None if rep is None else rep[1]
        if rep is not None and secure(rep[0]) and (incumbent is None
                                                   or rep[1] < incumbent[1] - 1e-9):
            incumbent = rep
            info["incumbent_from_base_repair"] = True
    out = run(uc, table, cfg, optimize, deadline, secure, incumbent, start_values, repair_fn,
              repaired)
    info.update({"lazy_rounds": out["rounds"], "lazy_copies": len(table.copies),
                 "lazy_binaries": table.binaries, "incumbent_from": out["source"],
                 "solution_from_start": out["source"] == "start",
                 "solver_s": sum(r["solve_s"] for r in out["rounds"]),
                 "solver_message": out["message"]})
    m = uc.model
    sizes = {"n_vars": m.num_cols, "n_binaries": m.num_int, "n_constraints": m.num_rows}
    common = dict(neurons_total=table.neurons, neurons_folded=table.folded)
    if out["incumbent"] is None:
        status = {"no_incumbent": "time_limit_no_incumbent"}.get(out["status"], out["status"])
        sol = _fail(status, out["message"] or f"lazy branch-and-check ended {status}",
                    time.perf_counter() - t0, info=info, **common, **sizes)
        sol.best_bound, sol.nodes = out["best_bound"], out["nodes"]
        return sol
    sched, objective = out["incumbent"]
    first = info.get("start_found_s") if out["source"] == "start" else None
    sol = solution(out["status"], sched, objective, out["best_bound"], t0, first,
                   out["nodes"], out["message"], root_lp=None, info=info, **common, **sizes)
    sol.predicted_nadir = predicted(net, criterion, day, sched, pmax)
    pn = np.nan_to_num(sol.predicted_nadir, nan=np.inf)
    # Accepted by the forward pass itself: the stored error is how far any secured trip's
    # prediction falls short of the bound (0); the copies are exact where they bind.
    sol.exactness_err = float(max(0.0, net.bound - pn.min()))
    sol.info["insecure_hours"] = int(((pn.min(axis=1) if pn.ndim == 2 else pn)
                                      < net.bound).sum())
    return sol

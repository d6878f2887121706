"""What frequency security costs at least on a study's day, by the simulator itself.

The yardstick for every predictor design: a case's cost above the no-constraint case is only
"conservative" by the part that exceeds what security must cost.  Computed in two steps:

1. **Each hour alone** (no min up/down, ramps or initial state): commitments are taken in
   order of a merit-order lower bound of their hour cost (every commitment that can serve the
   hour unshed); each is dispatched at its cheapest by the hour's LP (the UC's rows of that
   hour: balance, limits, DC lines, reserve) and, when the simulator finds a secured trip
   below the target there, searched for its cheapest secure dispatch by the closed loop's
   SLP on the simulated nadir (:mod:`fscuc.redispatch`, the same trips as the validation:
   the criterion's, near ties included).  Every commitment whose hour cost could be within
   ``slack`` of the hour's cheapest secure one is searched.
2. **The day** (eq. 1's UC, every inter-temporal row, no frequency constraint): each hour's
   commitment must be one found secure, at an hour cost of at least its cheapest secure
   dispatch's, or any other at a cost of at least the hour's cheapest secure one plus the
   hour's slack (its dispatch is free).  Every secure day is feasible there, so the MILP's
   bound is a lower bound of the cheapest secure day — as far as step 1 found each
   commitment's cheapest secure dispatch (a search, not a proof).  An hour whose "any other"
   option the optimum takes has its slack doubled and its search extended, until none does:
   the bound then no longer depends on the slack.
"""
from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import mip
import numpy as np

from fscuc.types import Day, Labels, OperatingPoints, System

Simulate = Callable[[OperatingPoints], Labels]

#: First slack ($ per hour above the hour's cheapest secure cost) and its cap.
SLACK0, MAX_SLACK = 1000.0, 64000.0
#: Commitments enumerated per hour at most (2^units): beyond this the search is not run.
MAX_UNITS = 14


@dataclass(frozen=True)
class Candidate:
    """A secure point of one hour: commitment, dispatch, wind per farm, and its cost."""

    commitment: tuple[int, ...]
    dispatch_mw: tuple[float, ...]
    wind_mw: tuple[float, ...]
    cost: float  # the hour's $: energy, no-load, curtailment
    nadir_hz: float  # the worst secured trip, by the searching simulator


@dataclass
class HourSearch:
    """What the search of one hour found so far."""

    hour: int
    cheapest: float  # the hour's cheapest cost over every commitment (no frequency limit)
    slack: float  # every commitment with a possible cost below best + slack was searched
    candidates: list[Candidate] = field(default_factory=list)
    searched: int = 0  # commitments searched by simulation
    insecure: int = 0  # of those, no secure dispatch found
    seconds: float = 0.0
    _order: list = field(default_factory=list, repr=False)  # (merit bound, commitment)
    _next: int = 0  # the first of _order not yet looked at
    _lp: dict = field(default_factory=dict, repr=False)  # commitment -> LP cost or None
    _searched: set = field(default_factory=set, repr=False)  # commitments simulated

    @property
    def best(self) -> float:
        return min((c.cost for c in self.candidates), default=float("inf"))


@dataclass(frozen=True)
class DayBound:
    status: str  # the day MILP's
    bound: float | None  # the lower bound of the cheapest secure day ($)
    objective: float | None  # the relaxation's incumbent
    commitment: np.ndarray | None  # [T, G] of that incumbent
    other_hours: tuple[int, ...]  # hours whose incumbent took "any other commitment"


@dataclass(frozen=True)
class SecurityCost:
    baseline: float | None  # the day's UC without a frequency constraint ($)
    day: DayBound
    hours: list[HourSearch]
    rounds: int
    seconds: float

    @property
    def extra_frac(self) -> float | None:
        """The bound over the no-constraint day's cost: what security costs at least, as a
        share of that day (the baseline's incumbent: exact when it is optimal)."""
        if self.day.bound is None or not self.baseline:
            return None
        return self.day.bound / self.baseline - 1.0


def _merit_bounds(system: System, day: Day, t: int, wind: float, curtail_cost: float) -> list:
    """``(lower bound of the hour's cost, commitment)`` for every commitment that can serve
    hour ``t`` unshed (``wind``: the hour's available MW), cheapest first: no-load plus
    minimum outputs plus the rest of the net load in merit order (lines, reserve and ramps only raise it; curtailing wind costs
    at least nothing)."""
    un = system.units
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    c, nl = np.asarray(un.cost_per_mwh, float), np.asarray(un.cost_noload_per_h, float)
    load = float(np.asarray(day.load_mw, float)[t])
    order = np.argsort(c, kind="stable")
    out = []
    for bits in itertools.product((0, 1), repeat=un.count):
        u = np.array(bits, dtype=float)
        if not u.any() or pmin @ u > load + 1e-9 or pmax @ u < load - wind - 1e-9:
            continue
        need = max(load - wind, pmin @ u) - pmin @ u
        cost = nl @ u + c @ (pmin * u) + max(curtail_cost, 0.0) * max(pmin @ u - (load - wind), 0)
        for g in order:
            if u[g] and need > 0:
                d = min(need, pmax[g] - pmin[g])
                cost += c[g] * d
                need -= d
        out.append((float(cost), bits))
    out.sort()
    return out


def _hour_cost(system: System, settings, avail: np.ndarray, u, p, w) -> float:
    un = system.units
    return float(np.asarray(un.cost_per_mwh, float) @ p
                 + np.asarray(un.cost_noload_per_h, float) @ np.asarray(u, float)
                 + settings.curtail_cost_per_mwh * float(np.sum(avail) - np.sum(w)))


def search_hour(system: System, day: Day, t: int, *, simulate: Simulate, target_hz: float,
                criterion: str, tie_mw: float, settings, backend, slack: float,
                prior: HourSearch | None = None, largest_starts: bool = True) -> HourSearch:
    """Search hour ``t`` (see the module docstring) until every commitment whose merit
    bound is below the hour's cheapest secure cost plus ``slack`` is searched; ``prior``:
    a search of the same hour to extend.  ``largest_starts`` (largest-unit): besides the
    cheapest dispatch, the SLP also starts from the cheapest dispatch with each other online
    unit the largest — the tripped unit stays the one it starts with."""
    from fscuc.redispatch import standalone_search

    t0 = time.perf_counter()
    cfg = settings.replace(min_up_down=False, ramps=False, initial_state=False, pinned=[],
                           backoff_hz=[], bound_floor=None)
    search = standalone_search(system, day, t, simulate=simulate, criterion=criterion,
                               tie_mw=tie_mw, settings=cfg, backend=backend)
    avail = search.w0  # the hour's wind per farm, within each farm's capacity
    hs = prior or HourSearch(t, float("inf"), slack, _order=_merit_bounds(
        system, day, t, float(avail.sum()), cfg.curtail_cost_per_mwh))
    hs.slack = slack

    def simulate_one(bits, p, w):
        hs._searched.add(bits)
        hs.searched += 1
        found = _secure_point(search, system, cfg, avail, np.array(bits, dtype=np.int8), p,
                              w, target_hz, criterion, largest_starts)
        if found is None:
            hs.insecure += 1
        else:
            hs.candidates.append(found)

    # a larger slack than before: the commitments whose hour LP was solved but whose cost
    # was then past the reach are searched now if they are within it
    for bits in sorted((b for b, c in hs._lp.items() if c is not None and
                        b not in hs._searched), key=lambda b: hs._lp[b]):
        if hs._lp[bits] < hs.best + slack:
            simulate_one(bits, *search.cheapest(np.array(bits, dtype=np.int8)))
    while hs._next < len(hs._order):
        bound, bits = hs._order[hs._next]
        if bound >= hs.best + slack:
            break
        hs._next += 1
        got = search.cheapest(np.array(bits, dtype=np.int8))
        if got is None:
            hs._lp[bits] = None
            continue
        p, w = got
        cost = _hour_cost(system, cfg, avail, np.array(bits, dtype=np.int8), p, w)
        hs._lp[bits] = cost
        hs.cheapest = min(hs.cheapest, cost)
        if cost < hs.best + slack:
            simulate_one(bits, p, w)
    # the rest of _order has merit bounds, so LP costs, at or past best + slack; of the ones
    # looked at, those left unsearched cost at least that too (best only falls)
    hs.seconds += time.perf_counter() - t0
    return hs


def _secure_point(search, system, cfg, avail, u, p, w, target_hz, criterion,
                  largest_starts) -> Candidate | None:
    """The cheapest secure point found at commitment ``u``: the SLP from the cheapest
    dispatch ``(p, w)``; for the largest-unit criterion also from the cheapest dispatch with
    each other unit the largest (the SLP keeps the tripped unit it starts with) and from the
    cap point (:func:`_cap_point`: several units may share the top output, which the SLP's
    order rows never reach)."""
    from fscuc.redispatch import ORDER_GAP_MW

    starts = [(p, w)]
    on = [int(g) for g in np.flatnonzero(u)]
    if largest_starts and criterion == "largest-unit" and len(on) > 1:
        lp = search.lp(u)
        top = int(on[int(np.argmax(p[on]))])
        for j in on:
            if j == top:
                continue
            order = [(k, j, search.tie_mw + ORDER_GAP_MW) for k in on if k != j]
            got = lp.solve(np.zeros(len(u)), float(w.sum()), 1e6, [], order)
            if got is not None:
                starts.append(got)
    best = None
    for p0, w0 in starts:
        if best is not None and _hour_cost(system, cfg, avail, u, p0, w0) >= best.cost:
            continue  # the search only raises the cost from its start
        best = _better(best, _slp(search, system, cfg, avail, u, p0, w0, target_hz))
    if criterion == "largest-unit":
        capped = _cap_point(search, u, w, target_hz)
        if capped is not None:
            best = _better(best, _slp(search, system, cfg, avail, u, *capped, target_hz))
    return best


def _slp(search, system, cfg, avail, u, p0, w0, target_hz) -> Candidate | None:
    """The SLP from ``(p0, w0)``; a secure start still takes one step (it may get cheaper)."""
    def point(p1, w1, nadir):
        return Candidate(tuple(int(x) for x in u), tuple(float(x) for x in p1),
                         tuple(float(x) for x in w1), _hour_cost(system, cfg, avail, u, p1, w1),
                         float(nadir))

    n0 = search.worst_at(u, p0, w0)
    status, nadir, p1, w1, _ = search.run(u, p0, w0, n0, target_hz)
    found = None
    if status == "secure":
        found = point(p1, w1, nadir)
        if n0 < target_hz:
            # the SLP stops LIN_MARGIN_HZ inside: once more nearly on the linearisation
            # (kept if the simulator agrees), then along the segment back to the start
            again, n2, p2, w2, _ = search.run(u, p1, w1, nadir, target_hz,
                                              margin_hz=POLISH_MARGIN_HZ)
            if again == "secure":
                found = _better(found, point(p2, w2, n2))
            best = (np.asarray(found.dispatch_mw), np.asarray(found.wind_mw), found.nadir_hz)
            found = _better(found, point(*_toward(search, u, best, (p0, w0), target_hz)))
    # a step from a secure start can cost more (the nadir is not smooth where units tie)
    return _better(point(p0, w0, n0) if n0 >= target_hz else None, found)


#: The second SLP's margin (Hz): above the LPs' tolerances, so a linear nadir's boundary
#: point is reached (the first SLP's LIN_MARGIN_HZ is the linearisation's error).
POLISH_MARGIN_HZ = 1e-5
#: Bisection steps of :func:`_toward` (the segment's 1/256th).
TOWARD_STEPS = 8


def _toward(search, u, secure, start, target_hz):
    """The secure point farthest along the segment from ``secure`` to the (cheaper,
    insecure) ``start``: both are dispatches of the hour's LP, so every point between is one
    too, and the cost falls linearly toward ``start``.  Bisection on the simulated nadir."""
    (p1, w1, n1), (p0, w0) = secure, start
    lo, hi = 0.0, 1.0
    for _ in range(TOWARD_STEPS):
        mid = 0.5 * (lo + hi)
        p, w = p1 + mid * (p0 - p1), w1 + mid * (w0 - w1)
        nad = search.worst_at(u, p, w)
        if nad >= target_hz:
            lo, n1 = mid, nad
        else:
            hi = mid
    return p1 + lo * (p0 - p1), w1 + lo * (w0 - w1), n1


def _better(a: Candidate | None, b: Candidate | None) -> Candidate | None:
    if a is None:
        return b
    return a if b is None or a.cost <= b.cost else b


#: The cap point's bisection stops when its interval is this narrow (MW).
CAP_TOL_MW = 0.25


def _cap_point(search, u, w, target_hz):
    """Largest-unit: the cheapest dispatch with every output at most a cap, for the largest
    cap the simulator finds secure (bisection; the larger the cap, the cheaper).  The trips
    are then every unit at the cap (near ties): the point two units sharing the top need."""
    on = np.flatnonzero(u)
    lp = search.lp(u)
    big = 1e6

    def at(cap):
        got = lp.solve(np.full(len(u), cap - big), float(w.sum()), big, [], [])
        return got, (got is not None and search.worst_at(u, got[0], got[1]) >= target_hz)

    lo, hi = float(search.pmin[on].max()), float(search.pmax[on].max())
    got, ok = at(hi)
    if ok or got is None:
        return None  # the uncapped cheapest dispatch is secure: the plain start has it
    got, ok = at(lo)
    if got is None:  # the smallest cap that serves the hour (larger caps always do)
        top = hi
        while top - lo > CAP_TOL_MW:
            mid = 0.5 * (lo + top)
            if lp.solve(np.full(len(u), mid - big), float(w.sum()), big, [], []) is None:
                lo = mid
            else:
                top = mid
        lo = top
        got, ok = at(lo)
    if not ok:
        return None
    best = got
    while hi - lo > CAP_TOL_MW:
        mid = 0.5 * (lo + hi)
        got, ok = at(mid)
        if ok:
            lo, best = mid, got
        else:
            hi = mid
    return best


def day_bound(system: System, day: Day, settings, backend, hours: Sequence[HourSearch],
              limit_s: float, threads: int = 2) -> DayBound:
    """Step 2 of the module docstring: the UC in which each hour's commitment is one found
    secure (cost at least its candidate's) or any other (cost at least best + slack)."""
    from fscuc.milp.uc import build_uc

    cfg = settings.replace(pinned=[], backoff_hz=[], bound_floor=None, shedding=False)
    m = backend.new_model("fscuc-security-cost")
    uc = build_uc(m, system, day, cfg)
    un = system.units
    c, nl = np.asarray(un.cost_per_mwh, float), np.asarray(un.cost_noload_per_h, float)
    avail = uc.info["wind_avail_mw"]
    others = {}
    for hs in hours:
        t = hs.hour
        byu: dict = {}
        for cand in hs.candidates:
            if cand.commitment not in byu or cand.cost < byu[cand.commitment].cost:
                byu[cand.commitment] = cand
        cands = list(byu.values())
        y = [m.add_var(f"pick_{t}_{k}", var_type=mip.BINARY) for k in range(len(cands))]
        other = m.add_var(f"other_{t}", var_type=mip.BINARY)
        others[t] = other
        m.add_constr(mip.xsum(y) + other == 1)
        for g in range(un.count):
            gap = uc.u[t][g] - mip.xsum(cand.commitment[g] * y[k] for k, cand in enumerate(cands))
            m.add_constr(gap <= other)
            m.add_constr(gap >= -other)
        hour_cost = (mip.xsum(float(c[g]) * uc.p[t][g] + float(nl[g]) * uc.u[t][g]
                              for g in range(un.count))
                     + cfg.curtail_cost_per_mwh * (float(avail[t].sum()) - uc.wind_expr(t)))
        floor = hs.best + hs.slack if cands else hs.cheapest
        m.add_constr(hour_cost >= mip.xsum(cand.cost * y[k] for k, cand in enumerate(cands))
                     + floor * other)
    res = backend.optimize(m, time_limit_s=limit_s, mip_gap=1e-6, threads=threads)
    if res["objective"] is None:
        return DayBound(res["status"], res["best_bound"], None, None, ())
    sched = uc.schedule()
    picked = tuple(t for t, v in sorted(others.items()) if v.x > 0.5)
    return DayBound(res["status"], res["best_bound"], res["objective"], sched["commitment"],
                    picked)


def security_cost(system: System, day: Day, *, simulate: Simulate, target_hz: float,
                  criterion: str, tie_mw: float, settings, backend,
                  slack: float = SLACK0, max_slack: float = MAX_SLACK, limit_s: float = 120.0,
                  largest_starts: bool = True,
                  progress: Callable[[str], None] = lambda msg: None) -> SecurityCost:
    """Both steps, the slack of an hour doubled while the day's optimum takes its "any
    other commitment" option (and below ``max_slack``); plus the plain UC for reference."""
    from fscuc.errors import FscucError
    from fscuc.milp.uc import build_uc

    if system.units.count > MAX_UNITS:
        raise FscucError(f"security cost: the hour search enumerates commitments, "
                         f"2^{system.units.count} for this system (at most {MAX_UNITS} units "
                         f"so far)")
    t0 = time.perf_counter()
    kw = dict(simulate=simulate, target_hz=target_hz, criterion=criterion, tie_mw=tie_mw,
              settings=settings, backend=backend, largest_starts=largest_starts)
    found = {}
    for t in range(day.hours):
        found[t] = search_hour(system, day, t, slack=slack, **kw)
        progress(f"hour {t}: {len(found[t].candidates)} secure commitments "
                 f"({found[t].searched} searched, {found[t].seconds:.1f} s)")
    m = backend.new_model("fscuc-security-cost-baseline")
    build_uc(m, system, day, settings.replace(pinned=[], backoff_hz=[], bound_floor=None))
    base = backend.optimize(m, time_limit_s=limit_s, mip_gap=1e-6, threads=settings.threads)
    rounds = 0
    while True:
        rounds += 1
        bound = day_bound(system, day, settings, backend, list(found.values()), limit_s,
                          settings.threads)
        grow = [t for t in bound.other_hours if found[t].slack < max_slack]
        if not grow:
            break
        for t in grow:
            found[t] = search_hour(system, day, t, slack=2 * found[t].slack, prior=found[t], **kw)
            progress(f"hour {t}: slack {found[t].slack:,.0f} $/h, "
                     f"{len(found[t].candidates)} secure commitments")
    return SecurityCost(base["objective"], bound, list(found.values()), rounds,
                        time.perf_counter() - t0)

"""A heuristic MIP start, so the solver always has an incumbent to improve.

Cheap first, never the whole budget:

0. Every unit that may run is online, outputs capped where the network says so: LPs only
   (all binaries fixed), a few tenths of a second, and almost always secure — an incumbent.
1. Solve the UC without the frequency constraint (case a) to a 1 % gap with at most half
   of the start budget.
2. Repair rounds (units online stay online, so each round only adds units and is a small
   MILP): for every predicted-insecure hour, cap the tripped unit's output at the
   largest value the network predicts secure *for that hour's commitment* (a 1-D scan of the
   forward pass; the whole hour for largest-unit, since capping the largest promotes the
   next one), and where even Pmin is insecure ask for one more online unit; re-solve.
   Stops when the budget runs out or a round fails; the cheapest secure schedule wins.

Returns the cheapest schedule that is predicted secure in every hour (float64 forward pass
of :func:`fscuc.system.features.features`), or None.  The MILP is the judge of optimality.
"""
from __future__ import annotations

import time
from typing import Any

import mip
import numpy as np

from fscuc.milp.backoff import hour_bounds
from fscuc.milp.deadline import SHARES
from fscuc.milp.settings import UCSettings
from fscuc.milp.uc import build_uc
from fscuc.system.features import features, row_inputs
from fscuc.types import Day, System, TrainedModel

#: Caps aim this far above the bound, so the repaired dispatch is not secure by a hair only.
CAP_MARGIN_HZ = 1e-3


def predicted(net: TrainedModel, criterion: str, day: Day, sched: dict[str, np.ndarray],
              pmax_mw: np.ndarray | None = None) -> np.ndarray:
    """Predicted network output per hour [T] (largest-unit) or per hour and unit [T, G]
    (every-online-unit; NaN where the unit is offline).  ``pmax_mw``: the units' Pmax, which
    the ``headroom`` features need."""
    u, p = sched["commitment"], sched["dispatch_mw"]
    T, G = u.shape
    ctx = row_inputs(net.feature_set, day.load_mw, sched["wind_used_mw"])
    if criterion == "largest-unit":
        return net.forward(features(u, p, feature_set=net.feature_set, pmax_mw=pmax_mw, **ctx))
    out = np.full((T, G), np.nan)
    for g in range(G):
        y = net.forward(features(u, p, np.full(T, g), feature_set=net.feature_set,
                                 pmax_mw=pmax_mw, **ctx))
        out[:, g] = np.where(u[:, g] > 0, y, np.nan)
    return out


def insecure_hours(net: TrainedModel, criterion: str, day: Day, sched: dict,
                   pmax_mw: np.ndarray | None = None, bound_t=None) -> np.ndarray:
    """[T] bool: the hours whose predicted nadir is below the hour's bound (``bound_t``, [T];
    None: ``net.bound``)."""
    y = predicted(net, criterion, day, sched, pmax_mw)
    bound = net.bound if bound_t is None else np.asarray(bound_t)
    if y.ndim == 1:
        return y < bound
    return np.nan_to_num(y, nan=np.inf).min(axis=1) < bound


def secure_cap(net: TrainedModel, day: Day, sched: dict, t: int, g: int, lo: float,
               hi: float, n: int = 48, pmax_mw: np.ndarray | None = None,
               bound: float | None = None) -> float | None:
    """Largest output of unit g in [lo, hi] (a grid of n points) at which tripping g is
    predicted secure (at ``bound``, default ``net.bound``) with hour t's commitment; None if
    no grid point is."""
    u, p = sched["commitment"][t], sched["dispatch_mw"][t]
    grid = np.linspace(lo, max(lo, hi), n)
    uu = np.repeat(u[None, :], n, axis=0)
    pp = np.repeat(p[None, :], n, axis=0)
    pp[:, g] = grid
    ctx = row_inputs(net.feature_set, np.full(n, float(day.load_mw[t])),
                     np.repeat(sched["wind_used_mw"][t:t + 1], n, axis=0))
    y = net.forward(features(uu, pp, np.full(n, g), feature_set=net.feature_set,
                             pmax_mw=pmax_mw, **ctx))
    ok = np.flatnonzero(y >= (net.bound if bound is None else bound) + CAP_MARGIN_HZ)
    return None if not len(ok) else float(grid[ok[-1]])


def heuristic_start(system: System, day: Day, net: TrainedModel, settings,
                    backend: Any, budget_s: float, max_rounds: int = 10) -> dict[str, Any]:
    """Return ``{"schedule": dict | None, "base": dict | None, "objective", "wall_s",
    "rounds", "log"}``; ``base`` is the case (a) schedule (no frequency constraint).
    ``settings``: the ``[uc]`` table (a dict or :class:`~fscuc.milp.settings.UCSettings`)."""
    t0 = time.perf_counter()
    settings = UCSettings.of(settings)
    criterion = settings.criterion
    un = system.units
    T, G = day.hours, un.count
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    out: dict[str, Any] = {"schedule": None, "base": None, "objective": None, "rounds": 0,
                           "log": []}
    bound_t = hour_bounds(net, settings, system, day)
    caps = np.tile(pmax, (T, 1))  # per hour and unit, only ever lowered
    n_on = np.zeros(T, dtype=int)

    def left() -> float:
        return budget_s - (time.perf_counter() - t0)

    def repair(sched: dict, bad: np.ndarray) -> bool:
        return _repair_caps(net, criterion, day, sched, bad, caps, n_on, bound_t, pmin, pmax)

    def accept(sched: dict, obj: float, tag: str) -> bool:
        bad = insecure_hours(net, criterion, day, sched, pmax, bound_t)
        out["log"].append(f"{tag}: objective {obj:.6g}, {int(bad.sum())} insecure hours")
        if not bad.any() and (out["objective"] is None or obj < out["objective"]):
            if out["schedule"] is None:
                out["first_s"] = time.perf_counter() - t0
            out["schedule"], out["objective"] = sched, obj
        return not bad.any()

    # 0. A guaranteed incumbent first: everything that may run online, caps only (LPs).
    _all_online(system, day, net, settings, backend, caps, out, repair, accept, left)
    caps[:] = np.tile(pmax, (T, 1))
    n_on[:] = 0
    # 1-2. Case (a), then repair rounds on the full UC MILP.
    m = backend.new_model("fscuc-start")
    uc = build_uc(m, system, day, settings)
    added = {"caps": np.tile(pmax, (T, 1)), "n_on": np.zeros(T, dtype=int)}
    for rnd in range(max_rounds + 1):
        budget = min(SHARES["start_case_a"] * budget_s, left()) if rnd == 0 \
            else SHARES["start_round"] * left()
        if left() < 0.5 or budget < 0.3:
            break
        _tighten(m, uc, caps, n_on, added)
        res = backend.optimize(m, time_limit_s=max(0.3, budget), mip_gap=1e-2,
                               threads=settings.threads)
        out["rounds"] = rnd
        if res["objective"] is None:
            out["log"].append(f"round {rnd}: {res['status']}")
            break
        sched = uc.schedule()
        if sched["shed_mw"].sum() > 1e-6 and rnd == 0:
            out["log"].append(f"round 0: objective {res['objective']:.6g} sheds load")
            break  # a poor incumbent; the fallback does better
        if rnd == 0:
            out["base"] = sched
            if res["best_bound"] is not None:  # case (a) relaxes every constrained UC
                out["base_bound"] = float(res["best_bound"])
        if accept(sched, res["objective"], f"round {rnd}"):
            break
        if not repair(sched, insecure_hours(net, criterion, day, sched, pmax, bound_t)):
            break
        # Keep what is online (the next round only adds units): a much smaller MILP.
        for t in range(T):
            for g in range(G):
                if sched["commitment"][t, g]:
                    uc.u[t][g].lb = 1.0
    out["wall_s"] = time.perf_counter() - t0
    return out


def _repair_caps(net, criterion: str, day: Day, sched: dict, bad: np.ndarray, caps: np.ndarray,
                 n_on: np.ndarray, bound_t: np.ndarray, pmin: np.ndarray, pmax: np.ndarray
                 ) -> bool:
    """The heuristic start's repair: lower ``caps`` / raise ``n_on`` (both in place) for the
    insecure hours ``bad`` of ``sched``; False if nothing changes."""
    G = len(pmin)
    u, p = sched["commitment"], sched["dispatch_mw"]
    y = predicted(net, criterion, day, sched, pmax)
    changed = False
    for t in np.flatnonzero(bad):
        if criterion == "largest-unit":
            trips = [int(np.argmax(np.where(u[t] > 0, p[t], -np.inf)))]
        else:
            trips = [g for g in range(G) if u[t, g] and y[t, g] < bound_t[t]]
        more = capped = False
        for g in trips:
            cap = secure_cap(net, day, sched, t, g, pmin[g], float(p[t, g]),
                             pmax_mw=pmax, bound=float(bound_t[t]))
            if cap is None:  # no output helps with this commitment: add a unit
                more = True
                continue
            if criterion == "largest-unit":  # capping the largest promotes the next one
                new = np.minimum(caps[t], np.maximum(cap, pmin))
            else:
                new = caps[t].copy()
                new[g] = min(new[g], max(cap, pmin[g]))
            capped |= bool(np.any(new < caps[t] - 1e-6))
            caps[t] = new
        changed |= capped
        # caps that no longer change (the largest output at its cap is still called
        # insecure, a tie say) stall the rounds, and the start fell back to every unit
        # online (wecc179-wind largest-unit [32]: 18.1 M after a 15.78 M round with two
        # insecure hours left): one more unit instead
        if more or not capped:
            want = min(int(u[t].sum()) + 1, G)
            if want > n_on[t]:
                n_on[t] = want
                changed = True
    return changed


def _all_online(system, day, net, settings, backend, caps, out, repair, accept, left):
    m = backend.new_model("fscuc-start-all-on")
    uc = build_uc(m, system, day, settings)
    T, G = day.hours, system.units.count
    pmax = np.asarray(system.units.pmax_mw, float)
    for t in range(T):
        for g in range(G):
            if uc.forced[t, g] >= 0:
                uc.u[t][g].lb = 1.0
    added = {"caps": np.tile(pmax, (T, 1)), "n_on": np.zeros(T, dtype=int)}
    for rnd in range(8):
        _tighten(m, uc, caps, np.zeros(T, dtype=int), added)
        res = backend.optimize(m, time_limit_s=max(1.0, left()), mip_gap=1e-2,
                               threads=settings.threads)
        if res["objective"] is None:
            out["log"].append(f"all-online {rnd}: {res['status']}")
            return
        sched = uc.schedule()
        if accept(sched, res["objective"], f"all-online {rnd}"):
            return
        bad = _bad(net, settings, system, day, sched, pmax)
        if not repair(sched, np.ones(T, dtype=bool) & bad):
            return


def _tighten(m, uc, caps, n_on, added) -> None:
    """Add rows for caps that fell and counts that rose since the last round.  Rows are never
    removed (that is fragile in python-mip's CBC interface); the old ones are implied."""
    T, G = caps.shape
    for t in range(T):
        for g in range(G):
            if caps[t, g] < added["caps"][t, g] - 1e-6:
                m.add_constr(uc.p[t][g] <= float(caps[t, g]))
                added["caps"][t, g] = caps[t, g]
        if n_on[t] > added["n_on"][t]:
            m.add_constr(mip.xsum(uc.u[t]) >= int(n_on[t]))
            added["n_on"][t] = n_on[t]


def _bad(net, settings, system, day, sched, pmax_mw):
    return insecure_hours(net, settings.criterion, day, sched, pmax_mw,
                          hour_bounds(net, settings, system, day))


def repair_schedule(system: System, day: Day, net: TrainedModel, settings, backend: Any,
                    sched: dict, budget_s: float, max_rounds: int = 4):
    """The start's repair rounds from another schedule (a master's whose polish failed):
    every unit online in ``sched`` stays online, each predicted-insecure trip's output is
    capped where the network says secure at that hour's commitment, one more unit where no
    output is; re-solve the UC, until the forward pass finds every hour secure.  Returns
    (schedule, objective) or None (budget out, a round changed nothing, or no solution)."""
    t0 = time.perf_counter()
    settings = UCSettings.of(settings)
    un = system.units
    T = day.hours
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    bound_t = hour_bounds(net, settings, system, day)
    m = backend.new_model("fscuc-repair")
    uc = build_uc(m, system, day, settings)
    caps, n_on = np.tile(pmax, (T, 1)), np.zeros(T, dtype=int)
    added = {"caps": caps.copy(), "n_on": n_on.copy()}
    for _ in range(max_rounds):
        bad = insecure_hours(net, settings.criterion, day, sched, pmax, bound_t)
        if not bad.any() and "objective" in sched:
            return sched, sched["objective"]
        left = budget_s - (time.perf_counter() - t0)
        if left < 0.5 or not _repair_caps(net, settings.criterion, day, sched, bad, caps,
                                          n_on, bound_t, pmin, pmax):
            return None
        for t, g in zip(*np.nonzero(sched["commitment"] > 0)):
            uc.u[t][g].lb = 1.0
        _tighten(m, uc, caps, n_on, added)
        res = backend.optimize(m, time_limit_s=left, mip_gap=1e-3, threads=settings.threads)
        if res["objective"] is None:
            return None
        sched = dict(uc.schedule(), objective=float(res["objective"]))
    bad = insecure_hours(net, settings.criterion, day, sched, pmax, bound_t)
    return None if bad.any() else (sched, sched["objective"])

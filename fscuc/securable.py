"""Can an hour be secured at all?  The physics before any predictor.

For one hour of a day: every unit online, the UC's own network (DC line limits) and no load
shedding, but none of the inter-temporal constraints (min up/down, ramps, initial state) — a
relaxation, so an hour that is insecure here is insecure in every schedule the UC can choose
without shedding.  The dispatches searched are the one that minimises the largest output and
``samples`` LP vertices of random objectives; every online unit's trip of each is simulated.
If none secures the largest unit's trip, the outputs are capped in 10 MW steps (shedding
allowed, at least shed first) until the largest trip of a capped dispatch is secure: the
least shedding found.  A search, not a proof: "insecure" means no dispatch found was secure.

Why it matters: a violation in an hour nothing can secure unshed is the case's physics, not
the predictor's error (the built-in day's 7 GW peak, measured in session 9).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mip
import numpy as np

from fscuc.milp.uc import build_uc
from fscuc.types import Day, Labels, OperatingPoints, System

#: One hour, every unit online: no inter-temporal constraint, no initial state.
RELAXED = {"min_up_down": False, "ramps": False, "initial_state": False}
#: Step of the output caps tried with shedding, high to low (the first secure one sheds
#: least), from the largest unit's Pmax down.
CAP_STEP_MW = 10.0
LP_LIMIT_S = 30.0

Simulate = Callable[[System, OperatingPoints], Labels]


@dataclass(frozen=True)
class HourSecurity:
    hour: int
    load_mw: float
    wind_mw: float  # available
    feasible: bool  # the hour can be served unshed with every unit online at all
    best_largest_nadir_hz: float  # best largest-unit trip nadir found, unshed (NaN if none)
    best_largest_mw: float  # that trip's lost power
    best_worst_trip_nadir_hz: float  # best every-online-unit (worst trip) nadir found, unshed
    secure_unshed: bool
    least_shed_mw: float | None  # 0 if secure unshed; None if no capped dispatch secured it
    cap_mw: float | None  # the cap of that dispatch (None: uncapped)


def _hour_model(backend, system: System, day: Day, t: int, shedding: bool):
    one = Day(load_mw=day.load_mw[t:t + 1], wind_mw=day.wind_mw[t:t + 1], name=f"h{t}")
    m = backend.new_model(f"securable-{t}")
    uc = build_uc(m, system, one, {**RELAXED, "shedding": shedding})
    for var in uc.u[0]:
        var.lb = 1.0
    return m, uc


def _trips(simulate: Simulate, system: System, load_mw: float, sched: dict) -> np.ndarray:
    """Nadir of every unit's trip from the (one-hour) schedule, all units online."""
    u, p = sched["commitment"][0], sched["dispatch_mw"][0]
    g = len(u)
    w = np.asarray(sched["wind_used_mw"][0], dtype=float).reshape(1, -1)
    pts = OperatingPoints(np.repeat(u[None], g, 0).astype(np.int8), np.repeat(p[None], g, 0),
                          np.repeat(w, g, 0), np.full(g, load_mw), np.arange(g))
    return np.asarray(simulate(system, pts).nadir_hz, dtype=float)


def _solve(backend, m) -> bool:
    res = backend.optimize(m, time_limit_s=LP_LIMIT_S, mip_gap=1e-6, threads=1)
    return res["objective"] is not None


def _search(backend, simulate, system, day, t, samples, rng):
    """(best largest-unit nadir, its MW, best worst-trip nadir) over the unshed dispatches,
    or None if the hour cannot be served unshed with every unit online."""
    best_lu, best_mw, best_eou = -np.inf, float("nan"), -np.inf
    for i in range(samples + 1):
        m, uc = _hour_model(backend, system, day, t, shedding=False)
        if i == 0:  # minimise the largest output
            z = m.add_var(lb=0.0)
            for var in uc.p[0]:
                m.add_constr(var <= z)
            m.objective = z
        else:
            w = rng.normal(size=len(uc.p[0]))
            m.objective = mip.xsum(float(w[g]) * var for g, var in enumerate(uc.p[0]))
        if not _solve(backend, m):
            return None
        sched = uc.schedule()
        nad = _trips(simulate, system, float(day.load_mw[t]), sched)
        k = int(np.argmax(sched["dispatch_mw"][0]))
        if nad[k] > best_lu:
            best_lu, best_mw = float(nad[k]), float(sched["dispatch_mw"][0][k])
        best_eou = max(best_eou, float(nad.min()))
    return best_lu, best_mw, best_eou


def _least_shed(backend, simulate, system, day, t, limit_hz, start_mw: float):
    for cap in np.arange(np.floor(start_mw / CAP_STEP_MW) * CAP_STEP_MW, 0.0, -CAP_STEP_MW):
        m, uc = _hour_model(backend, system, day, t, shedding=True)
        for var in uc.p[0]:
            m.add_constr(var <= float(cap))
        m.objective = uc.shed[0] * 1e6 + m.objective * 1e-3  # shed least, then cheapest
        if not _solve(backend, m):
            continue
        sched = uc.schedule()
        shed = float(sched["shed_mw"][0])
        nad = _trips(simulate, system, float(day.load_mw[t]) - shed, sched)
        if nad[int(np.argmax(sched["dispatch_mw"][0]))] >= limit_hz:
            return shed, float(cap)
    return None, None


def hour_security(system: System, day: Day, t: int, *, simulate: Simulate, backend,
                  limit_hz: float, samples: int = 0, seed: int = 0) -> HourSecurity:
    """Search hour ``t`` of ``day`` (see the module doc).  ``simulate(system, points)``
    labels trips; ``backend`` is an fscuc MILP backend (``new_model``, ``optimize``)."""
    rng = np.random.default_rng([seed, t])
    found = _search(backend, simulate, system, day, t, samples, rng)
    load, wind = float(day.load_mw[t]), float(np.sum(day.wind_mw[t]))
    top = float(np.max(system.units.pmax_mw))
    if found is None:
        shed, cap = _least_shed(backend, simulate, system, day, t, limit_hz, top)
        return HourSecurity(t, load, wind, False, float("nan"), float("nan"), float("nan"),
                            False, shed, cap)
    lu, mw, eou = found
    shed, cap = (0.0, None) if lu >= limit_hz \
        else _least_shed(backend, simulate, system, day, t, limit_hz, top)
    return HourSecurity(t, load, wind, True, lu, mw, eou, shed is not None and shed <= 1e-6,
                        shed, cap)

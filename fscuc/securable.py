"""Can an hour be secured at all?  The physics before any predictor.

For one hour of a day: every unit online, the UC's own network (DC line limits) and no load
shedding, but none of the inter-temporal constraints (min up/down, ramps, initial state) — a
relaxation, so an hour that is insecure here is insecure in every schedule the UC can choose
without shedding.  Dispatches searched: the one that minimises the largest output, ``samples``
LP vertices of random objectives, then a local search (``climb`` steps: a random move of
the best dispatch, projected back onto the hour's feasible set by an LP) for each criterion
not yet met — the best dispatches are interior points (two units sharing the top, say),
which vertices miss.  Every online unit's trip of each dispatch is simulated.

Two criteria, as the validation counts them: *largest-unit* — the trip of the largest unit
and of every unit within ``tie_mw`` of it; *every-online-unit* — every trip.  If no dispatch
found meets the largest-unit one, the outputs are capped in 10 MW steps with shedding
allowed (least shed first) until it does: the least shedding found.  A search, not a proof.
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
#: Step of the output caps tried with shedding, from the largest Pmax down (MW).
CAP_STEP_MW = 10.0
#: Local search: the first move's scale (MW), shrunk by this every ``CLIMB_SHRINK_EVERY``.
CLIMB_STEP_MW, CLIMB_SHRINK, CLIMB_SHRINK_EVERY = 60.0, 0.6, 25
LP_LIMIT_S = 30.0

Simulate = Callable[[System, OperatingPoints], Labels]


@dataclass(frozen=True)
class HourSecurity:
    hour: int
    load_mw: float
    wind_mw: float  # available
    feasible: bool  # the hour can be served unshed with every unit online at all
    best_largest_nadir_hz: float  # best largest-unit (near ties incl.) nadir found, unshed
    best_largest_mw: float  # that dispatch's largest output
    best_worst_trip_nadir_hz: float  # best every-online-unit (worst trip) nadir found, unshed
    secure_unshed: bool  # the largest-unit criterion met unshed
    every_trip_secure_unshed: bool
    least_shed_mw: float | None  # largest-unit: 0 if secure unshed; None if none found
    cap_mw: float | None  # the cap of that dispatch (None: uncapped)
    best_largest_dispatch_mw: tuple[float, ...] = ()  # the dispatch behind best_largest


def _hour_model(backend, system: System, day: Day, t: int, shedding: bool):
    one = Day(load_mw=day.load_mw[t:t + 1], wind_mw=day.wind_mw[t:t + 1], name=f"h{t}")
    m = backend.new_model(f"securable-{t}")
    uc = build_uc(m, system, one, {**RELAXED, "shedding": shedding})
    for var in uc.u[0]:
        var.lb = 1.0
    return m, uc


def _solve(backend, m) -> bool:
    res = backend.optimize(m, time_limit_s=LP_LIMIT_S, mip_gap=1e-6, threads=1)
    return res["objective"] is not None


class _Hour:
    """One hour's search state: the best dispatch found for each criterion."""

    def __init__(self, system, day, t, simulate, backend, tie_mw):
        self.system, self.day, self.t = system, day, t
        self.simulate, self.backend, self.tie_mw = simulate, backend, tie_mw
        self.best = {"lu": (-np.inf, None), "eou": (-np.inf, None)}  # (nadir, dispatch)

    def score(self, sched: dict, load_mw: float | None = None) -> dict[str, float]:
        """Both criteria's nadir of a (one-hour) schedule, every unit online."""
        u, p = sched["commitment"][0], sched["dispatch_mw"][0]
        g = len(u)
        w = np.asarray(sched["wind_used_mw"][0], dtype=float).reshape(1, -1)
        load = float(self.day.load_mw[self.t]) if load_mw is None else load_mw
        pts = OperatingPoints(np.repeat(u[None], g, 0).astype(np.int8),
                              np.repeat(p[None], g, 0), np.repeat(w, g, 0), np.full(g, load),
                              np.arange(g))
        lab = self.simulate(self.system, pts)
        nad = np.asarray(lab.nadir_hz, dtype=float)
        # an unconverged trip counts as insecure: the search must not rest on it
        nad = np.where(np.asarray(lab.converged, bool) & np.isfinite(nad), nad, -np.inf)
        near = p >= p.max() - self.tie_mw  # the largest and its near ties
        return {"lu": float(nad[near].min()), "eou": float(nad.min())}

    def offer(self, sched: dict) -> None:
        sc = self.score(sched)
        for crit, val in sc.items():
            # the first dispatch is kept even when no trip of it converged: the local search
            # starts from it (ANDES at the quick day's 7 GW hour 18 converged on none of the
            # min-max dispatch's near-tie trips, and the search never moved)
            if val > self.best[crit][0] or self.best[crit][1] is None:
                self.best[crit] = (val, np.array(sched["dispatch_mw"][0], dtype=float))

    def vertex(self, weights: np.ndarray | None) -> dict | None:
        """The min-max dispatch (``weights`` None) or an LP vertex; None if infeasible."""
        m, uc = _hour_model(self.backend, self.system, self.day, self.t, shedding=False)
        if weights is None:
            z = m.add_var(lb=0.0)
            for var in uc.p[0]:
                m.add_constr(var <= z)
            m.objective = z
        else:
            m.objective = mip.xsum(float(weights[g]) * var for g, var in enumerate(uc.p[0]))
        return uc.schedule() if _solve(self.backend, m) else None

    def project(self, target: np.ndarray) -> dict | None:
        """The feasible unshed dispatch nearest ``target`` (L1)."""
        m, uc = _hour_model(self.backend, self.system, self.day, self.t, shedding=False)
        dev = [m.add_var(lb=0.0) for _ in uc.p[0]]
        for g, var in enumerate(uc.p[0]):
            m.add_constr(dev[g] >= var - float(target[g]))
            m.add_constr(dev[g] >= float(target[g]) - var)
        m.objective = mip.xsum(dev)
        return uc.schedule() if _solve(self.backend, m) else None

    def climb(self, crit: str, steps: int, rng) -> None:
        """Random moves of the best dispatch for ``crit``, kept when they improve it.  It goes
        on past the limit: the room an hour leaves is the best nadir found, not the first
        secure one (session 9 reported first-secure values as the room)."""
        step = CLIMB_STEP_MW
        for i in range(steps):
            val, p = self.best[crit]
            if p is None:
                return
            cand = self.project(p + rng.normal(scale=step, size=len(p)))
            if cand is not None:
                self.offer(cand)
            if (i + 1) % CLIMB_SHRINK_EVERY == 0:
                step *= CLIMB_SHRINK

    def least_shed(self, limit_hz: float) -> tuple[float | None, float | None]:
        top = float(np.max(self.system.units.pmax_mw))
        for cap in np.arange(np.floor(top / CAP_STEP_MW) * CAP_STEP_MW, 0.0, -CAP_STEP_MW):
            m, uc = _hour_model(self.backend, self.system, self.day, self.t, shedding=True)
            for var in uc.p[0]:
                m.add_constr(var <= float(cap))
            m.objective = uc.shed[0] * 1e6 + m.objective * 1e-3  # shed least, then cheapest
            if not _solve(self.backend, m):
                continue
            sched = uc.schedule()
            shed = float(sched["shed_mw"][0])
            if self.score(sched, float(self.day.load_mw[self.t]) - shed)["lu"] >= limit_hz:
                return shed, float(cap)
        return None, None


def hour_security(system: System, day: Day, t: int, *, simulate: Simulate, backend,
                  limit_hz: float, tie_mw: float = 1.0, samples: int = 0, climb: int = 0,
                  seed: int = 0) -> HourSecurity:
    """Search hour ``t`` of ``day`` (see the module doc).  ``simulate(system, points)``
    labels trips; ``backend`` is an fscuc MILP backend (``new_model``, ``optimize``)."""
    rng = np.random.default_rng([seed, t])
    h = _Hour(system, day, t, simulate, backend, tie_mw)
    load, wind = float(day.load_mw[t]), float(np.sum(day.wind_mw[t]))
    first = h.vertex(None)
    if first is None:
        shed, cap = h.least_shed(limit_hz)
        nan = float("nan")
        return HourSecurity(t, load, wind, False, nan, nan, nan, False, False, shed, cap)
    h.offer(first)
    for _ in range(samples):
        sched = h.vertex(rng.normal(size=system.units.count))
        if sched is not None:
            h.offer(sched)
    for crit in ("lu", "eou"):
        h.climb(crit, climb, rng)
    (lu, p_lu), (eou, _) = h.best["lu"], h.best["eou"]
    shed, cap = (0.0, None) if lu >= limit_hz else h.least_shed(limit_hz)
    if p_lu is None or not np.isfinite(lu):  # no dispatch with every near-tie trip converged
        lu, p_lu = float("nan"), np.zeros(0)
    return HourSecurity(t, load, wind, True, lu,
                        float(p_lu.max()) if len(p_lu) else float("nan"),
                        eou if np.isfinite(eou) else float("nan"),
                        shed is not None and shed <= 1e-6, eou >= limit_hz, shed, cap,
                        tuple(float(v) for v in p_lu))

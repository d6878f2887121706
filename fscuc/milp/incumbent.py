"""What every formulation starts from: the heuristic MIP start (an incumbent within seconds)
and, from its cost, the proven cap on the day's shed load.  Both only help the solver: a
fault in either is kept in the solve's info and the solve goes on without it."""
from __future__ import annotations

import time
from dataclasses import dataclass

import mip
import numpy as np

from fscuc.milp.backend import relax
from fscuc.milp.context import UCSolve
from fscuc.milp.deadline import FLOORS_S, SHARES
from fscuc.milp.repair import repair
from fscuc.milp.settings import UCSettings
from fscuc.milp.start import heuristic_start
from fscuc.milp.trips import reads_dispatch
from fscuc.milp.uc import build_uc, forced_status


@dataclass
class Start:
    """What a formulation starts from (each part None when there is none)."""

    schedule: dict | None = None  # a secure schedule: the MIP start / first incumbent
    shed_cap_mw: float | None = None  # the proven cap on the day's shed load
    base: dict | None = None  # the start's case (a) schedule (where a repair begins)
    #: case (a)'s proven lower bound (the start's solve of it): valid for the constrained UC,
    #: whose every schedule is one of case (a)'s
    base_bound: float | None = None


def shed_cap(system, day, cfg, backend, upper_bound: float, tries: int = 4,
             lp_limit_s: float = FLOORS_S["lp"]) -> float | None:
    """A total shed S such that every schedule shedding >= S MWh costs more than
    ``upper_bound`` (an incumbent's cost): the LP relaxation of the UC without the frequency
    constraint (a relaxation of the constrained one), with ``sum shed >= S``, exceeds it.
    So ``sum shed <= S`` removes only schedules worse than the incumbent."""
    cfg = UCSettings.of(cfg)
    if not cfg.shedding:
        return None
    m = backend.new_model("fscuc-shed-cap")
    uc = build_uc(m, system, day, cfg)
    sheds = [s for s in uc.shed if s is not None]
    if not sheds:
        return None
    total = mip.xsum(sheds)

    def lp():  # HiGHS: one thread count per process (see the backend)
        return relax(backend, m, time_limit_s=lp_limit_s, threads=cfg.threads)

    if lp() != mip.OptimizationStatus.OPTIMAL:
        return None
    lp0 = float(m.objective_value)
    # VOLL minus the dearest energy price is what one shed MWh costs at least in the LP.
    un = system.units
    pi = float(np.max(un.cost_per_mwh + un.cost_noload_per_h / un.pmax_mw
                      + un.cost_startup / un.pmax_mw))
    per_mw = max(cfg.voll_per_mwh - pi, 1.0)
    cap = max(1.0, 1.5 * (upper_bound - lp0) / per_mw)
    for _ in range(tries):  # cap only grows: each new row implies the last (none removed)
        m.add_constr(total >= cap)
        st = lp()
        if st == mip.OptimizationStatus.INFEASIBLE:
            return cap
        if st == mip.OptimizationStatus.OPTIMAL and float(m.objective_value) > upper_bound:
            return cap
        cap *= 4.0
    return None


def start_budget_s(ctx: UCSolve) -> float:
    """The heuristic start's share of the limit (``start_time_frac``; every-online-unit
    check only needs the start for the shed cap and as a fallback incumbent, since its
    masters polish into secure schedules, so a short one leaves the time to them;
    largest-unit masters often do not polish: the start keeps its full share)."""
    cfg = ctx.cfg
    short = cfg.formulation == "check" and cfg.criterion == "every-online-unit"
    frac = cfg.start_time_frac * (SHARES["start_short"] if short else 1.0)
    return frac * ctx.deadline.limit_s


def start_and_cap(ctx: UCSolve) -> Start:
    """The heuristic MIP start and, from its cost, the proven shed cap, and the start's case
    (a) schedule (where the lazy repair begins)."""
    cfg, info, net = ctx.cfg, ctx.info, ctx.net
    if not cfg.mip_start or net is None:
        return Start()
    ts = ctx.deadline.elapsed()
    try:
        hs = heuristic_start(ctx.system, ctx.day, net, cfg, ctx.backend, start_budget_s(ctx))
    except Exception as exc:
        hs = {"log": [], "wall_s": ctx.deadline.elapsed() - ts, "schedule": None}
        info.start_error = f"{type(exc).__name__}: {exc}"
    info.start_log = hs["log"]
    info.start_s = hs["wall_s"]
    start = Start(hs["schedule"], None, hs.get("base"), hs.get("base_bound"))
    if start.schedule is None:
        return start
    info.start_objective = hs.get("objective")
    info.start_found_s = ts + hs.get("first_s", hs["wall_s"])  # the first secure one
    if cfg.formulation in ("tight", "check") and cfg.bound_tightening:
        tc = time.perf_counter()
        start.shed_cap_mw = _guarded_cap(ctx, hs["objective"])
        info.shed_cap_mwh = start.shed_cap_mw
        info.shed_cap_s = time.perf_counter() - tc
    return start


def _guarded_cap(ctx: UCSolve, upper_bound: float) -> float | None:
    try:
        return shed_cap(ctx.system, ctx.day, ctx.cfg, ctx.backend, upper_bound,
                        lp_limit_s=ctx.deadline.lp_s())
    except Exception as exc:
        ctx.info.shed_cap_error = f"{type(exc).__name__}: {exc}"
        return None


def repaired_start(ctx: UCSolve, start: Start) -> Start:
    """Multi-input networks (``headroom``, ``paper+context``): the lazy repair of the start's
    case (a) schedule is a far better start for ``tight`` than the heuristic's (quick day,
    largest-unit headroom [16]: 1,451,881 against 4,690,164 with 300 MWh shed), and its cost
    a tighter shed cap.  Gets the ``repair_start`` share of the limit."""
    net, cfg, info = ctx.net, ctx.cfg, ctx.info
    if not reads_dispatch(net):
        return start
    tr = time.perf_counter()
    try:
        rep = repair(ctx.system, ctx.day, net, cfg, ctx.backend, start.base, start.shed_cap_mw,
                     tr + ctx.deadline.share_s("repair_start"),
                     forced_status(ctx.system, ctx.day.hours, cfg.initial_state))
    except Exception as exc:  # only a start: a fault in it must not end the solve
        info.repair_start_error = f"{type(exc).__name__}: {exc}"
        return start
    info.repair_start_s = time.perf_counter() - tr
    if rep is None:
        return start
    sched, objective = rep
    info.repair_start_objective = objective
    if start.schedule is not None and objective >= float(info.start_objective or np.inf):
        return start
    info.start_objective = objective
    info.start_found_s = ctx.deadline.elapsed()
    cap = start.shed_cap_mw
    if cfg.bound_tightening:
        try:
            cap = shed_cap(ctx.system, ctx.day, cfg, ctx.backend, objective,
                           lp_limit_s=ctx.deadline.lp_s())
            info.shed_cap_mwh = cap
        except Exception as exc:
            info.shed_cap_error = f"{type(exc).__name__}: {exc}"
    return Start(sched, cap, start.base, start.base_bound)

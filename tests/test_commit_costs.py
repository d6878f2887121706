"""The commitment-cost bound (``fscuc.milp.commit_costs``): every cost is a lower bound on the
hour's secure dispatches, the bound MILP never passes the proven optimum, and check-lazy
keeps it."""
from __future__ import annotations

import dataclasses
import itertools
import time

import mip
import numpy as np
import pytest

from fscuc.milp import commit_costs as cc
from fscuc.milp.backoff import hour_bounds
from fscuc.milp.embed import layout_of
from fscuc.milp.settings import UCSettings
from fscuc.milp.solve import solve_uc
from fscuc.milp.uc import build_uc
from fscuc.system.features import features, largest_unit
from fscuc_mip.plugin import CbcBackend
from test_headroom import headroom_net, physical_concave_net
from test_milp_exact import small_day, small_system


def _binding(net, system, day, criterion):
    """The net's bound set where case (a)'s schedule is insecure in some hours."""
    free = solve_uc(system, day, None, {"time_limit_s": 30, "criterion": criterion},
                    CbcBackend())
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.6))
    return free


def _table(system, day, net, criterion):
    cfg = UCSettings.of({"criterion": criterion})
    uc = build_uc(mip.Model(solver_name="HIGHS"), system, day, cfg)
    bt = hour_bounds(net, UCSettings.of({}), system, day)
    tab = cc.merit_table(uc, net, criterion, bt)
    nw = cc._Net(net, layout_of(net, system), system.units.count)
    un = system.units
    args = (np.asarray(un.cost_per_mwh, float), np.asarray(un.cost_noload_per_h, float),
            np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float), cfg, {"lps": 0})
    for t in tab.rows:  # settle every commitment
        for i, c in enumerate(tab.rows[t]):
            if not tab.exact[t][i]:
                load, wind = tab.hour[t]
                tab.cost[t][i] = cc._hour_lp(nw, c, load, wind, criterion, bt[t], *args)
    return tab, cfg, bt


def _secure(net, system, load, u, p, criterion, bound):
    n = len(u)
    pm = system.units.pmax_mw
    if criterion == "largest-unit":
        x = features(u, p, largest_unit(u, p), feature_set="headroom",
                     load_mw=np.full(n, load), pmax_mw=pm)
        return net.forward(x) >= bound
    ok = np.ones(n, dtype=bool)
    for g in range(u.shape[1]):
        on = u[:, g] > 0
        x = features(u[on], p[on], np.full(int(on.sum()), g), feature_set="headroom",
                     load_mw=np.full(int(on.sum()), load), pmax_mw=pm)
        ok[np.flatnonzero(on)] &= net.forward(x) >= bound
    return ok


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
@pytest.mark.parametrize("shape", ["free", "concave"])
def test_every_cost_is_a_lower_bound_on_the_hours_secure_dispatches(criterion, shape):
    """Random balanced dispatches of every commitment: each one the forward pass calls
    secure costs at least the table's b (free nets: the secant relaxation; concave: exact
    hypographs), and a commitment with such a dispatch never gets b = inf."""
    system, day = small_system(), small_day(4)
    G = system.units.count
    net = headroom_net(G, [6], 3) if shape == "free" else physical_concave_net(G)
    _binding(net, system, day, criterion)
    tab, cfg, bt = _table(system, day, net, criterion)
    un = system.units
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    rng = np.random.default_rng(0)
    checked = 0
    for t, rows in tab.rows.items():
        load, wind = tab.hour[t]
        for i, c in enumerate(rows):
            if not c.any():  # all off: only lost load, no trip
                continue
            n = 400
            p = rng.uniform(pmin, pmax, size=(n, G)) * c
            w = rng.uniform(0.0, wind, size=n)
            scale = (load - w) / np.maximum(p.sum(axis=1), 1e-9)  # balance, no shed
            p = p * scale[:, None]
            ok = ((p >= pmin * c - 1e-9) & (p <= pmax * c + 1e-9)).all(axis=1) \
                & (np.abs(p.sum(axis=1) + w - load) < 1e-6)
            u = np.repeat(c[None, :], n, axis=0).astype(np.int8)
            ok &= _secure(net, system, load, u, p, criterion, bt[t])
            if not ok.any():
                continue
            cost = p[ok] @ un.cost_per_mwh + c @ un.cost_noload_per_h
            assert np.isfinite(tab.cost[t][i])
            assert cost.min() >= tab.cost[t][i] - 1e-6 * cost.min()
            checked += 1
    assert checked >= 10


def _ieee39_peak(hours: slice):
    from fscuc.system.case import load_system
    from fscuc.system.day import make_day
    from fscuc.types import Day

    system = load_system({"case": "ieee39-wind"})
    day = make_day(system, {"hours": 24, "load_min_mw": 3000, "load_max_mw": 7000})
    return system, Day(day.load_mw[hours], day.wind_mw[hours], "peak")


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_line_sides_only_raise_the_costs(criterion):
    """ieee39-wind's evening peak, where lines bind: with the line sides (wind per farm) no
    cost falls below the one without them, and some rise."""
    system, day = _ieee39_peak(slice(0, 24))
    G, un = system.units.count, system.units
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    mc, nl = np.asarray(un.cost_per_mwh, float), np.asarray(un.cost_noload_per_h, float)
    net = physical_concave_net(G)
    nw = cc._Net(net, layout_of(net, system), G)
    cfg = UCSettings.of({"criterion": criterion})
    uc = build_uc(mip.Model(solver_name="HIGHS"), system, day, cfg)
    t = int(np.argmax(day.load_mw))
    load, wind = float(day.load_mw[t]), float(np.sum(uc.info["wind_avail_mw"][t]))
    grid = cc.hour_grid(uc, t)
    allon = np.ones((1, G))
    p0, _, _, _ = cc._merit_order(allon, pmin, pmax, mc, load, wind, True, True)
    assert not grid.ok(p0, grid.farms_mw[None, :], np.zeros(1))  # it overloads a line
    x = features(allon, p0, largest_unit(allon, p0), feature_set="headroom",
                 load_mw=np.array([load]), pmax_mw=pmax)
    bound = float(net.forward(x)[0]) - 0.2  # reachable near the merit order only
    raised = finite = 0
    for c in itertools.product((0.0, 1.0), repeat=G):
        if sum(c) < G - 2:
            continue
        args = (nw, np.array(c), load, wind, criterion, bound, mc, nl, pmin, pmax, cfg,
                {"lps": 0})
        b_free, b_lines = cc._hour_lp(*args), cc._hour_lp(*args, grid)
        if np.isfinite(b_free):
            finite += 1
            assert b_lines >= b_free - 1e-6 * abs(b_free)
            raised += b_lines > b_free + 1.0
    assert finite >= 5 and raised >= 1


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_bound_with_line_sides_never_passes_the_proven_optimum(criterion, monkeypatch):
    """Three peak hours of ieee39-wind: the bound with the line sides stays below the
    `tight` optimum and above the bound without them."""
    system, day = _ieee39_peak(slice(16, 19))
    net = physical_concave_net(system.units.count)
    # no initial state: the day's hour 0 is not the case's
    base = {"time_limit_s": 120, "criterion": criterion, "mip_gap": 0.0,
            "initial_state": False}
    free = solve_uc(system, day, None, base, CbcBackend())
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.min(net.forward(x))) + 0.05  # above case (a)'s in every hour
    tight = solve_uc(system, day, net, {**base, "formulation": "tight"}, CbcBackend())
    assert tight.status == "optimal", tight.message
    cfg = UCSettings.of(base)
    bt = hour_bounds(net, UCSettings.of({}), system, day)
    lay = layout_of(net, system)

    def bound():
        res = cc.bound_solve(system, day, net, cfg, bt, lay, None, None,
                             time.perf_counter() + 60)
        assert res.info["commit_cost_milp_status"] == "optimal"
        return res.bound

    with_lines = bound()
    empty = cc.hour_grid
    monkeypatch.setattr(cc, "hour_grid", lambda uc, t: dataclasses.replace(
        empty(uc, t), a_p=np.zeros((0, system.units.count)), a_w=np.zeros((0, 4)),
        a_s=np.zeros(0), rhs=np.zeros(0)))
    without = bound()
    assert without - 1e-6 <= with_lines <= tight.objective * (1 + 1e-7) + 1e-6


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
@pytest.mark.parametrize("shape", ["concave", "free"])
def test_bound_never_passes_the_proven_optimum(criterion, shape):
    """Free networks: their support's costs are settled by MILPs as well."""
    from test_dc_polish import free_physical_net

    system, day = small_system(), small_day(6)
    net = (physical_concave_net if shape == "concave" else free_physical_net)(
        system.units.count)
    free = _binding(net, system, day, criterion)
    tight = solve_uc(system, day, net, {"time_limit_s": 60, "criterion": criterion,
                                        "formulation": "tight", "mip_gap": 0.0}, CbcBackend())
    assert tight.status == "optimal", tight.message
    assert tight.objective > free.objective + 1.0  # the constraint costs something
    cfg = UCSettings.of({"criterion": criterion, "mip_gap": 0.0})
    bt = hour_bounds(net, UCSettings.of({}), system, day)
    lay = layout_of(net, system)
    for inc in (None, tight.objective):  # reduced-cost fixing keeps the optimum
        res = cc.bound_solve(system, day, net, cfg, bt, lay, None, inc,
                             time.perf_counter() + 30.0)
        assert res.bound is not None
        assert free.objective - 1e-6 <= res.bound <= tight.objective * (1 + 1e-7) + 1e-6
    assert res.info["commit_cost_lps"] > 0
    assert (res.info.get("commit_cost_milps", 0) > 0) == (shape == "free")


@pytest.mark.parametrize("shape, incumbent, parallel", [
    ("concave", False, False), ("free", False, False), ("free", True, False),
    ("free", True, True)])
def test_nogood_rounds_settle_commitments_up_to_the_proven_optimum(shape, incumbent,
                                                                   parallel):
    """Every-online-unit: after the bound MILP, its commitment is settled by the exact
    dispatch MILP and cut off, in turn.  The bound never passes the proven optimum, and the
    rounds (no gap) end with it proven: the settled schedules' best is the optimum and the
    bound equals it.  With an incumbent above the optimum, the MILPs stop at schedules
    under it and at the proof's bound; ``parallel`` settles in a thread beside them."""
    from test_dc_polish import free_physical_net

    from fscuc.milp.repair import exact_dispatch

    system, day = small_system(), small_day(6)
    net = (physical_concave_net if shape == "concave" else free_physical_net)(
        system.units.count)
    _binding(net, system, day, "every-online-unit")
    base = {"time_limit_s": 60, "criterion": "every-online-unit", "mip_gap": 0.0}
    tight = solve_uc(system, day, net, {**base, "formulation": "tight"}, CbcBackend())
    assert tight.status == "optimal", tight.message
    cfg = UCSettings.of(base)
    bt, lay = hour_bounds(net, UCSettings.of({}), system, day), layout_of(net, system)
    plain = cc.bound_solve(system, day, net, cfg, bt, lay, None, None,
                           time.perf_counter() + 30.0).bound
    settled = []

    def settle(sched, cutoff, limit_s, _settled):
        u = np.rint(sched["commitment"]).astype(np.int8)
        settled.append(u)
        return exact_dispatch(system, day, net, cfg, CbcBackend(), u, None, limit_s, cutoff)

    inc = tight.objective * 1.002 if incumbent else None
    res = cc.bound_solve(system, day, net, cfg, bt, lay, None, inc,
                         time.perf_counter() + 60.0, settle=settle, parallel_settle=parallel)
    assert res.info["commit_cost_nogood_rounds"] == len(settled) >= 1
    assert res.info["commit_cost_nogood_parallel"] is parallel
    assert len({u.tobytes() for u in settled}) == len(settled)  # each cut off once
    assert plain - 1e-6 <= res.bound <= tight.objective * (1 + 1e-9) + 1e-6
    best = min(c[1] for c in res.candidates)
    assert best == pytest.approx(tight.objective, rel=1e-7)
    assert res.bound == pytest.approx(tight.objective, rel=1e-7)


def test_check_lazy_proves_every_online_unit_by_nogood_rounds(monkeypatch):
    """In a solve, the loop's outcome made unproven: the bound's no-good rounds (each
    commitment polished, then settled exactly under the cutoff) prove the optimum of a free
    network, whose plain bound MILP stays below it."""
    from test_dc_polish import free_physical_net

    from fscuc.milp import lazy

    system, day = small_system(), small_day(6)
    net = free_physical_net(system.units.count)
    _binding(net, system, day, "every-online-unit")
    base = {"time_limit_s": 60, "criterion": "every-online-unit", "mip_gap": 1e-6}
    tight = solve_uc(system, day, net, {**base, "formulation": "tight"}, CbcBackend())
    run = lazy._Loop.run
    monkeypatch.setattr(lazy._Loop, "run", lambda self, inc, lb0: dataclasses.replace(
        run(self, inc, lb0), status="feasible", best_bound=None))
    sol = solve_uc(system, day, net, {**base, "formulation": "check"}, CbcBackend())
    assert sol.info["commit_cost_nogood_rounds"] >= 2
    assert sol.status == "optimal" and sol.exactness_err <= 1e-6
    assert sol.objective == pytest.approx(tight.objective, rel=1e-6)
    assert sol.best_bound <= tight.objective * (1 + 1e-7) + 1e-6


def test_check_lazy_runs_the_bound_after_an_unproven_loop(monkeypatch):
    """The bound runs in the last part of the limit when the loop has not proven its
    incumbent (here: the loop's outcome is made unproven), and only raises the bound."""
    import dataclasses

    from fscuc.milp import lazy

    system, day = small_system(), small_day(6)
    net = physical_concave_net(system.units.count)
    _binding(net, system, day, "largest-unit")
    base = {"time_limit_s": 60, "criterion": "largest-unit", "mip_gap": 0.0}
    tight = solve_uc(system, day, net, {**base, "formulation": "tight"}, CbcBackend())
    run = lazy._Loop.run
    monkeypatch.setattr(lazy._Loop, "run", lambda self, inc, lb0: dataclasses.replace(
        run(self, inc, lb0), status="feasible", best_bound=None))
    sol = solve_uc(system, day, net, {**base, "formulation": "check"}, CbcBackend())
    assert sol.info["formulation"] == "check-lazy"
    assert sol.objective == pytest.approx(tight.objective, rel=1e-6)
    b = sol.info["commit_cost_bound"]
    assert b is not None and sol.best_bound == pytest.approx(b)
    assert b <= tight.objective * (1 + 1e-7) + 1e-6
    off = solve_uc(system, day, net, {**base, "formulation": "check", "commit_costs": False},
                   CbcBackend())
    assert off.info["commit_cost_skipped"] == "commit_costs = false"
    assert "commit_cost_bound" not in off.info
    short = solve_uc(system, day, net, {**base, "formulation": "check", "time_limit_s": 4},
                     CbcBackend())
    assert "left, under" in short.info["commit_cost_skipped"]


def test_bound_runs_first_when_the_base_repair_gave_an_incumbent(monkeypatch):
    """With an incumbent before the loop, the bound runs first (with it for the fixing) and
    the loop starts from its bound; the solve keeps the better of the two bounds."""
    from fscuc.milp import lazy

    system, day = small_system(), small_day(6)
    net = physical_concave_net(system.units.count)
    _binding(net, system, day, "largest-unit")
    base = {"time_limit_s": 60, "criterion": "largest-unit", "mip_gap": 0.0}
    tight = solve_uc(system, day, net, {**base, "formulation": "tight"}, CbcBackend())
    order, bound, run = [], lazy._commit_cost_bound, lazy._Loop.run

    def spy_bound(ctx, out, *args):
        order.append(("bound", out.incumbent is not None))
        res = bound(ctx, out, *args)
        order.append(("bound result", res.best_bound))
        return res

    def spy_run(self, inc, lb0):
        order.append(("loop", lb0))
        res = run(self, inc, lb0)
        return dataclasses.replace(res, best_bound=None)  # the loop's own bound lost

    monkeypatch.setattr(lazy, "_commit_cost_bound", spy_bound)
    monkeypatch.setattr(lazy._Loop, "run", spy_run)
    sol = solve_uc(system, day, net, {**base, "formulation": "check"}, CbcBackend())
    assert sol.info["formulation"] == "check-lazy" and sol.info["incumbent_from_base_repair"]
    assert [o[0] for o in order] == ["bound", "bound result", "loop"], order
    assert order[0][1] and sol.info["commit_cost_first"]
    assert order[2][1] == pytest.approx(order[1][1])  # the loop starts at the bound's bound
    assert sol.best_bound == pytest.approx(order[1][1])
    assert sol.best_bound <= tight.objective * (1 + 1e-7) + 1e-6
    assert sol.objective == pytest.approx(tight.objective, rel=1e-6)


def test_loop_repairs_stay_within_the_loops_share(monkeypatch):
    """A repair inside the loop is capped by the loop's clock, which ends where the bound's
    time begins (it once took the whole limit's share: 28 s of 45, leaving the bound 3 s)."""
    from fscuc.milp import lazy

    system, day = small_system(), small_day(6)
    net = physical_concave_net(system.units.count)
    _binding(net, system, day, "largest-unit")
    seen = {"loop_end": None, "caps": []}
    run, repair = lazy._Loop.run, lazy.repair

    def spy_run(self, inc, lb0):
        seen["loop_end"] = self.ctx.deadline.end
        return run(self, inc, lb0)

    def spy_repair(*args):
        seen["caps"].append((seen["loop_end"], args[7]))
        if seen["loop_end"] is None:
            return None  # no base repair: the loop runs first, the bound after it
        return repair(*args)

    monkeypatch.setattr(lazy._Loop, "run", spy_run)
    monkeypatch.setattr(lazy, "repair", spy_repair)
    monkeypatch.setattr(lazy, "polish", lambda *a, **k: None)  # every insecure master repairs
    # no incumbent before the loop (no start schedule, no base repair): the loop runs first
    from fscuc.milp import solve as solve_mod
    monkeypatch.setitem(solve_mod.STRATEGIES, "check-lazy", lambda ctx, st: lazy.solve(
        ctx, dataclasses.replace(st, schedule=None)))
    sol = solve_uc(system, day, net, {"time_limit_s": 60, "criterion": "largest-unit",
                                      "mip_gap": 0.0, "formulation": "check"}, CbcBackend())
    assert sol.info["formulation"] == "check-lazy" and "commit_cost_skipped" not in sol.info
    assert "commit_cost_first" not in sol.info
    in_loop = [(end, cap) for end, cap in seen["caps"] if end is not None]
    assert in_loop, "the loop repaired nothing: the test does not reach its point"
    assert all(cap <= end + 1e-6 for end, cap in in_loop)


def test_not_applicable_beyond_the_enumeration_and_for_deep_nets():
    net = physical_concave_net(4)
    assert cc.applicable(net, 4) is None
    assert "12" in cc.applicable(net, 13)
    deep = headroom_net(4, [6, 4], 3)
    assert "one hidden layer" in cc.applicable(deep, 4)


def test_lp_tells_infeasible_from_other_failures():
    """A commitment's cost is inf only when its LP is proven infeasible (lp.linprog's flag);
    any other failure keeps the merit-order cost."""
    from fscuc.milp import lp
    bad = lp.linprog(np.array([1.0]), np.array([[1.0]]), [-1.0])  # x <= -1, x >= 0
    assert bad.status == 1 and bad.infeasible
    ok = lp.linprog(np.array([1.0]), np.array([[-1.0]]), [-2.0])  # x >= 2
    assert ok.status == 0 and not ok.infeasible and ok.fun == pytest.approx(2.0)


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_exact_costs_lie_between_the_secant_and_every_secure_dispatch(criterion):
    """A free network: each commitment's MILP cost (``_hour_exact``) is no less than its
    secant LP's and no more than any sampled secure dispatch's, and above the LP's somewhere
    (the secant is what made the free networks' bounds weak)."""
    system, day = small_system(), small_day(4)
    G, un = system.units.count, system.units
    net = headroom_net(G, [6], 3)
    _binding(net, system, day, criterion)
    nw = cc._Net(net, layout_of(net, system), G)
    assert nw.convex
    cfg = UCSettings.of({"criterion": criterion})
    bt = hour_bounds(net, UCSettings.of({}), system, day)
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    mc, nl = np.asarray(un.cost_per_mwh, float), np.asarray(un.cost_noload_per_h, float)
    rng = np.random.default_rng(1)
    raised = checked = 0
    for t in range(day.hours):
        load, wind = float(day.load_mw[t]), float(np.sum(day.wind_mw[t]))
        for c in itertools.product((0.0, 1.0), repeat=G):
            c = np.array(c)
            if not c.any():
                continue
            stats = {"lps": 0, "milps": 0}
            args = (nw, c, load, wind, criterion, bt[t], mc, nl, pmin, pmax, cfg, stats)
            relaxed, exact = cc._hour_lp(*args), cc._hour_exact(*args)
            assert exact >= relaxed - 1e-6 * max(1.0, abs(relaxed)) or relaxed == exact
            raised += bool(np.isfinite(relaxed) and exact > relaxed + 1e-3)
            n = 400
            p = rng.uniform(pmin, pmax, size=(n, G)) * c
            w = rng.uniform(0.0, wind, size=n)
            p = p * ((load - w) / np.maximum(p.sum(axis=1), 1e-9))[:, None]
            ok = ((p >= pmin * c - 1e-9) & (p <= pmax * c + 1e-9)).all(axis=1)
            u = np.repeat(c[None, :], n, axis=0).astype(np.int8)
            ok &= _secure(net, system, load, u, p, criterion, bt[t])
            if ok.any():
                cost = p[ok] @ mc + c @ nl
                assert cost.min() >= exact - 1e-6 * cost.min()
                checked += 1
    assert checked >= 10 and raised >= 1

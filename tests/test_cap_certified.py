"""Branch-and-check without enumeration (fscuc.milp.certify, fscuc.milp.cap_certified): the
certification MILP equals the brute-force maximum over every commitment, and the solve that
uses it (every system above 12 units) reaches the embedded network's optimum, exactly as the
enumerating table does."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from fscuc.milp import branch_check
from fscuc.milp.cap_certified import hour_groups
from fscuc.milp.certify import Region, max_secure
from fscuc.milp.kinks import secure_span_1d
from fscuc.milp.solve import solve_uc
from fscuc.milp.start import predicted
from fscuc.types import Layer
from fscuc_mip.plugin import CbcBackend

from test_milp_check import _secure
from test_milp_exact import random_net, small_day, small_system


def _random_layers(rng, G: int, hidden: list[int]) -> list[Layer]:
    layers, width = [], 2 * G
    for i, h in enumerate(hidden):
        w = rng.normal(size=(h, width))
        if i == 0:
            w[:, G:] *= 0.01  # MW inputs
        layers.append(Layer(w, rng.normal(size=h)))
        width = h
    layers.append(Layer(rng.normal(size=(1, width)), rng.normal(size=1)))
    return layers


@pytest.mark.parametrize("hidden", [[8], [5, 4]])
def test_certified_maximum_equals_the_enumerated_one(hidden):
    """max over every commitment (g online) and secure output of sign*P - beta.u: the MILP's
    answer is the brute force over all 2^(G-1) commitments (the exact caps and floors of
    the kink arithmetic), -inf where nothing is secure."""
    rng = np.random.default_rng(len(hidden))
    G, lo, hi = 6, 10.0, 300.0
    U = np.array(list(itertools.product([0.0, 1.0], repeat=G)))
    seen = {"finite": 0, "none": 0}
    for trial in range(12):
        layers = _random_layers(rng, G, hidden)
        g = trial % G
        Ug = U[U[:, g] > 0]
        z0 = Ug @ layers[0].weight[:, :G].T + layers[0].bias
        a, b, _ = secure_span_1d(layers, z0, layers[0].weight[:, G + g],
                                 np.full(len(Ug), lo), np.full(len(Ug), hi), 0.0)
        beta = rng.normal(size=G) * 20
        fin = np.isfinite(b)
        for sign, ends in ((1.0, b), (-1.0, -a)):
            want = float((ends[fin] - Ug[fin] @ beta).max()) if fin.any() else -np.inf
            got = max_secure(layers, g, G, 0.0, lo, hi, beta, sign=sign)
            if np.isfinite(want):
                assert got == pytest.approx(want, abs=1e-6)
                seen["finite"] += 1
            else:
                assert got == -np.inf
                seen["none"] += 1
    assert seen["finite"] >= 10


def test_certified_maximum_over_a_region_equals_the_enumerated_one():
    """With a region (the balance rows an hour implies for a trip), the MILP's answer is the
    brute force over the commitments and outputs inside it: at each commitment the output's
    range shrinks to [max(lo, cover - others' Pmax), min(hi, floor - others' Pmin)]."""
    rng = np.random.default_rng(7)
    G, lo, hi = 6, 10.0, 300.0
    pmin, pmax = rng.uniform(5, 40, G), rng.uniform(100, 300, G)
    U = np.array(list(itertools.product([0.0, 1.0], repeat=G)))
    seen = {"finite": 0, "none": 0, "tighter": 0}
    for trial in range(12):
        layers = _random_layers(rng, G, [8])
        g = trial % G
        Ug = U[U[:, g] > 0]
        others_max = Ug @ pmax - pmax[g]
        others_min = Ug @ pmin - pmin[g]
        cover = float(rng.uniform(0.5, 0.9) * pmax.sum())
        floor = float(cover + rng.uniform(0.0, 0.2) * pmax.sum())
        region = Region(tuple(pmin), tuple(pmax), cover, floor)
        p_lo = np.maximum(lo, cover - others_max)
        p_hi = np.minimum(hi, floor - others_min)
        z0 = Ug @ layers[0].weight[:, :G].T + layers[0].bias
        w = layers[0].weight[:, G + g]
        _, b, _ = secure_span_1d(layers, z0, w, p_lo, p_hi, 0.0)
        _, b_all, _ = secure_span_1d(layers, z0, w, np.full(len(Ug), lo),
                                     np.full(len(Ug), hi), 0.0)
        beta = rng.normal(size=G) * 20
        fin = np.isfinite(b)
        want = float((b[fin] - Ug[fin] @ beta).max()) if fin.any() else -np.inf
        got = max_secure(layers, g, G, 0.0, lo, hi, beta, region=region)
        if np.isfinite(want):
            assert got == pytest.approx(want, abs=1e-6)
            seen["finite"] += 1
            whole = max_secure(layers, g, G, 0.0, lo, hi, beta)
            assert whole >= got - 1e-6  # a region only ever lowers the maximum
            seen["tighter"] += whole > got + 1e-3
        else:
            assert got == -np.inf
            seen["none"] += 1
    assert seen["finite"] >= 6 and seen["tighter"] >= 3, seen


def test_hour_groups_hold_in_each_of_their_hours():
    """Every hour is in one group, and its group's region contains the hour's own."""
    from fscuc.milp.embed import hour_polytopes
    from fscuc.milp.uc import build_uc
    system, day = small_system(), small_day(6)
    uc = build_uc(CbcBackend().new_model("groups"), system, day, {"threads": 1})
    polys = hour_polytopes(uc)
    pmin, pmax = np.asarray(system.units.pmin_mw, float), np.asarray(system.units.pmax_mw, float)
    groups = hour_groups(polys, pmin, pmax, 3)
    assert sorted(t for hours, _ in groups for t in hours) == list(range(6))
    for hours, region in groups:
        for t in hours:
            p = polys[t]
            own = Region(region.pmin_mw, region.pmax_mw,
                         p.load_mw - p.wind_hi_mw - p.shed_max_mw, p.load_mw - p.wind_lo_mw)
            assert region.holds_in(own)
    covers = [r.cover_mw for _, r in groups]
    assert covers == sorted(covers) and len(set(covers)) == 3


@pytest.mark.parametrize("criterion", ["every-online-unit", "largest-unit"])
def test_check_without_enumeration_finds_the_embedded_optimum(criterion, monkeypatch):
    """The small system solved as if it had more than 12 units (nothing enumerated): the
    same optimum as the embedded (tight) formulation, every schedule secure by the forward
    pass, certified rows and round cuts exercised."""
    monkeypatch.setattr(branch_check, "MAX_ENUMERATED", 0)
    system, day = small_system(), small_day(4)
    G = system.units.count
    free = solve_uc(system, day, None, {"time_limit_s": 30, "threads": 1}, CbcBackend())
    binding = milps = rounds = 0
    for seed, hidden in ((0, [5]), (1, [5]), (4, [5]), (8, [4, 4]), (10, [4, 4])):
        net = random_net(2 * G, hidden, seed, G)
        y = predicted(net, criterion, day, {"commitment": free.commitment,
                                            "dispatch_mw": free.dispatch_mw,
                                            "wind_used_mw": free.wind_used_mw})
        for q in (0.3, 0.6):
            net.bound = float(np.quantile(y[~np.isnan(y)], q)) + 1e-4
            cfg = {"criterion": criterion, "time_limit_s": 30, "threads": 1,
                   "mip_gap": 1e-6, "stricter_start": False}
            tight = solve_uc(system, day, net, {**cfg, "formulation": "tight"}, CbcBackend())
            chk = solve_uc(system, day, net, {**cfg, "formulation": "check"}, CbcBackend())
            assert (chk.status, tight.status) == ("optimal", "optimal"), (seed, q, chk.message)
            assert chk.info["formulation"] == "check" and chk.exactness_err == 0.0
            assert -1e-6 <= (chk.objective - tight.objective) / tight.objective <= 5e-6
            assert _secure(net, criterion, day, chk)
            binding += chk.objective > free.objective + 1.0
            milps += chk.info["certify_milps"]
            rounds += len(chk.info["check_rounds"])
    assert binding >= 5 and milps > 0 and rounds > 10


def test_repair_from_an_insecure_schedule_keeps_its_units_and_ends_secure():
    """fscuc.milp.start.repair_schedule (a master's schedule that does not polish secure):
    the result is secure by the forward pass, keeps every unit the schedule had online and
    costs at least the schedule's unconstrained optimum."""
    from fscuc.milp.start import insecure_hours, repair_schedule
    system, day = small_system(), small_day(4)
    G = system.units.count
    free = solve_uc(system, day, None, {"time_limit_s": 30, "threads": 1}, CbcBackend())
    sched = {"commitment": free.commitment, "dispatch_mw": free.dispatch_mw,
             "wind_used_mw": free.wind_used_mw, "shed_mw": free.shed_mw}
    repaired = 0
    for seed in (0, 1, 4, 6):
        net = random_net(2 * G, [5], seed, G)
        for criterion in ("every-online-unit", "largest-unit"):
            y = predicted(net, criterion, day, sched)
            net.bound = float(np.quantile(y[~np.isnan(y)], 0.5)) + 1e-4
            cfg = {"criterion": criterion, "threads": 1}
            assert insecure_hours(net, criterion, day, sched).any()
            out = repair_schedule(system, day, net, cfg, CbcBackend(), dict(sched), 20.0)
            if out is None:
                continue
            rep, obj = out
            assert not insecure_hours(net, criterion, day, rep).any()
            assert (rep["commitment"] >= sched["commitment"]).all()
            assert obj >= free.objective - 1e-6
            repaired += 1
    assert repaired >= 4


def test_local_search_keeps_schedules_secure_and_moves_one_unit_off_each(monkeypatch):
    """Beyond 12 units each new incumbent goes through branch_check's local search: what
    comes back is secure by the forward pass, costs no more, and differs from what went in
    by at most the moves kept, each one unit switched off in one hour and at most one
    other switched on (so the online unit-hours drop by at most the moves kept)."""
    monkeypatch.setattr(branch_check, "MAX_ENUMERATED", 0)
    calls = []
    orig = branch_check._Check.improve

    def spy(self, incumbent, budget_s):
        out, kept = orig(self, incumbent, budget_s)
        calls.append((incumbent, out, kept, self.secure(out[0])))
        return out, kept

    monkeypatch.setattr(branch_check._Check, "improve", spy)
    system, day = small_system(), small_day(4)
    G = system.units.count
    free = solve_uc(system, day, None, {"time_limit_s": 30, "threads": 1}, CbcBackend())
    for seed in (0, 1, 4):
        net = random_net(2 * G, [5], seed, G)
        y = predicted(net, "every-online-unit", day, {"commitment": free.commitment,
                                                     "dispatch_mw": free.dispatch_mw,
                                                     "wind_used_mw": free.wind_used_mw})
        net.bound = float(np.quantile(y[~np.isnan(y)], 0.4)) + 1e-4
        sol = solve_uc(system, day, net, {"criterion": "every-online-unit", "threads": 1,
                                          "time_limit_s": 30, "mip_gap": 1e-6}, CbcBackend())
        assert sol.status == "optimal" and _secure(net, "every-online-unit", day, sol)
    assert calls
    for (sched_in, obj_in), (sched_out, obj_out), kept, secure in calls:
        assert secure and obj_out <= obj_in + 1e-6
        drop = sched_in["commitment"].astype(int) - sched_out["commitment"].astype(int)
        assert 0 <= drop.sum() <= kept and np.abs(drop).sum() <= 2 * kept
    assert sum(kept for *_, kept, _ in calls) >= 1, calls


def test_moves_switch_run_ends_off_then_swap_them_for_adjacent_runs():
    u = np.array([[1, 0], [1, 1], [0, 1], [1, 1], [1, 0]], dtype=np.int8)
    moves = list(branch_check._moves(u))
    ends = branch_check._run_ends(u)
    assert moves[:len(ends)] == [(t, g, None) for t, g in ends]
    assert moves[len(ends):] == [(0, 0, 1), (4, 0, 1)]


def test_run_ends_are_the_first_and_last_hour_of_each_online_run():
    u = np.array([[1, 0], [1, 1], [0, 1], [1, 1], [1, 0]], dtype=np.int8)
    assert sorted(branch_check._run_ends(u)) == sorted([(0, 0), (1, 0), (3, 0), (4, 0),
                                                         (1, 1), (3, 1)])

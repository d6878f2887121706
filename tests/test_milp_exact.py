"""Exactness of the embedded networks: the MILP's network output equals the float64 forward
pass of the features that fscuc.system.features computes from the schedule."""
from __future__ import annotations

import numpy as np
import pytest

from fscuc.milp import bounds as bd
from fscuc.milp.build import build, embed_network
from fscuc.milp.envelopes import largest_envelope, secure_envelope
from fscuc.milp.settings import check_uc_settings
from fscuc.milp.solve import solve_uc
from fscuc.system.features import features, largest_unit
from fscuc.types import TIE_TOL_MW, Day, Layer, Network, System, TrainedModel, Units, WindFarms
from fscuc_mip.plugin import CbcBackend, HighsBackend


def small_system(g: int = 4) -> System:
    """Four units, one wind farm, one bus (no lines): fast to solve."""
    one = np.ones(g)
    pmax = np.array([300.0, 250.0, 200.0, 150.0, 120.0, 100.0][:g])
    units = Units(
        name=tuple(f"G{i}" for i in range(g)), bus=np.ones(g, int), mva=pmax * 1.1,
        pmin_mw=0.3 * pmax, pmax_mw=pmax, h_s=4.0 * one, d_pu=one, xd1_pu=0.3 * one,
        gov_r_pu=0.05 * one, gov_t1_s=0.2 * one, gov_t2_s=one, gov_t3_s=5 * one,
        gov_pmax_pu=one, cost_noload_per_h=np.linspace(500, 200, g),
        cost_per_mwh=np.linspace(10, 40, g), cost_startup=np.linspace(3000, 500, g),
        min_up_h=np.array([3, 2, 1, 1, 1, 1][:g]), min_down_h=np.array([2, 2, 1, 1, 1, 1][:g]),
        ramp_mw_per_h=0.5 * pmax, startup_ramp_mw=0.5 * pmax, shutdown_ramp_mw=0.5 * pmax,
        init_on=np.array([True, True, False, False, False, False][:g]),
        init_hours=np.full(g, 5.0), init_p_mw=np.array([200.0, 100.0, 0, 0, 0, 0][:g]))
    wind = WindFarms(("W0",), np.array([1]), np.array([150.0]), np.zeros(1), np.zeros(1))
    net = Network(np.array([1]), 100.0, np.zeros(0, int), np.zeros(0, int), np.zeros(0),
                  np.zeros(0), np.array([1.0]))
    return System("small", 50.0, units, wind, net, 1.0)


def small_day(hours: int = 4) -> Day:
    load = np.array([380.0, 520.0, 640.0, 450.0, 400.0, 560.0][:hours])
    wind = np.array([[60.0], [90.0], [30.0], [120.0], [50.0], [20.0]][:hours])
    return Day(load, wind, "small")


def random_net(n_in: int, hidden: list[int], seed: int, g: int) -> TrainedModel:
    """A random ReLU net with a physically plausible sign pattern (more online units help,
    a larger trip hurts) so that the frequency constraint is satisfiable but binding."""
    rng = np.random.default_rng(seed)
    layers, width = [], n_in
    for i, h in enumerate(hidden):
        w = rng.normal(size=(h, width))
        if i == 0:
            w[:, :g] = np.abs(w[:, :g]) * 0.3
            w[:, g:2 * g] = -np.abs(w[:, g:2 * g]) * 0.004
        layers.append(Layer(w, rng.normal(size=h) * 0.3))
        width = h
    last = rng.normal(size=(1, width)) * 0.2
    if hidden:
        last = np.abs(last)
    else:  # linear model
        last[0, :g], last[0, g:2 * g] = 0.15, -0.002
    layers.append(Layer(last, np.array([49.5])))
    return TrainedModel("random", layers, "nadir_hz", 49.2)


def embedded_uc(system, day, net, criterion: str, tighten: bool):
    """The UC of ``day`` with every copy of ``net`` embedded (tight, no presolve), for tests
    that fix a schedule and read the copies; returns ``(uc, embedding, backend)``."""
    cfg = check_uc_settings({"criterion": criterion, "bound_tightening": tighten,
                             "min_up_down": False, "ramps": False, "root_lp": False})
    be = HighsBackend()
    uc, _, _ = build(system, day, None, cfg, be)
    return uc, embed_network(uc, net, criterion, "tight", tighten, presolve=False), be


def solve_fixed(uc, be, u: np.ndarray, p: np.ndarray) -> None:
    """Fix the commitment and dispatch of ``uc`` to ``u``, ``p`` and solve what is left."""
    T, G = u.shape
    for t in range(T):
        for g in range(G):
            uc.u[t][g].lb = uc.u[t][g].ub = float(u[t, g])
            uc.p[t][g].lb = uc.p[t][g].ub = float(p[t, g])
    res = be.optimize(uc.model, time_limit_s=20, mip_gap=0.0, threads=1)
    assert res["status"] == "optimal", res


@pytest.mark.parametrize("seed", range(6))
def test_network_with_fixed_inputs_equals_forward(seed):
    """Property: with the schedule fixed, the MILP network output is the forward pass."""
    rng = np.random.default_rng(100 + seed)
    system, day = small_system(), small_day(4)
    G, T = system.units.count, day.hours
    hidden = [[3], [6], [4, 3], [5, 4, 2], [8], []][seed]
    net = random_net(2 * G, hidden, seed, G)
    net.bound = -1e9  # keep every copy: we test the encoding, not the constraint
    criterion = ["largest-unit", "every-online-unit"][seed % 2]
    uc, emb, be = embedded_uc(system, day, net, criterion, tighten=seed % 3 != 0)
    # A random feasible schedule: two to four units on, dispatch split within limits.
    u = np.zeros((T, G), np.int8)
    p = np.zeros((T, G))
    for t in range(T):
        while True:
            on = rng.random(G) < 0.7
            on[:2] |= uc.forced[t, :2] > 0
            lo = (system.units.pmin_mw * on).sum()
            hi = (system.units.pmax_mw * on).sum()
            thermal = day.load_mw[t] - day.wind_mw[t, 0]
            if on.any() and lo <= thermal <= hi and not (on & (uc.forced[t] < 0)).any():
                break
        share = (thermal - lo) / max(hi - lo, 1e-9)
        p[t] = np.where(on, system.units.pmin_mw + share * (system.units.pmax_mw
                                                            - system.units.pmin_mw), 0)
        u[t] = on
    solve_fixed(uc, be, u, p)
    active = 0
    for copy in emb.copies:
        t, g = copy.key
        x = features(u[t:t + 1], p[t:t + 1], np.array([g]))
        if copy.gate.x > 0.5:  # active: the copy evaluates the schedule's own features
            active += 1
            if criterion == "largest-unit":
                assert g == largest_unit(u[t:t + 1], p[t:t + 1])[0]
        else:  # inactive: a stand-in input (unit g on, its slot where the solver put it)
            x[0, g], x[0, G + g] = 1.0, copy.slot.x
        assert abs(copy.output.x - net.forward(x)[0]) <= 1e-6
    # one active copy per hour (largest unit) or per online unit, and no copy missing
    assert active == (T if criterion == "largest-unit" else int(u.sum()))
    assert len(emb.copies) == T * G - int((uc.forced < 0).sum())


def test_lagrangian_bound_matches_lp():
    """The closed-form LP bound (bounds.lp_max) equals scipy's LP optimum."""
    from scipy.optimize import linprog
    rng = np.random.default_rng(3)
    G = 5
    for _ in range(30):
        pmin = rng.uniform(0, 100, G)
        pmax = pmin + rng.uniform(10, 300, G)
        allowed = np.ones((G, 3), bool)
        allowed[0] = [False, True, True]
        poly = bd.HourPolytope(float(rng.uniform(200, 900)), 0.0, 150.0, 0.0, pmin, pmax,
                               allowed)
        if not poly.feasible():
            continue
        cu, dp = rng.normal(size=(1, G)), rng.normal(size=(1, G)) * 0.01
        got = bd.lp_max(poly, cu, dp, np.array([0.003]), np.zeros(1))[0]
        a_ub, b_ub = [], []
        for g in range(G):
            r = np.zeros(2 * G + 1); r[G + g], r[g] = -1, pmin[g]; a_ub.append(r); b_ub.append(0)
            r = np.zeros(2 * G + 1); r[G + g], r[g] = 1, -pmax[g]; a_ub.append(r); b_ub.append(0)
        a_eq = [np.r_[np.zeros(G), np.ones(G), 1.0]]
        bnds = [(1, 1)] + [(0, 1)] * (G - 1) + [(0, None)] * G + [(0, 150)]
        ref = linprog(-np.r_[cu[0], dp[0], 0.003], A_ub=a_ub, b_ub=b_ub, A_eq=a_eq,
                      b_eq=[poly.load_mw], bounds=bnds)
        assert ref.status == 0
        assert abs(-ref.fun - got) < 1e-7


@pytest.mark.parametrize("formulation", ["tight", "check"])
@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_full_solve_is_exact_and_secure(criterion, formulation):
    system, day = small_system(), small_day(5)
    net = random_net(2 * system.units.count, [6], 7, system.units.count)
    sol = solve_uc(system, day, net, {"criterion": criterion, "time_limit_s": 20,
                                      "threads": 1, "formulation": formulation},
                   HighsBackend())
    assert sol.info["formulation"] == formulation
    assert sol.status in ("optimal", "feasible"), sol.message
    assert sol.exactness_err is not None and sol.exactness_err <= 1e-6
    pn = sol.predicted_nadir
    worst = np.nanmin(pn, axis=1) if pn.ndim == 2 else pn
    assert np.all(worst >= net.bound)  # secure per the float64 forward pass, no tolerance
    assert sol.neurons_total == 6 * day.hours * 4  # one copy per hour and unit


def _tie_model(formulation: str, p1: float, p2: float | None, backend):
    """Hour 2 (load 640 MW) with only G1 and G2 online; other hours unconstrained."""
    system, day = small_system(), small_day(4)
    G, T, h = system.units.count, day.hours, 2
    # A score that only looks at which slot is used: G2 tripping is fine, G1 is not.
    w = np.zeros((1, 2 * G))
    w[0, G + 1], w[0, G + 2] = -1.0, 1.0
    net = TrainedModel("tie", [Layer(w, np.array([0.0]))], "score", -1e-3)
    cfg = check_uc_settings({"formulation": formulation, "min_up_down": False, "ramps": False,
                             "root_lp": False, "bound_tightening": False})
    uc, emb, _ = build(system, day, net, cfg, backend)
    for g in range(G):
        uc.u[h][g].lb = uc.u[h][g].ub = float(g in (1, 2))
    uc.p[h][1].lb = uc.p[h][1].ub = p1
    if p2 is not None:
        uc.p[h][2].lb = uc.p[h][2].ub = p2
    for t in range(T):  # paper: one freq_t row per hour; tight: freq_t_g per unit copy
        if t != h:
            for name in [f"freq_{t}"] + [f"freq_{t}_{g}" for g in range(G)]:
                row = uc.model.constr_by_name(name)
                if row is not None:
                    uc.model.remove(row)
    return uc, emb, net, h


def test_tie_is_encoded_by_the_rule():
    """Two units tied at the largest output: the MILP must pick the lower index, as
    features() does, and must not be able to pick the other one."""
    be = HighsBackend()
    uc, emb, net, h = _tie_model("tight", 200.0, 200.0, be)
    res = be.optimize(uc.model, time_limit_s=10, mip_gap=0, threads=1)
    assert res["status"] == "infeasible"  # cannot claim G2 is the largest
    assert largest_unit(np.array([[0, 1, 1, 0]]), np.array([[0, 200.0, 200.0, 0]]))[0] == 1
    # G2 allowed up to its Pmax (200) and G1 just below the band: G2 is strictly largest.
    uc, emb, net, h = _tie_model("tight", 200.0 - 2 * TIE_TOL_MW, None, be)
    res = be.optimize(uc.model, time_limit_s=10, mip_gap=0, threads=1)
    assert res["status"] == "optimal"
    p = np.array([[0, uc.p[h][1].x, uc.p[h][2].x, 0]])
    x = features(np.array([[0, 1, 1, 0]]), p)
    assert largest_unit(np.array([[0, 1, 1, 0]]), p)[0] == 2
    copy = next(c for c in emb.copies if c.key == (h, 2))
    assert copy.gate.x > 0.5
    assert abs(copy.output.x - net.forward(x)[0]) < 1e-6


def test_paper_formulation_can_exploit_ties():
    """The published encoding (eq. 7c) lets the optimiser pick a favourable tied unit; the
    forward pass of the accepted schedule is then below the bound."""
    be = CbcBackend()
    uc, emb, net, h = _tie_model("paper", 200.0, 200.0, be)
    res = be.optimize(uc.model, time_limit_s=10, mip_gap=0, threads=1)
    assert res["status"] == "optimal"  # accepted, though features() says G1 trips
    x = features(np.array([[0, 1, 1, 0]]), np.array([[0, 200.0, 200.0, 0]]))
    assert net.forward(x)[0] < net.bound
    copy = next(c for c in emb.copies if c.key == (h,))
    assert abs(copy.output.x - net.forward(x)[0]) > 100  # the MILP used the slot of G2


@pytest.mark.parametrize("seed", range(3))
def test_envelope_cuts_keep_every_secure_point(seed):
    """The commitment cuts (bounds.secure_envelope / largest_envelope) are valid: no secure
    (commitment, output) point of the hour, found by brute force, violates them."""
    import itertools
    rng = np.random.default_rng(seed)
    system, day = small_system(), small_day(4)
    un, G = system.units, system.units.count
    net = random_net(2 * G, [5], 20 + seed, G)
    cfg = check_uc_settings({"min_up_down": False, "ramps": False})
    uc, _, _ = build(system, day, None, cfg, HighsBackend())
    from fscuc.milp import embed as em
    poly = em.hour_polytopes(uc)[2]
    need = net.bound + em.FEAS_EPS_HZ
    thermal = day.load_mw[2] - np.linspace(0, day.wind_mw[2, 0], 5)
    for g in range(G):
        env = secure_envelope(net.layers, poly.with_status(g, True), g, False, need)
        if env is None:
            continue
        alpha, beta, _ = env
        for bits in itertools.product([0, 1], repeat=G):
            u = np.array(bits)
            if not u[g] or (uc.forced[2] > 0)[u == 0].any():
                continue
            for p_g in np.linspace(un.pmin_mw[g], un.pmax_mw[g], 41):
                x = np.zeros(2 * G)
                x[:G], x[G + g] = u, p_g
                rest_lo = (un.pmin_mw * u).sum() - un.pmin_mw[g]
                rest_hi = (un.pmax_mw * u).sum() - un.pmax_mw[g]
                fits = np.any((thermal - p_g >= rest_lo - 1e-9)
                              & (thermal - p_g <= rest_hi + poly.shed_max_mw + 1e-9))
                if fits and net.forward(x) >= need:
                    assert p_g <= alpha + beta @ u + 1e-6, (g, bits, p_g)
    top = largest_envelope(net.layers, poly, False, need, em.TIE_BELOW)
    if top is not None:
        alpha, beta, _ = top
        for _ in range(300):  # random dispatches of random commitments
            u = (rng.random(G) < 0.6).astype(int)
            u[uc.forced[2] > 0] = 1
            if not u.any():
                continue
            p = np.where(u > 0, rng.uniform(un.pmin_mw, un.pmax_mw), 0.0)
            lo = poly.load_mw - poly.wind_hi_mw - poly.shed_max_mw
            if not lo <= p.sum() <= poly.load_mw - poly.wind_lo_mw:
                continue  # no wind/shed level balances this dispatch
            x = features(u[None], p[None])[0]
            if net.forward(x) >= need:
                assert p.max() <= alpha + beta @ u + 1e-6


@pytest.mark.parametrize("formulation", ["tight", "paper"])
def test_embedded_bound_is_floored_by_case_a_and_stays_valid(formulation):
    """A solve stopped early reports at least case (a)'s bound from its heuristic start
    (case (a) relaxes every constrained UC), and never more than the proven optimum."""
    system, day = small_system(), small_day(5)
    net = random_net(2 * system.units.count, [6], 7, system.units.count)
    cfg = {"criterion": "largest-unit", "threads": 1, "formulation": formulation}
    best = solve_uc(system, day, net, dict(cfg, time_limit_s=30, mip_gap=0.0), HighsBackend())
    plain = solve_uc(system, day, None, dict(cfg, time_limit_s=30, mip_gap=0.0),
                     HighsBackend())
    assert best.status == "optimal" and plain.status == "optimal"
    base = best.info["base_bound"]
    assert base is not None and base <= plain.objective + 1e-6
    assert best.best_bound >= base - 1e-6
    assert best.best_bound <= best.objective + 1e-6

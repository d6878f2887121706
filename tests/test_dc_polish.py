"""The linearised polish of free-shape networks (fscuc.milp.dc_polish): the linearisation
never overstates the network, is exact at its point, and the repair built on it returns
schedules the forward pass calls secure, never cheaper than the exact MILP's."""
from __future__ import annotations

import time

import numpy as np
import pytest

from fscuc.milp import dc_polish
from fscuc.milp.embed import FEAS_EPS_HZ
from fscuc.milp.repair import SLACK_PRICE_PER_HZ, _dispatch_at, repair, soft_polish
from fscuc.milp.settings import check_uc_settings
from fscuc.milp.solve import solve_uc
from fscuc.milp.trips import insecure, trips
from fscuc.milp.uc import forced_status
from fscuc.system.features import features
from fscuc.types import Layer, TrainedModel
from fscuc_mip.plugin import CbcBackend
from test_headroom import headroom_net
from test_milp_exact import small_day, small_system


def _random_features(rng, system, day, n):
    G = system.units.count
    u = rng.integers(0, 2, size=(n, G))
    pmin, pmax = np.asarray(system.units.pmin_mw), np.asarray(system.units.pmax_mw)
    p = u * rng.uniform(pmin, pmax, size=(n, G))
    load = rng.uniform(day.load_mw.min(), day.load_mw.max(), size=n)
    return features(u, p, rng.integers(0, G, size=n), feature_set="headroom", load_mw=load,
                    pmax_mw=pmax)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_linearisation_never_overstates_and_is_exact_at_its_point(seed):
    rng = np.random.default_rng(seed)
    system, day = small_system(), small_day(6)
    net = headroom_net(system.units.count, [12], seed)
    net.layers[1].weight[0, ::2] = np.abs(net.layers[1].weight[0, ::2])  # both signs
    net.layers[1].weight[0, 1::2] = -np.abs(net.layers[1].weight[0, 1::2])
    box = dc_polish.feature_box(system, day, "headroom")
    x = _random_features(rng, system, day, 400)
    assert (x >= box[0]).all() and (x <= box[1] + 1e-9).all()
    y = net.forward(x)
    z = x @ net.layers[0].weight.T + net.layers[0].bias
    for i in range(5):
        lin = dc_polish.linearised(net, z[i] > 0, *box)
        assert lin.forward(x[i]) == pytest.approx(y[i], abs=1e-9)  # tight at its point
        assert (lin.forward(x) <= y + 1e-9).all()  # below everywhere
        assert (lin.forward(x) < y - 1e-6).any()  # and not the network itself
    # a pattern chosen at random is still below everywhere (the bound needs no point)
    lin = dc_polish.linearised(net, rng.random(12) < 0.5, *box)
    assert (lin.forward(x) <= y + 1e-9).all()


def free_physical_net(G: int, seed: int = 5) -> TrainedModel:
    """Units online help, a larger trip hurts, headroom helps, and a positive-weight neuron
    on the dispatch: not concave in the dispatch, so its exact polish needs binaries."""
    rng = np.random.default_rng(seed)
    w1 = np.zeros((5, 3 * G + 1))
    w1[:2, :G] = rng.uniform(0.1, 0.4, size=(2, G))
    w1[2:4, :G] = -rng.uniform(0.1, 0.4, size=(2, G))
    w1[2:4, G:2 * G] = rng.uniform(0.002, 0.006, size=(2, G))
    w1[2:4, 2 * G:3 * G] = -rng.uniform(0.001, 0.003, size=(2, G))
    w1[4, 2 * G:3 * G] = rng.uniform(0.002, 0.004, size=G)  # headroom, convex
    return TrainedModel("free", [Layer(w1, np.array([0.0, 0.0, 0.2, 0.1, -0.15])),
                                 Layer(np.array([[0.3, 0.2, -0.8, -0.6, 0.5]]),
                                       np.array([49.3]))],
                        "nadir_hz", 49.2, feature_set="headroom", info={"shape": "free"})


def _case_a(system, day, criterion):
    cfg = check_uc_settings({"time_limit_s": 30, "criterion": criterion})
    free = solve_uc(system, day, None, cfg, CbcBackend())
    sched = {"commitment": free.commitment, "dispatch_mw": free.dispatch_mw,
             "wind_used_mw": free.wind_used_mw, "shed_mw": free.shed_mw}
    return cfg, free, sched


@pytest.mark.parametrize("quantile", [0.3, 0.6])
def test_the_linearised_polish_is_secure_and_never_beats_the_exact_polish(quantile):
    system, day = small_system(), small_day(6)
    G = system.units.count
    net = free_physical_net(G)
    assert dc_polish.applies(net)
    cfg, free, sched = _case_a(system, day, "every-online-unit")
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), quantile))
    u = np.rint(free.commitment).astype(np.int8)
    u[:, :2] = 1  # more units online than case (a): room to secure
    u = np.where(forced_status(system, day.hours, True) < 0, 0, u).astype(np.int8)
    lin = soft_polish(system, day, net, cfg, CbcBackend(), u, None, 30, point=sched)
    exact = _dispatch_at(system, day, net, cfg, CbcBackend(), u, None, 30, frozenset(),
                         frozenset(), None)
    assert lin is not None and exact is not None
    sched_l, fuel_l, short_l = lin
    # the returned shortfall is the forward pass's, trip by trip
    need = np.full(day.hours, net.bound)
    assert short_l == pytest.approx(dc_polish.shortfall(
        net, system, day, sched_l, need, trips(sched_l, "every-online-unit")), abs=1e-9)
    # a restriction of the exact model: its penalised cost is never below the exact optimum
    # (whose shortfall is measured to the bound plus the rows' feasibility margin)
    eps = SLACK_PRICE_PER_HZ * FEAS_EPS_HZ * day.hours
    assert fuel_l + SLACK_PRICE_PER_HZ * short_l.sum() >= \
        exact[1] + SLACK_PRICE_PER_HZ * exact[2].sum() - eps - 1e-3
    if short_l.max() == 0:
        assert not insecure(net, system, day, sched_l, "every-online-unit")


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_the_repair_secures_a_free_network_with_linearised_polishes(criterion, monkeypatch):
    system, day = small_system(), small_day(6)
    net = free_physical_net(system.units.count)
    cfg, free, sched = _case_a(system, day, criterion)
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.4))
    assert insecure(net, system, day, sched, criterion)
    calls = []
    real = dc_polish.polish

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)
    monkeypatch.setattr(dc_polish, "polish", counting)
    rep = repair(system, day, net, cfg, CbcBackend(), sched, None, time.perf_counter() + 30,
                 forced_status(system, day.hours, True))
    assert calls  # the linearised path ran
    assert rep is not None
    fixed, objective = rep
    assert not insecure(net, system, day, fixed, criterion)
    assert (fixed["commitment"] >= free.commitment).all()
    assert objective >= free.objective - 1e-6

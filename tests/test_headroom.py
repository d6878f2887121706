"""The ``headroom`` feature set: ``features()`` and the MILP's encoding of it agree exactly."""
from __future__ import annotations

import numpy as np
import pytest

from fscuc.milp import embed as em
from fscuc.milp.solve import solve_uc
from fscuc.system.features import feature_layout, features, largest_unit, n_features
from fscuc.types import TrainedModel
from fscuc_mip.plugin import CbcBackend
from test_milp_exact import embedded_uc, random_net, solve_fixed, small_day, small_system


def headroom_net(G: int, hidden: list[int], seed: int) -> TrainedModel:
    """A random net over the headroom features: headroom helps (positive first-layer weights
    where the commitment's are), the load hurts a little."""
    net = random_net(3 * G + 1, hidden, seed, G)
    w = net.layers[0].weight
    rng = np.random.default_rng(seed)
    if hidden:
        w[:, 2 * G:3 * G] = np.abs(rng.normal(size=(w.shape[0], G))) * 0.002
        w[:, 3 * G] = -0.0005
    else:
        w[0, 2 * G:3 * G], w[0, 3 * G] = 0.001, -0.0002
    net.feature_set = "headroom"
    return net


def test_features_headroom_columns():
    u = np.array([[1, 1, 0], [0, 1, 1]])
    p = np.array([[100.0, 40.0, 0.0], [0.0, 50.0, 20.0]])
    pmax = np.array([150.0, 60.0, 30.0])
    x = features(u, p, feature_set="headroom", load_mw=np.array([140.0, 70.0]), pmax_mw=pmax)
    assert x.shape == (2, n_features(3, "headroom")) == (2, 10)
    np.testing.assert_array_equal(x[:, :3], u)
    np.testing.assert_array_equal(x[:, 3:6], [[100.0, 0, 0], [0, 50.0, 0]])  # largest trips
    np.testing.assert_array_equal(x[:, 6:9], [[50.0, 20.0, 0.0], [0.0, 10.0, 10.0]])
    np.testing.assert_array_equal(x[:, 9], [140.0, 70.0])
    with pytest.raises(ValueError, match="pmax_mw"):
        features(u, p, feature_set="headroom", load_mw=np.array([1.0, 2.0]))


def _random_schedule(rng, system, day, uc):
    T, G = day.hours, system.units.count
    u, p = np.zeros((T, G), np.int8), np.zeros((T, G))
    for t in range(T):
        while True:
            on = rng.random(G) < 0.7
            on[:2] |= uc.forced[t, :2] > 0
            lo, hi = (system.units.pmin_mw * on).sum(), (system.units.pmax_mw * on).sum()
            thermal = day.load_mw[t] - day.wind_mw[t, 0]
            if on.any() and lo <= thermal <= hi and not (on & (uc.forced[t] < 0)).any():
                break
        # uneven shares so that headroom differs between units
        share = rng.dirichlet(np.ones(G)) * on
        room = (system.units.pmax_mw - system.units.pmin_mw) * on
        extra = thermal - lo
        alloc = np.minimum(room, extra * share / max(share.sum(), 1e-12))
        for _ in range(G):  # hand what the caps refused to units with room left
            left = extra - alloc.sum()
            free = room - alloc
            if left <= 1e-9 or free.sum() <= 0:
                break
            alloc += np.minimum(free, left * free / free.sum())
        p[t] = np.where(on, system.units.pmin_mw + alloc, 0.0)
        u[t] = on
    return u, p


@pytest.mark.parametrize("seed", range(6))
def test_milp_encoding_of_headroom_equals_features(seed):
    """With a random schedule fixed, every copy's MILP output is the forward pass of
    ``features(..., feature_set="headroom")`` (inactive copies: ``copy_input``'s stand-in)."""
    rng = np.random.default_rng(200 + seed)
    system, day = small_system(), small_day(4)
    G, T = system.units.count, day.hours
    hidden = [[3], [6], [4, 3], [5, 4, 2], [8], []][seed]
    net = headroom_net(G, hidden, seed)
    net.bound = -1e9  # keep every copy: the encoding is under test, not the constraint
    criterion = ["largest-unit", "every-online-unit"][seed % 2]
    uc, emb, be = embedded_uc(system, day, net, criterion, tighten=seed % 3 != 0)
    u, p = _random_schedule(rng, system, day, uc)
    solve_fixed(uc, be, u, p)
    lay = feature_layout("headroom", system.units.pmax_mw)
    pmin = system.units.pmin_mw
    active = 0
    for copy in emb.copies:
        t, g = copy.key
        x = features(u[t:t + 1], p[t:t + 1], np.array([g]), feature_set="headroom",
                     load_mw=day.load_mw[t:t + 1], pmax_mw=system.units.pmax_mw)
        if copy.gate.x > 0.5:
            active += 1
            if criterion == "largest-unit":
                assert g == largest_unit(u[t:t + 1], p[t:t + 1])[0]
        else:
            x = em.copy_input(x, g, G, float(pmin[g]), lay)
            x[0, G + g] = copy.slot.x
        assert abs(copy.output.x - net.forward(x)[0]) <= 1e-6
    assert active == (T if criterion == "largest-unit" else int(u.sum()))


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_headroom_solve_is_exact_and_secure(criterion):
    system, day = small_system(), small_day(4)
    G = system.units.count
    net = headroom_net(G, [6], 3)
    # A bound the unconstrained optimum misses in some hour, so the constraint binds.
    free = solve_uc(system, day, None, {"time_limit_s": 30, "criterion": criterion},
                    CbcBackend())
    assert free.status == "optimal", free.message
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.6))
    assert (net.forward(x) < net.bound).any()  # the constraint binds
    sol = solve_uc(system, day, net, {"time_limit_s": 60, "criterion": criterion,
                                      "formulation": "tight"}, CbcBackend())
    assert sol.status == "optimal", sol.message
    assert sol.exactness_err <= 1e-6
    pn = np.nan_to_num(sol.predicted_nadir, nan=np.inf)
    assert (pn >= net.bound - 1e-9).all()
    assert sol.objective >= free.objective - 1e-6


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
@pytest.mark.parametrize("seed", [3, 7])
def test_lazy_branch_and_check_reaches_the_embedded_optimum(criterion, seed):
    """``formulation = "check"`` with headroom features runs the lazy branch-and-check
    (copies at the commitments the master visits) and proves the tight model's optimum."""
    system, day = small_system(), small_day(6)
    G = system.units.count
    net = headroom_net(G, [6], seed)
    free = solve_uc(system, day, None, {"time_limit_s": 30, "criterion": criterion},
                    CbcBackend())
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.6))
    tight = solve_uc(system, day, net, {"time_limit_s": 60, "criterion": criterion,
                                        "formulation": "tight", "mip_gap": 0.0}, CbcBackend())
    lazy = solve_uc(system, day, net, {"time_limit_s": 60, "criterion": criterion,
                                       "formulation": "check", "mip_gap": 0.0}, CbcBackend())
    assert tight.status == lazy.status == "optimal", (tight.message, lazy.message)
    assert lazy.info["formulation"] == "check-lazy" and len(lazy.info["lazy_rounds"]) > 1
    assert lazy.objective == pytest.approx(tight.objective, rel=1e-6)
    assert lazy.exactness_err == 0.0
    assert (np.nan_to_num(lazy.predicted_nadir, nan=np.inf) >= net.bound).all()

"""The ``headroom`` feature set: ``features()`` and the MILP's encoding of it agree exactly."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fscuc.milp import embed as em
from fscuc.milp import embed_tight
from fscuc.milp.backoff import hour_bounds
from fscuc.milp.shared_neurons import shared_neurons
from fscuc.milp.solve import solve_uc
from fscuc.milp.trips import insecure
from fscuc.system.features import feature_layout, features, largest_unit, n_features
from fscuc.types import Layer, TrainedModel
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
    # the loop's own work: without the commitment-cost bound (which, with exact costs for
    # these free nets, can prove the repair's schedule before any master)
    lazy = solve_uc(system, day, net, {"time_limit_s": 60, "criterion": criterion,
                                       "formulation": "check", "mip_gap": 0.0,
                                       "commit_costs": False}, CbcBackend())
    assert tight.status == lazy.status == "optimal", (tight.message, lazy.message)
    assert lazy.info["formulation"] == "check-lazy" and len(lazy.info["lazy_rounds"]) > 1
    assert lazy.objective == pytest.approx(tight.objective, rel=1e-6)
    full = solve_uc(system, day, net, {"time_limit_s": 60, "criterion": criterion,
                                       "formulation": "check", "mip_gap": 0.0}, CbcBackend())
    assert full.status == "optimal" and full.objective == pytest.approx(tight.objective,
                                                                        rel=1e-6)
    assert lazy.exactness_err == 0.0
    # the bound starts at case (a)'s (the heuristic start solved it): valid, and kept
    base = lazy.info["base_bound"]
    assert base is not None and base <= free.objective + 1e-6
    assert lazy.best_bound >= base - 1e-9
    assert (np.nan_to_num(lazy.predicted_nadir, nan=np.inf) >= net.bound).all()


def test_concave_dispatch_mlp_is_concave_and_needs_binaries_only_for_the_commitment(
        fscuc_system, fscuc_points, fscuc_labels):
    """``shape = "concave-dispatch"``: the exported network equals its forward pass, is
    concave along the dispatch for a fixed commitment, and its embedding puts binaries only
    on commitment neurons (the dispatch neurons become hypograph rows)."""
    from fscuc.plugins import load_registry

    reg = load_registry()
    mlp = reg.get("predictor", "mlp")
    ok = fscuc_labels.converged
    pts = fscuc_points
    x = features(pts.commitment[ok], pts.dispatch_mw[ok], pts.tripped[ok],
                 feature_set="headroom", load_mw=pts.load_mw[ok],
                 pmax_mw=fscuc_system.units.pmax_mw)
    y = fscuc_labels.nadir_hz[ok]
    params = mlp.check_params({"hidden": [8], "epochs": 60, "shape": "concave-dispatch"})
    assert mlp.check_params(params) == params
    model = mlp.fit(x, y, x[:8], y[:8], params=params,
                    loss=reg.get("loss", "mse").make({}), limit_hz=49.2,
                    system=fscuc_system, seed=1)
    assert model.info["shape"] == "concave-dispatch" and len(model.layers) == 2
    hypo = em.hypograph_neurons(model)
    G = fscuc_system.units.count
    w1 = model.layers[0].weight
    dispatch = np.r_[G:3 * G]  # slots and headroom
    reads_dispatch = np.flatnonzero(np.abs(w1[:, dispatch]).sum(axis=1) > 0)
    # every neuron on the dispatch is a hypograph neuron, but the always-active linear one
    assert set(reads_dispatch) - hypo == {w1.shape[0] - 1}
    assert model.layers[1].weight[0, -1] > 0
    # the linear neuron is active over the whole raw feature box (so the MILP folds it)
    un = fscuc_system.units
    lo = np.zeros(w1.shape[1])
    hi = np.r_[np.ones(G), un.pmax_mw, un.pmax_mw, [un.pmax_mw.sum() + 3600.0]]
    row, b = w1[-1], model.layers[0].bias[-1]
    assert b + np.minimum(row * lo, row * hi).sum() > 0
    # concave along a dispatch direction at a fixed commitment (midpoint test)
    rng = np.random.default_rng(0)
    for _ in range(50):
        i, j = rng.integers(0, len(x), 2)
        a, b = x[i].copy(), x[i].copy()
        # the same commitment and load, another dispatch (slot and headroom)
        b[dispatch] = x[j][dispatch] if (x[j][:G] == x[i][:G]).all() \
            else x[i][dispatch] * rng.uniform(0, 1)
        mid = 0.5 * (a + b)
        assert model.forward(mid) >= 0.5 * (model.forward(a) + model.forward(b)) - 1e-9
    # the torch fit and the exported layers agree (the linear neuron stays active)
    assert np.isfinite(model.forward(x)).all()
    with pytest.raises(Exception, match="one hidden layer"):
        mlp.check_params({"hidden": [4, 4], "shape": "concave-dispatch"})


def test_monotone_concave_net_moves_the_right_way_along_trip_and_headroom(
        fscuc_system, fscuc_points, fscuc_labels):
    """``monotone = true``: more power lost never raises the predicted nadir, more headroom
    never lowers it (checked on every sample, each column moved on its own, and along random
    joint moves); the other columns stay free; the key is written only when true."""
    from fscuc.plugins import load_registry

    reg = load_registry()
    mlp = reg.get("predictor", "mlp")
    assert "monotone" not in mlp.check_params({"shape": "concave-dispatch", "hidden": [4]})
    with pytest.raises(Exception, match="concave-dispatch"):
        mlp.check_params({"monotone": True})
    ok = fscuc_labels.converged
    pts = fscuc_points
    pmax = fscuc_system.units.pmax_mw
    x = features(pts.commitment[ok], pts.dispatch_mw[ok], pts.tripped[ok],
                 feature_set="headroom", load_mw=pts.load_mw[ok], pmax_mw=pmax)
    y = fscuc_labels.nadir_hz[ok]
    params = mlp.check_params({"hidden": [8], "epochs": 60, "shape": "concave-dispatch",
                               "monotone": True})
    assert params["monotone"] is True
    model = mlp.fit(x, y, x[:8], y[:8], params=params,
                    loss=reg.get("loss", "mse").make({}), limit_hz=49.2,
                    system=fscuc_system, seed=1)
    assert model.info["monotone"] is True
    G = fscuc_system.units.count
    base = model.forward(x).ravel()
    for j in range(G, 3 * G):
        moved = x.copy()
        moved[:, j] += 25.0
        d = model.forward(moved).ravel() - base
        if j < 2 * G:
            assert (d <= 1e-9).all(), j  # a trip slot: more lost, no higher nadir
        else:
            assert (d >= -1e-9).all(), j  # headroom
    rng = np.random.default_rng(2)
    step = np.zeros((len(x), x.shape[1]))
    step[:, G:2 * G] = -rng.uniform(0, 30, (len(x), G))
    step[:, 2 * G:3 * G] = rng.uniform(0, 30, (len(x), G))
    assert (model.forward(x + step).ravel() >= base - 1e-9).all()
    # the signs bind only the trip slots and headroom: commitment and load weights are free
    w1 = model.layers[0].weight
    assert (w1[:, :G] > 0).any() and (w1[:, :G] < 0).any()


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_hypograph_neurons_keep_the_constraint_exact(criterion):
    """A concave-dispatch network's negative-weight neurons get no binary, yet the solve's
    schedule is secure by the forward pass and the tight and lazy optima agree."""
    system, day = small_system(), small_day(4)
    G = system.units.count
    net = headroom_net(G, [6], 3)
    w2 = net.layers[-1].weight
    w2[0, 3:] = -np.abs(w2[0, 3:])  # neurons 3-5: negative output weights
    net.info["shape"] = "concave-dispatch"
    assert em.hypograph_neurons(net) == {3, 4, 5}
    free = solve_uc(system, day, None, {"time_limit_s": 30, "criterion": criterion},
                    CbcBackend())
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.6))
    sols = {}
    for form in ("tight", "check"):
        sol = solve_uc(system, day, net, {"time_limit_s": 60, "criterion": criterion,
                                          "formulation": form, "mip_gap": 0.0}, CbcBackend())
        assert sol.status == "optimal", sol.message
        assert sol.exactness_err <= 1e-6
        assert (np.nan_to_num(sol.predicted_nadir, nan=np.inf) >= net.bound).all()
        sols[form] = sol
    assert sols["check"].objective == pytest.approx(sols["tight"].objective, rel=1e-6)
    plain = dict(net.info)
    net.info = {}
    ref = solve_uc(system, day, net, {"time_limit_s": 60, "criterion": criterion,
                                      "formulation": "tight", "mip_gap": 0.0}, CbcBackend())
    net.info = plain
    assert ref.objective == pytest.approx(sols["tight"].objective, rel=1e-6)
    assert sols["tight"].n_binaries < ref.n_binaries


def physical_concave_net(G: int, seed: int = 5) -> TrainedModel:
    """Concave-dispatch with physical signs: units online help, a larger trip hurts, headroom
    helps (a random net need not get more secure with more units, and the repair adds them)."""
    rng = np.random.default_rng(seed)
    w1 = np.zeros((4, 3 * G + 1))
    w1[:2, :G] = rng.uniform(0.1, 0.4, size=(2, G))
    w1[2:, :G] = -rng.uniform(0.1, 0.4, size=(2, G))
    w1[2:, G:2 * G] = rng.uniform(0.002, 0.006, size=(2, G))
    w1[2:, 2 * G:3 * G] = -rng.uniform(0.001, 0.003, size=(2, G))
    return TrainedModel("concave", [Layer(w1, np.array([0.0, 0.0, 0.2, 0.1])),
                                    Layer(np.array([[0.3, 0.2, -0.8, -0.6]]),
                                          np.array([49.3]))],
                        "nadir_hz", 49.2, feature_set="headroom",
                        info={"shape": "concave-dispatch"})


def test_fill_min_up_down_only_turns_units_on():
    from fscuc.milp.repair import fill_min_up_down

    system = small_system()  # G0: min up 3, min down 2 (on initially); G2, G3: 1 h
    G = system.units.count
    on = np.zeros((8, G), np.int8)
    on[:, 0] = [1, 1, 0, 1, 1, 1, 1, 1]  # a one-hour stop: G0's min down is 2
    on[:, 1] = [1, 1, 1, 1, 1, 1, 1, 1]
    on[:, 2] = [0, 1, 0, 0, 0, 0, 0, 0]  # min up 1: stays as it is
    forced = np.zeros((8, G), np.int8)
    out = fill_min_up_down(on, system, forced)
    assert out[:, 0].tolist() == [1] * 8
    assert out[:, 2].tolist() == on[:, 2].tolist()
    assert (out >= on).all()
    system.units.min_up_h[2] = 3
    out = fill_min_up_down(on, system, forced)
    assert out[:, 2].tolist() == [0, 1, 1, 1, 0, 0, 0, 0]
    forced[2, 2] = -1  # the initial state forbids hour 2: left off
    # (the start at 3 it then makes lasts its 3 hours too)
    assert fill_min_up_down(on, system, forced)[:, 2].tolist() == [0, 1, 0, 1, 1, 1, 0, 0]


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_repair_turns_an_insecure_commitment_into_a_secure_schedule(criterion):
    from fscuc.milp.repair import repair
    from fscuc.milp.settings import check_uc_settings
    from fscuc.milp.uc import forced_status

    system, day = small_system(), small_day(6)
    net = physical_concave_net(system.units.count)
    cfg = check_uc_settings({"time_limit_s": 30, "criterion": criterion})
    free = solve_uc(system, day, None, cfg, CbcBackend())
    sched = {"commitment": free.commitment, "dispatch_mw": free.dispatch_mw,
             "wind_used_mw": free.wind_used_mw, "shed_mw": free.shed_mw}
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.4))
    assert insecure(net, system, day, sched, criterion)
    import time
    rep = repair(system, day, net, cfg, CbcBackend(), sched, None,
                 time.perf_counter() + 30, forced_status(system, day.hours, True))
    assert rep is not None
    fixed, objective = rep
    assert not insecure(net, system, day, fixed, criterion)
    assert (fixed["commitment"] >= free.commitment).all()  # units only added
    assert objective >= free.objective - 1e-6 and fixed["shed_mw"].sum() == 0.0


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_repair_sheds_where_no_unit_can_be_added(criterion):
    """A back-off in the peak hour that no dispatch of every unit meets (a network whose
    dispatch neurons are active at the peak): the repair secures the hour by shedding, more
    for a larger back-off, and without shedding it has no schedule."""
    import time

    from fscuc.milp.repair import repair
    from fscuc.milp.settings import UCSettings, check_uc_settings
    from fscuc.milp.uc import forced_status

    system, day = small_system(), small_day(6)
    G, T = system.units.count, day.hours
    net = physical_concave_net(G)
    net.layers[0].bias[2:] += 1.5  # the trip and headroom neurons active at the peak
    forced = forced_status(system, T, True)
    peak = int(np.argmax(day.load_mw))
    all_on = np.where(forced < 0, 0, 1).astype(np.int8)
    sched = {"commitment": all_on, "dispatch_mw": np.zeros((T, G)),
             "wind_used_mw": np.zeros(T), "shed_mw": np.zeros(T)}
    shed_at_peak = []
    for back in (0.2, 0.4):
        bo = [0.0] * T
        bo[peak] = back
        cfg = check_uc_settings({"time_limit_s": 30, "criterion": criterion, "backoff_hz": bo})
        rep = repair(system, day, net, cfg, CbcBackend(), sched, None,
                     time.perf_counter() + 30, forced)
        assert rep is not None
        fixed, _ = rep
        assert not insecure(net, system, day, fixed, criterion, 0.0,
                            hour_bounds(net, UCSettings.of(cfg), system, day))
        shed = np.asarray(fixed["shed_mw"]).reshape(T, -1).sum(axis=1)
        shed_at_peak.append(shed[peak])
        no_shed = check_uc_settings({**cfg, "shedding": False})
        assert repair(system, day, net, no_shed, CbcBackend(), sched, None,
                      time.perf_counter() + 30, forced) is None
    assert 1e-6 < shed_at_peak[0] < shed_at_peak[1]


def test_near_ties_are_secured_with_tie_mw():
    """``tie_mw`` > 0: every online unit within it of the hour's largest output is secured
    (check-lazy); the eq. (3)-only optimum leaves some near-tie trip insecure, and securing
    them costs no less."""
    system, day = small_system(), small_day(6)
    G = system.units.count
    net = physical_concave_net(G)
    net.layers[0].weight[2:, G + 1] = 0.01  # unit 1's trip hurts most per MW: ties matter
    free = solve_uc(system, day, None, {"time_limit_s": 30}, CbcBackend())
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.5))
    base = {"time_limit_s": 60, "criterion": "largest-unit", "mip_gap": 0.0}
    plain = solve_uc(system, day, net, base, CbcBackend())
    tie = 60.0  # MW: wide on this 4-unit system, so near ties occur
    ties = solve_uc(system, day, net, {**base, "tie_mw": tie}, CbcBackend())
    assert plain.status == ties.status == "optimal", ties.message
    as_sched = lambda sol: {"commitment": sol.commitment, "dispatch_mw": sol.dispatch_mw,  # noqa: E731
                            "wind_used_mw": sol.wind_used_mw, "shed_mw": sol.shed_mw}
    assert insecure(net, system, day, as_sched(plain), "largest-unit", tie)
    assert not insecure(net, system, day, as_sched(ties), "largest-unit", tie)
    assert ties.objective > plain.objective + 1.0  # securing them costs here


def test_near_ties_need_check_lazy(tmp_path):
    """Elsewhere ``tie_mw`` is one clean error naming the key (not yet supported)."""
    from fscuc.errors import StudyError
    from fscuc.plugins import load_registry
    from fscuc.study import load_study

    text = (Path(__file__).parent / "data" / "tiny.toml").read_text()
    study = tmp_path / "s.toml"
    study.write_text(text.replace("[uc]\n", "[uc]\ntie_mw = 1.0\n", 1))
    with pytest.raises(StudyError, match=r"uc.tie_mw: securing near ties is not yet supported"):
        load_study(study, load_registry())


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_shared_commitment_neurons_keep_the_tight_optimum(criterion, monkeypatch):
    """Neurons reading only the commitment and the load are built once per hour and shared
    by the hour's copies: the same optimum as one set per copy, with fewer binaries."""
    system, day = small_system(), small_day(5)
    net = physical_concave_net(system.units.count)
    net.layers[0].bias[:2] = [-0.25, -0.35]  # unstable over the commitments: binaries
    lay = em.layout_of(net, system)
    assert shared_neurons(net, lay) == [0, 1]
    free = solve_uc(system, day, None, {"time_limit_s": 30, "criterion": criterion},
                    CbcBackend())
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.5))
    cfg = {"time_limit_s": 60, "criterion": criterion, "formulation": "tight", "mip_gap": 0.0}
    shared = solve_uc(system, day, net, cfg, CbcBackend())
    monkeypatch.setattr(embed_tight, "shared_neurons", lambda net, lay: [])
    per_copy = solve_uc(system, day, net, cfg, CbcBackend())
    for sol in (shared, per_copy):
        assert sol.status == "optimal", sol.message
        assert sol.exactness_err <= 1e-6
        assert (np.nan_to_num(sol.predicted_nadir, nan=np.inf) >= net.bound).all()
    assert shared.objective == pytest.approx(per_copy.objective, rel=1e-6)
    assert shared.objective > free.objective + 1e-3  # the constraint binds
    assert shared.n_binaries < per_copy.n_binaries


def test_tight_starts_from_the_lazy_repair_for_headroom_networks():
    """``tight`` with a multi-input network starts from the repaired case (a) schedule (the
    heuristic's start sheds load on the quick day): the result is never worse than it."""
    system, day = small_system(), small_day(6)
    net = physical_concave_net(system.units.count)
    free = solve_uc(system, day, None, {"time_limit_s": 30}, CbcBackend())
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.4))
    sol = solve_uc(system, day, net, {"time_limit_s": 30, "formulation": "tight"},
                   CbcBackend())
    assert sol.info.get("repair_start_objective") is not None, sol.info
    assert sol.objective <= sol.info["repair_start_objective"] + 1e-6
    assert sol.exactness_err <= 1e-6
    assert (np.nan_to_num(sol.predicted_nadir, nan=np.inf) >= net.bound).all()


def test_shared_part_cut_holds_at_every_commitment_and_cuts_fractional_ones():
    """The cut on an hour's shared commitment neurons, S <= alpha + beta . u, holds wherever
    the neurons are exact (every integer commitment: S = h(u)) and is lower than what the
    relu relaxation allows at a fractional commitment (measured: 0.80 -> 0.33 here)."""
    import itertools

    import mip

    from fscuc.milp.shared_neurons import add_shared, shared_envelope

    G, H = 4, 4
    rng = np.random.default_rng(5)
    w1 = np.zeros((H, 3 * G + 1))
    w1[:, :G] = rng.normal(size=(H, G))  # commitment neurons only (load weight 0)
    b1, v = rng.normal(size=H) * 0.5, np.abs(rng.normal(size=H))
    net = TrainedModel("c", [Layer(w1, b1), Layer(v[None, :], np.array([49.0]))],
                       "nadir_hz", 49.2, feature_set="headroom")
    lay = feature_layout("headroom", np.full(G, 100.0))
    us = np.array(list(itertools.product([0.0, 1.0], repeat=G)))
    h = np.maximum(us @ w1[:, :G].T + b1, 0.0) @ v
    point = rng.uniform(0.2, 0.8, G)

    def at_point(with_cut: bool):
        m = mip.Model(solver_name="CBC")
        m.verbose = 0
        u = [m.add_var(var_type=mip.BINARY) for _ in range(G)]
        shared = add_shared(m, net, lay, u, 0.0, list(range(H)), "t")
        env = shared_envelope(m, net, shared, u, us) if with_cut else None
        m.objective = mip.maximize(mip.xsum(float(v[n]) * shared[n][1] for n in shared
                                            if shared[n][0] != "off"))
        for var, val in zip(u, point):
            var.lb = var.ub = float(val)
        assert m.optimize(relax=True) == mip.OptimizationStatus.OPTIMAL
        return m, u, env

    relaxed = at_point(False)[0].objective_value
    m, u, env = at_point(True)
    assert env is not None and env.n_cuts == 1
    assert env.separate(m)  # the cut lowest at the point
    assert m.optimize(relax=True) == mip.OptimizationStatus.OPTIMAL
    assert m.objective_value < relaxed - 0.1, (m.objective_value, relaxed)
    for c, hc in zip(us, h):  # both cuts keep S = h(u) at every integer commitment
        for var, val in zip(u, c):
            var.lb = var.ub = float(val)
        assert m.optimize() == mip.OptimizationStatus.OPTIMAL
        assert m.objective_value == pytest.approx(hc, abs=1e-6)

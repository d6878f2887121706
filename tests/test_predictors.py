"""Predictors: mlp (torch), logistic (scikit-learn), inertia-floor (static baseline)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fscuc.errors import ParamError
from fscuc.plugins import load_registry
from fscuc.protocols import Predictor
from fscuc.system.features import features
from fscuc.types import Layer, Network, System, TrainedModel, Units, WindFarms
from fscuc_baselines.plugin import InertiaFloor
from fscuc_losses.plugin import LOSSES
from fscuc_sklearn.plugin import Logistic
from fscuc_torch.plugin import MLP, fold_scaling

LIMIT_HZ = 49.2
LOSS = {loss.name: loss for loss in LOSSES}


def toy_system(g: int = 6) -> System:
    mva = np.linspace(300.0, 900.0, g)
    full = lambda v: np.full(g, float(v))  # noqa: E731
    units = Units(
        name=tuple(f"G{i}" for i in range(g)), bus=np.arange(g), mva=mva, pmin_mw=0.3 * mva,
        pmax_mw=0.9 * mva, h_s=np.linspace(3.0, 6.0, g), d_pu=full(0), xd1_pu=full(0.3),
        gov_r_pu=full(0.05), gov_t1_s=full(0.5), gov_t2_s=full(1), gov_t3_s=full(2),
        gov_pmax_pu=full(1), cost_noload_per_h=full(100), cost_per_mwh=full(20),
        cost_startup=full(1000), min_up_h=full(1), min_down_h=full(1), ramp_mw_per_h=mva,
        startup_ramp_mw=mva, shutdown_ramp_mw=mva, init_on=np.ones(g, bool),
        init_hours=full(1), init_p_mw=0.5 * mva)
    wind = WindFarms(name=("W1",), bus=np.array([0]), capacity_mw=np.array([500.0]),
                     synthetic_h_s=np.zeros(1), droop_r_pu=np.zeros(1))
    net = Network(bus=np.arange(g), base_mva=100.0, branch_from=np.array([0]),
                  branch_to=np.array([1]), branch_x_pu=np.array([0.1]),
                  branch_rating_mw=np.zeros(1), load_share=np.full(g, 1.0 / g))
    return System("toy", 50.0, units, wind, net, 0.01)


def toy_data(system: System, n: int, seed: int = 0, noise_hz: float = 0.02):
    """eq. (2) features of random commitments; a nadir that falls with the MW lost and rises
    with the online kinetic energy (a swing-equation caricature)."""
    rng = np.random.default_rng(seed)
    u, g = system.units, system.units.count
    com = (rng.random((n, g)) < 0.7).astype(np.int8)
    com[np.arange(n), rng.integers(0, g, n)] = 1
    disp = com * (u.pmin_mw + rng.random((n, g)) * (u.pmax_mw - u.pmin_mw))
    x = features(com, disp)
    ke = x[:, :g] @ u.kinetic_energy_mws
    y = 50.0 - 2.0 * x[:, g:].sum(axis=1) / np.sqrt(100.0 * ke) \
        + noise_hz * rng.standard_normal(n)
    return x, y


SYSTEM = toy_system()
X, Y = toy_data(SYSTEM, 400)
XTR, YTR, XVA, YVA, XTE, YTE = X[:240], Y[:240], X[240:300], Y[240:300], X[300:], Y[300:]
FAST = {"hidden": [16], "epochs": 60, "patience": 20, "batch_size": 32, "lr": 3e-3}


def _fit_mlp(params=FAST, seed=0, loss="mae", **kw):
    return MLP().fit(XTR, YTR, XVA, YVA, params=params, loss=LOSS[loss].make({}),
                     limit_hz=LIMIT_HZ, system=SYSTEM, seed=seed, **kw)


def test_registered_through_entry_points():
    reg = load_registry()
    for name, uses_loss in (("mlp", True), ("logistic", False), ("inertia-floor", False)):
        comp = reg.get("predictor", name)
        assert isinstance(comp, Predictor) and comp.uses_loss is uses_loss


# -- mlp -----------------------------------------------------------------------------------


def test_mlp_same_seed_identical_weights_other_seed_differs():
    a, b, c = _fit_mlp(seed=7), _fit_mlp(seed=7), _fit_mlp(seed=8)
    for la, lb in zip(a.layers, b.layers):
        assert np.array_equal(la.weight, lb.weight) and np.array_equal(la.bias, lb.bias)
    assert not np.array_equal(a.layers[0].weight, c.layers[0].weight)
    assert a.info["epochs_run"] == b.info["epochs_run"]


def test_mlp_leaves_global_torch_state_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    threads = torch.get_num_threads()
    _fit_mlp(params={**FAST, "epochs": 2})
    assert torch.equal(torch.rand(3), expected)
    assert torch.get_num_threads() == threads


def test_mlp_model_maps_raw_features_to_hz():
    model = _fit_mlp(params={**FAST, "epochs": 300, "patience": 300})
    assert model.output == "nadir_hz" and model.bound == LIMIT_HZ
    assert model.feature_set == "paper" and model.hidden == [16]
    y_hat = model.forward(XTE)
    # the label spread is ~0.3 Hz; a working raw-feature model is far better than the mean
    assert np.mean(np.abs(y_hat - YTE)) < 0.35 * np.mean(np.abs(YTE - YTE.mean()))
    for key in ("train_s", "epochs_run", "best_val_loss"):
        assert key in model.info
    assert model.info["best_val_loss"] == pytest.approx(
        float(np.mean(np.abs(model.forward(XVA) - YVA))), rel=1e-9)


def test_mlp_asymmetric_loss_is_more_conservative():
    params = {**FAST, "epochs": 150, "patience": 150}
    share = {}
    for name, lp in (("mae", {}), ("linlin", {"c_plus": 5.0, "c_minus": 1.0})):
        model = MLP().fit(XTR, YTR, XVA, YVA, params=params, loss=LOSS[name].make(lp),
                          limit_hz=LIMIT_HZ, system=SYSTEM, seed=0)
        share[name] = float(np.mean(model.forward(XTR) <= YTR))
    assert share["linlin"] > share["mae"] + 0.15
    assert share["linlin"] > 0.7


def test_folded_scaling_equals_scaled_network():
    rng = np.random.default_rng(1)
    widths = [12, 8, 5, 1]
    layers = [Layer(rng.standard_normal((o, i)), rng.standard_normal(o))
              for i, o in zip(widths[:-1], widths[1:])]
    x_mean, x_std = rng.standard_normal(12) * 100, rng.uniform(0.5, 300, 12)
    y_mean, y_std = 49.3, 0.17
    x = rng.standard_normal((50, 12)) * 300
    scaled = TrainedModel("mlp", layers, "nadir_hz", 0.0)
    expected = y_std * scaled.forward((x - x_mean) / x_std) + y_mean
    folded = TrainedModel("mlp", fold_scaling(layers, x_mean, x_std, y_mean, y_std),
                          "nadir_hz", 0.0)
    np.testing.assert_allclose(folded.forward(x), expected, rtol=0, atol=1e-11)
    # the inputs were not modified
    assert np.array_equal(scaled.layers[0].weight, layers[0].weight)


def test_mlp_topologies_and_context_features():
    model = _fit_mlp(params={**FAST, "hidden": [8, 16, 8], "epochs": 3})
    assert model.hidden == [8, 16, 8] and len(model.layers) == 4
    assert model.layers[0].weight.shape == (8, XTR.shape[1])
    xc = np.hstack([X, np.ones((len(X), 2)) * 1000.0])
    ctx = MLP().fit(xc[:240], YTR, xc[240:300], YVA, params={**FAST, "epochs": 2},
                    loss=LOSS["mse"].make({}), limit_hz=LIMIT_HZ, system=SYSTEM, seed=0)
    assert ctx.feature_set == "paper+context"


def test_mlp_progress_once_per_epoch():
    calls = []
    model = _fit_mlp(params={**FAST, "epochs": 5}, progress=lambda a, **kw: calls.append((a, kw)))
    assert calls == [(1, {"total": 5})] * model.info["epochs_run"]


@pytest.mark.parametrize("params,key", [
    ({"hidden": []}, "hidden"),
    ({"hidden": [8, 0]}, "hidden"),
    ({"hidden": [2.5]}, "hidden"),
    ({"epochs": 0}, "epochs"),
    ({"lr": 0}, "lr"),
    ({"batch_size": 1.5}, "batch_size"),
    ({"scale_target": "yes"}, "scale_target"),
    ({"scale_features": "minmax"}, "scale_features"),
    ({"hiden": [8]}, "hiden"),
])
def test_mlp_bad_params(params, key):
    with pytest.raises(ParamError) as info:
        MLP().check_params(params)
    assert info.value.key == key and "\n" not in str(info.value)


def test_fit_rejects_too_few_samples_and_nan():
    for pred, loss in ((MLP(), LOSS["mae"].make({})), (Logistic(), None), (InertiaFloor(), None)):
        with pytest.raises(ParamError) as info:
            pred.fit(XTR[:9], YTR[:9], XVA, YVA, params={}, loss=loss, limit_hz=LIMIT_HZ,
                     system=SYSTEM, seed=0)
        assert info.value.key == "samples"
    y_bad = YTR.copy()
    y_bad[3] = np.nan
    with pytest.raises(ParamError, match="NaN"):
        MLP().fit(XTR, y_bad, XVA, YVA, params=FAST, loss=LOSS["mae"].make({}),
                  limit_hz=LIMIT_HZ, system=SYSTEM, seed=0)
    with pytest.raises(ParamError) as info:
        MLP().fit(XTR[:, :5], YTR, XVA[:, :5], YVA, params=FAST, loss=LOSS["mae"].make({}),
                  limit_hz=LIMIT_HZ, system=SYSTEM, seed=0)
    assert info.value.key == "features"


# -- logistic ------------------------------------------------------------------------------


@pytest.mark.parametrize("params", [{}, {"p": 0.8, "C": 0.3, "class_weight": "balanced"}])
def test_logistic_embedded_constraint_agrees_with_sklearn(params):
    from sklearn.linear_model import LogisticRegression

    limit = float(np.median(YTR))  # both classes well represented
    model = Logistic().fit(XTR, YTR, XVA, YVA, params=params, loss=None, limit_hz=limit,
                           system=SYSTEM, seed=0)
    assert model.output == "score" and len(model.layers) == 1 and model.hidden == []
    norm = Logistic().check_params(params)
    mean, std = XTR.mean(axis=0), XTR.std(axis=0)
    std[std < 1e-12] = 1.0
    clf = LogisticRegression(C=norm["C"], max_iter=norm["max_iter"], random_state=0,
                             class_weight=None if norm["class_weight"] == "none" else "balanced")
    clf.fit((XTR - mean) / std, (YTR >= limit).astype(int))
    xs = (XTE - mean) / std
    if norm["p"] == 0.5:
        sk_secure = clf.predict(xs) == 1
    else:
        sk_secure = clf.predict_proba(xs)[:, 1] >= norm["p"]
    ours = model.forward(XTE) >= model.bound
    assert np.array_equal(ours, sk_secure)
    assert 0 < ours.sum() < len(ours)
    np.testing.assert_allclose(model.forward(XTE), clf.decision_function(xs), atol=1e-9)
    assert model.bound == pytest.approx(np.log(norm["p"] / (1 - norm["p"])))


def test_logistic_needs_both_classes_and_checks_params():
    with pytest.raises(ParamError, match="both classes") as info:
        Logistic().fit(XTR, YTR, XVA, YVA, params={}, loss=None, limit_hz=40.0,
                       system=SYSTEM, seed=0)
    assert info.value.key == "samples"
    for params, key in (({"p": 1.0}, "p"), ({"C": 0}, "C"),
                        ({"class_weight": "auto"}, "class_weight"), ({"penalty": "l1"}, "penalty")):
        with pytest.raises(ParamError) as info:
            Logistic().check_params(params)
        assert info.value.key == key


# -- inertia-floor -------------------------------------------------------------------------


@pytest.mark.parametrize("per_mw", [False, True])
def test_inertia_floor_never_calls_an_insecure_training_point_secure(per_mw):
    limit = float(np.quantile(YTR, 0.2))
    model = InertiaFloor().fit(XTR, YTR, XVA, YVA, params={"per_mw": per_mw}, loss=None,
                               limit_hz=limit, system=SYSTEM, seed=0)
    called = model.forward(XTR) >= model.bound
    insecure = YTR < limit
    assert not np.any(called & insecure)
    assert np.any(called & ~insecure)  # not trivially "nothing is secure"
    # smallest such floor: at the highest-scoring insecure point itself, it would be called secure
    assert np.max(model.forward(XTR)[insecure]) >= model.bound - 1e-6 * abs(model.bound)
    if not per_mw:
        g = SYSTEM.units.count
        np.testing.assert_allclose(model.forward(XTR),
                                   XTR[:, :g] @ (SYSTEM.units.h_s * SYSTEM.units.mva))
        assert model.info["slope_mws_per_mw"] == 0.0


def test_inertia_floor_per_mw_keeps_at_least_as_many_secure_points():
    limit = float(np.quantile(YTR, 0.2))
    kept = {}
    for per_mw in (False, True):
        m = InertiaFloor().fit(XTR, YTR, XVA, YVA, params={"per_mw": per_mw}, loss=None,
                               limit_hz=limit, system=SYSTEM, seed=0)
        kept[per_mw] = int(np.sum(m.forward(XTR)[YTR >= limit] >= m.bound))
    assert kept[True] > kept[False] > 0  # b = 0 is on the grid, so never fewer
    with pytest.raises(ParamError) as info:
        InertiaFloor().check_params({"per_mw": "yes"})
    assert info.value.key == "per_mw"

"""sk-mlp: its TrainedModel is scikit-learn's forward pass, exactly, over raw features."""
from __future__ import annotations

import numpy as np
import pytest

import fscuc.api as fa
from fscuc_example.skmlp import SkMlp, export_layers, feature_ranges, make_estimator

# The tests' own reference fits stop at max_iter on 48 samples; sk-mlp records that in info.
pytestmark = pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")

PRED = SkMlp()
LIMIT = 49.2


def _fit(system, data, **params):
    x, y, _ = data
    return PRED.fit(x[:48], y[:48], x[48:], y[48:], params=PRED.check_params(params),
                    loss=None, limit_hz=LIMIT, system=system, seed=7)


def test_forward_pass_equals_sklearn_predict(fscuc_system, fscuc_training_data):
    x, y, feature_set = fscuc_training_data
    params = PRED.check_params({"hidden": [8, 4], "max_iter": 300})
    model = _fit(fscuc_system, fscuc_training_data, hidden=[8, 4], max_iter=300)
    ranges = feature_ranges(fscuc_system, feature_set)
    est = make_estimator(params, 7, ranges).fit(x[:48], y[:48])  # same seed: the same network
    np.testing.assert_allclose(model.forward(x), est.predict(x), rtol=0, atol=1e-9)
    # ... and on points the training never saw, far from the data (the fold is exact).
    rng = np.random.default_rng(1)
    far = np.hstack([rng.integers(0, 2, (50, 10)), rng.uniform(0, 1100, (50, 10))])
    np.testing.assert_allclose(model.forward(far), est.predict(far), rtol=0, atol=1e-9)
    assert model.feature_set == feature_set == "paper"


def test_trained_model_contract(fscuc_system, fscuc_training_data):
    x, y, _ = fscuc_training_data
    model = _fit(fscuc_system, fscuc_training_data, hidden=[6])
    assert isinstance(model, fa.TrainedModel)
    assert (model.output, model.bound, model.predictor) == ("nadir_hz", LIMIT, "sk-mlp")
    assert [layer.weight.shape for layer in model.layers] == [(6, x.shape[1]), (1, 6)]
    assert [layer.bias.shape for layer in model.layers] == [(6,), (1,)]
    assert model.hidden == [6] and not PRED.uses_loss
    assert np.array_equal(model.predict_secure(x), model.forward(x) >= LIMIT)
    assert set(model.info) >= {"train_s", "n_iter", "n_train", "converged", "val_mae_hz"}
    # It learns something: better than predicting the training mean on the held-out rows.
    err = np.mean(np.abs(model.forward(x[48:]) - y[48:]))
    assert err < np.mean(np.abs(y[48:] - y[:48].mean()))


def test_same_seed_same_model(fscuc_system, fscuc_training_data):
    a = _fit(fscuc_system, fscuc_training_data)
    b = _fit(fscuc_system, fscuc_training_data)
    for la, lb in zip(a.layers, b.layers):
        assert np.array_equal(la.weight, lb.weight) and np.array_equal(la.bias, lb.bias)


@pytest.mark.parametrize("feature_set, width", [("paper+context", 22), ("headroom", 31)])
def test_every_feature_set(fscuc_system, fscuc_points, fscuc_labels, feature_set, width):
    un = fscuc_system.units
    assert np.array_equal(feature_ranges(fscuc_system, "paper"), np.r_[np.ones(10), un.pmax_mw])
    assert feature_ranges(fscuc_system, feature_set).shape == (width,)
    x = fa.features(fscuc_points.commitment, fscuc_points.dispatch_mw, fscuc_points.tripped,
                    feature_set=feature_set, load_mw=fscuc_points.load_mw,
                    wind_mw=fscuc_points.wind_mw, pmax_mw=un.pmax_mw)
    y = fscuc_labels.nadir_hz
    model = PRED.fit(x, y, x[:0], y[:0], params=PRED.check_params({"hidden": [4],
                                                                     "max_iter": 50}),
                     loss=None, limit_hz=LIMIT, system=fscuc_system, seed=0)
    assert model.feature_set == feature_set and model.layers[0].weight.shape == (4, width)
    est = make_estimator(model.params, 0, feature_ranges(fscuc_system, feature_set)).fit(x, y)
    np.testing.assert_allclose(model.forward(x), est.predict(x), rtol=0, atol=1e-9)


def test_export_folds_constant_columns(fscuc_system, fscuc_training_data):
    """A unit that is always on has a constant column: centring it must stay exact."""
    x, y, _ = fscuc_training_data
    x = x.copy()
    x[:, 0] = 1.0
    est = make_estimator(PRED.check_params({"hidden": [4]}), 0,
                         feature_ranges(fscuc_system, "paper")).fit(x, y)
    layers = export_layers(est)
    model = fa.TrainedModel("sk-mlp", layers, "nadir_hz", LIMIT)
    assert all(np.all(np.isfinite(layer.weight)) for layer in layers)
    np.testing.assert_allclose(model.forward(x), est.predict(x), rtol=0, atol=1e-9)


def test_bad_training_data_is_a_param_error(fscuc_system, fscuc_training_data):
    x, y, _ = fscuc_training_data
    y = y.copy()
    y[3] = np.nan
    with pytest.raises(fa.ParamError, match="NaN"):
        PRED.fit(x, y, x[:0], y[:0], params=PRED.check_params({}), loss=None,
                 limit_hz=LIMIT, system=fscuc_system, seed=0)


@pytest.mark.parametrize("params, key", [({"hidden": []}, "hidden"), ({"hidden": [0]}, "hidden"),
                                         ({"alpha": -1}, "alpha"), ({"lr": 0}, "lr"),
                                         ({"early_stopping": "yes"}, "early_stopping"),
                                         ({"epochs": 3}, "epochs")])
def test_bad_params_are_param_errors(params, key):
    with pytest.raises(fa.ParamError) as exc:
        PRED.check_params(params)
    assert exc.value.key == key

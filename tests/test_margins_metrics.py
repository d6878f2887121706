"""Margins (fscuc.margins), held-out metrics (fscuc.metrics) and model export (fscuc.model_io)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fscuc.errors import FscucError, ParamError
from fscuc.margins import (apply_margin, check_margin_params, conformal_margin, constant_margin,
                           min_calibration_samples)
from fscuc.metrics import model_metrics
from fscuc.model_io import load_torch, model_from_json, model_to_json, save_torch, to_torch
from fscuc.types import Layer, TrainedModel


def identity_model(output="nadir_hz", bound=49.2) -> TrainedModel:
    """forward(x) = x[:, 0]."""
    return TrainedModel("test", [Layer(np.array([[1.0, 0.0]]), np.zeros(1))], output, bound)


def cols(v):
    v = np.asarray(v, dtype=np.float64)
    return np.column_stack([v, np.zeros_like(v)])


# -- conformal margin ----------------------------------------------------------------------


@pytest.mark.parametrize("coverage", [0.8, 0.95])
def test_conformal_margin_reaches_its_coverage(coverage):
    rng = np.random.default_rng(0)
    model = identity_model()
    n_cal, trials = 60, 400
    achieved = []
    for _ in range(trials):
        # heavy-tailed, biased over-prediction: the guarantee needs no distribution
        pred = 49.0 + rng.random(n_cal + 500)
        y = pred - 0.02 + 0.05 * rng.standard_t(3, n_cal + 500)
        m = conformal_margin(model, cols(pred[:n_cal]), y[:n_cal], coverage)
        achieved.append(np.mean(y[n_cal:] >= pred[n_cal:] - m))
    mean = float(np.mean(achieved))
    # split conformal: coverage <= E[achieved] <= coverage + 1/(n+1)
    assert coverage - 0.005 <= mean <= coverage + 1.0 / (n_cal + 1) + 0.005


def test_conformal_margin_is_the_corrected_order_statistic():
    model = identity_model()
    over = np.arange(1.0, 20.0) / 100  # 19 over-predictions 0.01 .. 0.19
    y = np.full(19, 49.5)
    # (19 + 1) * 0.95 = 19 -> the largest; 0.5 -> rank 10
    assert conformal_margin(model, cols(y + over), y, 0.95) == pytest.approx(0.19)
    assert conformal_margin(model, cols(y + over), y, 0.5) == pytest.approx(0.10)
    # a model that always under-predicts gets a negative quantile
    assert conformal_margin(model, cols(y - over), y, 0.5) == pytest.approx(-0.10)
    assert min_calibration_samples(0.95) == 19
    with pytest.raises(ParamError, match="at least 19") as info:
        conformal_margin(model, cols(y[:18] + over[:18]), y[:18], 0.95)
    assert info.value.key == "coverage"
    with pytest.raises(ParamError):
        conformal_margin(identity_model("score"), cols(y), y, 0.9)


def test_apply_margin_sets_bound_and_clips():
    y = np.full(19, 49.5)
    over = np.arange(1.0, 20.0) / 100
    m = identity_model()
    assert apply_margin(m, {"kind": "conformal", "coverage": 0.95}, 49.2, cols(y + over), y) \
        == pytest.approx(0.19)
    assert m.bound == pytest.approx(49.39) and m.margin_hz == pytest.approx(0.19)
    m = identity_model()
    assert apply_margin(m, {"kind": "conformal", "coverage": 0.5}, 49.2, cols(y - over), y) == 0.0
    assert m.bound == 49.2
    m = identity_model()
    apply_margin(m, {"kind": "conformal", "coverage": 0.5, "allow_negative": True}, 49.2,
                 cols(y - over), y)
    assert m.margin_hz == pytest.approx(-0.10)
    m = identity_model()
    assert apply_margin(m, {"kind": "constant", "hz": 0.05}, 49.2) == 0.05
    assert m.bound == pytest.approx(49.25)
    score = identity_model("score", bound=1.5)
    assert apply_margin(score, None, 49.2) == 0.0 and score.bound == 1.5
    with pytest.raises(ParamError):
        apply_margin(score, {"kind": "constant", "hz": 0.05}, 49.2)


def test_check_margin_params():
    assert check_margin_params(None) == {"kind": "none"}
    assert check_margin_params({}) == {"kind": "none"}
    assert check_margin_params({"kind": "constant", "hz": 0.05}) == {"kind": "constant",
                                                                      "hz": 0.05}
    assert check_margin_params({"kind": "conformal"}) == {"kind": "conformal", "coverage": 0.95,
                                                          "allow_negative": False}
    assert constant_margin(0.1) == 0.1
    for params, key in (({"kind": "conformel"}, "kind"),
                        ({"kind": "conformal", "coverage": 1.0}, "coverage"),
                        ({"kind": "conformal", "coverage": 0}, "coverage"),
                        ({"kind": "constant", "hz": -0.1}, "hz"),
                        ({"kind": "constant"}, "hz"),
                        ({"kind": "constant", "hz": 0.1, "coverage": 0.9}, "coverage")):
        with pytest.raises(ParamError) as info:
            check_margin_params(params)
        assert info.value.key == key and "\n" not in str(info.value)


# -- metrics -------------------------------------------------------------------------------


def test_model_metrics_by_hand():
    y = np.array([49.0, 49.1, 49.3, 49.5, 49.6])
    y_hat = np.array([49.25, 49.0, 49.3, 49.4, 49.7])  # errors +.25 -.1 0 -.1 +.1
    m = model_metrics(identity_model(bound=49.2), cols(y_hat), y, 49.2)
    err = y_hat - y
    assert m["mae_hz"] == pytest.approx(np.mean(np.abs(err)))
    assert m["rmse_hz"] == pytest.approx(np.sqrt(np.mean(err ** 2)))
    assert m["r2"] == pytest.approx(1 - np.sum(err ** 2) / np.sum((y - y.mean()) ** 2))
    assert m["conservative_share"] == pytest.approx(3 / 5)  # ŷ <= y for 3 of 5
    assert m["max_over_prediction_hz"] == pytest.approx(0.25)
    # insecure: 49.0 (predicted 49.25: false secure), 49.1 (predicted 49.0: caught)
    assert m["false_secure_rate"] == pytest.approx(1 / 2)
    assert m["false_alarm_rate"] == 0.0
    assert m["n_parameters"] == 3 and m["n"] == 5 and m["n_false_secure"] == 1
    # a margin raises the bound: 49.3 predicted 49.3 is now a false alarm, no false secure
    m = model_metrics(identity_model(bound=49.3 + 1e-9), cols(y_hat), y, 49.2)
    assert m["false_secure_rate"] == 0.0 and m["false_alarm_rate"] == pytest.approx(1 / 3)


def test_score_metrics_have_nan_regression():
    y = np.array([49.0, 49.1, 49.3, 49.5])
    m = model_metrics(identity_model("score", bound=0.0), cols([1.0, -1.0, -2.0, 3.0]), y, 49.2)
    for key in ("mae_hz", "rmse_hz", "r2", "conservative_share", "max_over_prediction_hz"):
        assert math.isnan(m[key])
    assert m["false_secure_rate"] == 0.5 and m["false_alarm_rate"] == 0.5
    m = model_metrics(identity_model(bound=0.0), cols([50.0, 50.0]), np.array([49.5, 49.6]), 49.2)
    assert math.isnan(m["false_secure_rate"])  # nothing insecure to miss


# -- model export --------------------------------------------------------------------------


def awkward_model() -> TrainedModel:
    rng = np.random.default_rng(5)
    w1 = rng.standard_normal((7, 4)) / 3.0
    w1[0, :] = [1 / 3, -0.0, 5e-324, 1e300]  # a subnormal, a signed zero, a huge value
    return TrainedModel(
        "mlp", [Layer(w1, rng.standard_normal(7)), Layer(rng.standard_normal((1, 7)),
                                                         np.array([49.123456789012345]))],
        "nadir_hz", bound=49.2 + 0.1, margin_hz=0.1, feature_set="paper+context",
        params={"hidden": [7], "lr": 1e-3},
        info={"train_s": np.float64(1.5), "best_val_loss": float("nan"), "epochs": np.int64(3),
              "curve": np.array([0.5, 0.25])})


def _same_layers(a: TrainedModel, b: TrainedModel) -> bool:
    return all(la.weight.tobytes() == lb.weight.tobytes() and la.bias.tobytes() == lb.bias.tobytes()
               and la.weight.shape == lb.weight.shape for la, lb in zip(a.layers, b.layers)) \
        and len(a.layers) == len(b.layers)


def test_json_round_trip_is_bit_identical():
    model = awkward_model()
    back = model_from_json(model_to_json(model))
    assert _same_layers(model, back)
    assert back.bound == model.bound and back.margin_hz == model.margin_hz
    assert (back.predictor, back.output, back.feature_set) == ("mlp", "nadir_hz", "paper+context")
    assert back.params == {"hidden": [7], "lr": 1e-3}
    assert back.info["epochs"] == 3 and back.info["curve"] == [0.5, 0.25]
    x = np.random.default_rng(0).standard_normal((20, 4))
    assert np.array_equal(back.forward(x), model.forward(x))
    inf = TrainedModel("x", [Layer(np.ones((1, 2)), np.zeros(1))], "score", bound=-math.inf)
    assert model_from_json(model_to_json(inf)).bound == -math.inf
    with pytest.raises(FscucError):
        model_from_json('{"format": "other"}')


def test_torch_round_trip_is_bit_identical(tmp_path):
    import torch

    model = awkward_model()
    x = np.random.default_rng(1).standard_normal((9, 4))
    with torch.no_grad():
        net_out = to_torch(model)(torch.from_numpy(x)).numpy()[:, 0]
    np.testing.assert_allclose(net_out, model.forward(x), rtol=1e-12)
    save_torch(model, tmp_path / "m.pt")
    back = load_torch(tmp_path / "m.pt")
    assert _same_layers(model, back) and back.bound == model.bound

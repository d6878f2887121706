"""The ``sk-mlp`` predictor: a scikit-learn ``MLPRegressor`` (ReLU) of the nadir in Hz.

The estimator is ``TransformedTargetRegressor(Pipeline([divide by the physical range,
centre, MLPRegressor]), transformer=StandardScaler)``.  Features are divided by their physical
size (1 for a commitment, the unit's Pmax for its trip slot, capacities for load, wind and
headroom) and
centred on the training mean -- not divided by their standard deviation, which for a trip slot
seen a few times in training would blow a new point up to tens of deviations -- and the nadir
is standardised.  The fitted estimator is then exported as a :class:`fscuc.api.TrainedModel`
over the *raw* eq. (2) features: the feature scaling is folded into the first layer and the
target scaling into the last, so ``model.forward(x)`` equals ``estimator.predict(x)`` up to
float64 rounding and the MILP embeds exactly what scikit-learn predicts.

It trains with scikit-learn's own squared error, so ``uses_loss = False``: a study may not give
it a ``loss``.  ``output = "nadir_hz"`` and ``bound = limit_hz``: an hour is predicted secure
iff the predicted nadir clears the limit (the host raises the bound by any margin).
"""
from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

import fscuc.api as fa

DEFAULTS: dict[str, Any] = {"hidden": [16], "alpha": 1e-4, "max_iter": 500, "lr": 1e-3,
                            "early_stopping": False}


def check_hidden(value: Any) -> list[int]:
    """A non-empty list of positive integer layer widths, e.g. [16] or [8, 8]."""
    if not isinstance(value, (list, tuple)) or not value or any(
            isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in value):
        raise fa.ParamError("hidden", f"expected a non-empty list of integer widths >= 1 such "
                                      f"as [16] or [8, 8], got {value!r}")
    return [int(w) for w in value]


def feature_ranges(system: fa.System, feature_set: str) -> np.ndarray:
    """Physical size of each feature of ``feature_set``: 1 per commitment, Pmax per trip slot
    (and per headroom column), total unit plus wind capacity for the load, wind capacity for
    the wind (see :func:`fscuc.api.features`)."""
    pmax = np.asarray(system.units.pmax_mw, dtype=np.float64)
    pmax = np.where(pmax > 0, pmax, 1.0)
    wind = float(np.sum(system.wind.capacity_mw))
    total = max(float(pmax.sum()) + wind, 1.0)
    extra = {"paper": [], "paper+context": [[total, max(wind, 1.0)]],
             "headroom": [pmax, [total]]}
    if feature_set not in extra:
        raise fa.ParamError("feature_set", f"sk-mlp does not know feature set {feature_set!r}")
    return np.concatenate([np.ones(pmax.size), pmax, *extra[feature_set]])


def scale_columns(x: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """``x * factor`` column-wise (module level, so the fitted estimator pickles)."""
    return np.asarray(x, dtype=np.float64) * factor


def make_estimator(params: Mapping[str, Any], seed: int, ranges: np.ndarray):
    """The unfitted scikit-learn estimator for checked ``params`` and ``feature_ranges``."""
    from sklearn.compose import TransformedTargetRegressor
    from sklearn.neural_network import MLPRegressor
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import FunctionTransformer, StandardScaler

    mlp = MLPRegressor(hidden_layer_sizes=tuple(params["hidden"]), activation="relu",
                       solver="adam", alpha=params["alpha"], learning_rate_init=params["lr"],
                       max_iter=params["max_iter"], early_stopping=params["early_stopping"],
                       random_state=int(seed) % 2**32)
    divide = FunctionTransformer(scale_columns, kw_args={"factor": 1.0 / np.asarray(ranges)})
    return TransformedTargetRegressor(
        regressor=Pipeline([("range", divide), ("centre", StandardScaler(with_std=False)),
                            ("mlp", mlp)]),
        transformer=StandardScaler())


def export_layers(estimator) -> list[fa.Layer]:
    """The fitted estimator as affine layers over raw features (weights [out, in])."""
    steps = estimator.regressor_.named_steps
    factor = np.asarray(steps["range"].kw_args["factor"], dtype=np.float64)
    centre = np.asarray(steps["centre"].mean_, dtype=np.float64)
    mlp = steps["mlp"]
    y_scale = estimator.transformer_
    if mlp.activation != "relu" or mlp.out_activation_ != "identity":
        raise fa.ParamError("hidden", f"cannot export activation {mlp.activation!r} / "
                                      f"{mlp.out_activation_!r}; only ReLU with a linear output")
    layers = [fa.Layer(np.array(w, dtype=np.float64).T.copy(), np.array(b, dtype=np.float64))
              for w, b in zip(mlp.coefs_, mlp.intercepts_)]
    # x_s = x * factor - centre  =>  W x_s + b = (W * factor) x + (b - W centre)
    first = layers[0]
    layers[0] = fa.Layer(first.weight * factor[None, :], first.bias - first.weight @ centre)
    # y = y_s * scale + mean
    s_y, m_y = float(y_scale.scale_[0]), float(y_scale.mean_[0])
    last = layers[-1]
    layers[-1] = fa.Layer(last.weight * s_y, last.bias * s_y + m_y)
    return layers


class SkMlp:
    name = "sk-mlp"
    version = "1.0.0"
    uses_loss = False

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """``hidden`` ([16]) layer widths, ``alpha`` (1e-4) L2 penalty, ``max_iter`` (500)
        epochs, ``lr`` (1e-3) Adam step, ``early_stopping`` (false: true holds out 10 % of
        the training set and stops when its score stalls)."""
        p = dict(params or {})
        fa.check_keys(p, DEFAULTS)
        early = p.get("early_stopping", DEFAULTS["early_stopping"])
        if not isinstance(early, bool):
            raise fa.ParamError("early_stopping", f"expected true or false, got {early!r}")
        return {"hidden": check_hidden(p.get("hidden", DEFAULTS["hidden"])),
                "alpha": fa.number(p, "alpha", DEFAULTS["alpha"], lo=0.0),
                "max_iter": fa.number(p, "max_iter", DEFAULTS["max_iter"], lo=1, integer=True),
                "lr": fa.number(p, "lr", DEFAULTS["lr"], lo=0.0, lo_open=True, hi=1.0),
                "early_stopping": early}

    def fit(
        self,
        x_train: np.ndarray,
        y_train: np.ndarray,
        x_val: np.ndarray,
        y_val: np.ndarray,
        *,
        params: Mapping[str, Any],
        loss: Callable[[Any, Any], Any] | None,
        limit_hz: float,
        system: fa.System,
        seed: int,
        progress: fa.Progress = fa.no_progress,
    ) -> fa.TrainedModel:
        from sklearn.exceptions import ConvergenceWarning

        p = self.check_params(params)
        x, y, feature_set = fa.check_training_data(x_train, y_train, system)
        xv = np.asarray(x_val, dtype=np.float64).reshape(-1, x.shape[1])
        xv, yv, _ = fa.check_training_data(xv, y_val, system, what="validation", min_samples=0)
        estimator = make_estimator(p, seed, feature_ranges(system, feature_set))
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            estimator.fit(x, y)
        train_s = time.perf_counter() - t0
        for w in caught:  # pass on every warning but the one recorded in info["converged"]
            if not issubclass(w.category, ConvergenceWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        progress(1, total=1)
        mlp = estimator.regressor_.named_steps["mlp"]
        model = fa.TrainedModel(
            predictor=self.name, layers=export_layers(estimator), output="nadir_hz",
            bound=float(limit_hz), feature_set=feature_set, params=p,
            info={"train_s": train_s, "n_iter": int(mlp.n_iter_), "n_train": int(x.shape[0]),
                  "converged": not any(issubclass(w.category, ConvergenceWarning)
                                       for w in caught)})  # False: max_iter reached
        if len(yv):
            model.info["val_mae_hz"] = float(np.mean(np.abs(model.forward(xv) - yv)))
        return model


@fa.hookimpl
def fscuc_register_predictors(register) -> None:
    register(SkMlp())

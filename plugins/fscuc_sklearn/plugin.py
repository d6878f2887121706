"""The ``logistic`` predictor: scikit-learn logistic regression of "secure" (nadir >= limit).

The classifier is linear in the features, so the returned :class:`fscuc.types.TrainedModel` is
ONE layer over the raw eq. (2) features: ``output = "score"`` is the logit of P(secure) and
``bound = logit(p)``; the MILP therefore embeds one linear constraint per hour, which agrees
with the classifier's decision ``P(secure) >= p`` at every point.

Params: ``C`` (inverse L2 strength, default 1.0), ``class_weight`` ("none" or "balanced"),
``p`` (probability threshold in (0, 1), default 0.5; a larger p is more conservative),
``max_iter`` (1000).
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

import fscuc
from fscuc.errors import ParamError, check_keys, choice, number
from fscuc.checks import check_training_data
from fscuc.protocols import Progress, no_progress
from fscuc.types import Layer, System, TrainedModel



class Logistic:
    name = "logistic"
    version = "1"
    uses_loss = False

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        p = dict(params or {})
        check_keys(p, ["C", "class_weight", "p", "max_iter"])
        return {
            "C": number(p, "C", 1.0, lo=0.0, lo_open=True),
            "class_weight": choice(p, "class_weight", ["none", "balanced"], "none"),
            "p": number(p, "p", 0.5, lo=0.0, hi=1.0, lo_open=True, hi_open=True),
            "max_iter": number(p, "max_iter", 1000, lo=1, integer=True),
        }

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
        system: System,
        seed: int,
        progress: Progress = no_progress,
    ) -> TrainedModel:
        from sklearn.linear_model import LogisticRegression

        p = self.check_params(params)
        x, y, feature_set = check_training_data(x_train, y_train, system)
        secure = y >= limit_hz
        if secure.all() or not secure.any():
            raise ParamError("samples", f"every training sample is "
                             f"{'secure' if secure.all() else 'insecure'} at {limit_hz} Hz; "
                             f"logistic needs both classes")

        # Standardise for a well-conditioned solve, then undo it in the exported layer.
        x_mean = x.mean(axis=0)
        x_std = x.std(axis=0)
        x_std[x_std < 1e-12] = 1.0
        t0 = time.perf_counter()
        clf = LogisticRegression(
            C=p["C"], class_weight=None if p["class_weight"] == "none" else "balanced",
            max_iter=p["max_iter"], random_state=seed)
        clf.fit((x - x_mean) / x_std, secure.astype(np.int64))
        train_s = time.perf_counter() - t0
        progress(1, total=1)

        # classes_ is sorted, so class 1 (secure) is the positive class of coef_.
        w = clf.coef_[0] / x_std
        b = float(clf.intercept_[0] - w @ x_mean)
        layer = Layer(weight=w.reshape(1, -1), bias=np.array([b]))
        info: dict[str, Any] = {"train_s": train_s, "n_iter": int(clf.n_iter_[0]),
                                "n_train": int(x.shape[0]), "secure_share": float(secure.mean())}
        yv = np.asarray(y_val, dtype=np.float64).reshape(-1)
        if len(yv):
            xv = np.asarray(x_val, dtype=np.float64).reshape(len(yv), -1)
            pred = xv @ w + b >= math.log(p["p"] / (1.0 - p["p"]))
            info["val_accuracy"] = float(np.mean(pred == (yv >= limit_hz)))
        return TrainedModel(
            predictor=self.name,
            layers=[layer],
            output="score",
            bound=math.log(p["p"] / (1.0 - p["p"])),  # logit(p): P(secure) >= p <=> logit >= it
            feature_set=feature_set,
            params=p,
            info=info,
        )


@fscuc.hookimpl
def fscuc_register_predictors(register):
    register(Logistic())

"""The ``inertia-floor`` predictor: the static kinetic-energy requirement of the paper's intro.

An hour is called secure iff the online kinetic energy clears a floor,

    KE = sum_g u_g · H_g · MVA_g  >=  a + b · P_lost      (MW·s),

where ``P_lost`` is the output of the tripped unit (the sum of the eq. (2) trip slots).  With
``per_mw = false`` (default) b = 0: a plain inertia floor.  With ``per_mw = true`` the slope b
(MW·s per MW lost) is chosen on a grid to keep the most secure training points.  The floor is
calibrated on the training data: the smallest ``a`` for which no insecure training point is
called secure.  Such rules need no training beyond that, and leave a wide margin — the
excessive conservativeness the learned constraints are meant to remove.

The model is one linear layer: ``score = KE - b·P_lost`` with ``bound = a``.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

import fscuc
from fscuc.errors import ParamError, check_keys, number
from fscuc.checks import check_training_data
from fscuc.protocols import Progress, no_progress
from fscuc.types import Layer, System, TrainedModel



def _strictly_above(value: float) -> float:
    """A floor just above ``value`` by more than any float rounding of the KE sum."""
    return float(value + 1e-9 * max(1.0, abs(value)))


class InertiaFloor:
    name = "inertia-floor"
    version = "1"
    uses_loss = False

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        p = dict(params or {})
        check_keys(p, ["per_mw", "grid"])
        per_mw = p.get("per_mw", False)
        if not isinstance(per_mw, bool):
            raise ParamError("per_mw", f"expected true or false, got {per_mw!r}")
        return {"per_mw": per_mw, "grid": number(p, "grid", 401, lo=2, integer=True)}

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
        p = self.check_params(params)
        x, y, feature_set = check_training_data(x_train, y_train, system)
        g = system.units.count
        t0 = time.perf_counter()
        ke_unit = np.asarray(system.units.kinetic_energy_mws, dtype=np.float64)  # H · MVA
        secure = y >= limit_hz

        slope = 0.0
        if p["per_mw"] and (~secure).any():
            slope = _best_slope(x[:, :g] @ ke_unit, x[:, g:2 * g].sum(axis=1), secure, p["grid"])

        weight = np.zeros((1, x.shape[1]))
        weight[0, :g] = ke_unit
        weight[0, g:2 * g] = -slope
        model = TrainedModel(predictor=self.name, layers=[Layer(weight, np.zeros(1))],
                             output="score", bound=0.0, feature_set=feature_set, params=p)
        # Calibrate with the very forward pass the user gets, so the guarantee holds for it.
        score = model.forward(x)
        if (~secure).any():
            model.bound = _strictly_above(score[~secure].max())
        else:  # nothing insecure to exclude: the floor is the weakest training point
            model.bound = float(score.min())
        model.info = {
            "train_s": time.perf_counter() - t0,
            "floor_mws": model.bound,
            "slope_mws_per_mw": slope,
            "n_train": int(x.shape[0]),
            "train_secure_kept": float(np.mean(score[secure] >= model.bound)) if secure.any()
            else float("nan"),
        }
        progress(1, total=1)
        return model


def _best_slope(ke: np.ndarray, p_lost: np.ndarray, secure: np.ndarray, grid: int) -> float:
    """The slope b >= 0 that, with its own calibrated floor, keeps the most secure points
    (ties to the smallest b).  Vectorised over a grid of b."""
    spread_p = float(np.ptp(p_lost))
    if spread_p <= 0.0:
        return 0.0
    b_hi = 2.0 * max(float(np.ptp(ke)), 1.0) / spread_p
    b = np.linspace(0.0, b_hi, grid)
    score = ke[:, None] - p_lost[:, None] * b[None, :]  # [n, grid]
    floor = score[~secure].max(axis=0)
    kept = (score[secure] > floor).sum(axis=0)
    return float(b[int(np.argmax(kept))])


@fscuc.hookimpl
def fscuc_register_predictors(register):
    register(InertiaFloor())

"""Training losses for torch nadir regressors: the paper's eqs. (9)-(12) and the pinball loss.

Registered components (``fscuc.protocols.Loss``):

* ``mae``      -- eq. (9),  |ŷ - y|
* ``mse``      -- eq. (10), (ŷ - y)²
* ``linlin``   -- eq. (11), C⁺|ŷ - y| if ŷ >= y else C⁻|ŷ - y|   (params ``c_plus``, ``c_minus``)
* ``quadquad`` -- eq. (12), C⁺(ŷ - y)² if ŷ >= y else C⁻(ŷ - y)² (params ``c_plus``, ``c_minus``)
* ``pinball``  -- quantile loss at ``tau``: its minimiser is the tau-quantile of y, so a low tau
  gives a conservative (under-predicting) nadir; it equals lin-lin with C⁺ = 1 - tau, C⁻ = tau.

C⁺ weights *over*-prediction of the nadir (ŷ >= y), the dangerous side: C⁺ > C⁻ makes the
predictor conservative.  ``make(params)`` returns a plain, picklable function ``fn(y, y_hat)``
giving the batch-mean loss as a torch scalar, usable by any torch predictor.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import partial
from typing import Any

import fscuc
from fscuc.errors import check_keys, number


# -- the loss functions (module level so the partials returned by make() pickle) -----------


def mae(y, y_hat):
    """Eq. (9): mean |ŷ - y|."""
    return (y_hat - y).abs().mean()


def mse(y, y_hat):
    """Eq. (10): mean (ŷ - y)²."""
    return (y_hat - y).square().mean()


def linlin(y, y_hat, *, c_plus: float, c_minus: float):
    """Eq. (11): C⁺|e| for over-prediction (e = ŷ - y >= 0), C⁻|e| otherwise."""
    import torch

    e = y_hat - y
    return torch.where(e >= 0, c_plus * e, -c_minus * e).mean()


def quadquad(y, y_hat, *, c_plus: float, c_minus: float):
    """Eq. (12): C⁺e² for over-prediction (e = ŷ - y >= 0), C⁻e² otherwise."""
    import torch

    e = y_hat - y
    return torch.where(e >= 0, c_plus * e.square(), c_minus * e.square()).mean()


def pinball(y, y_hat, *, tau: float):
    """Quantile loss: tau·(y - ŷ) if y >= ŷ else (1 - tau)·(ŷ - y)."""
    import torch

    r = y - y_hat
    return torch.where(r >= 0, tau * r, (tau - 1.0) * r).mean()


# -- components ----------------------------------------------------------------------------


class _Symmetric:
    version = "1"

    def __init__(self, name: str, fn: Callable[[Any, Any], Any]):
        self.name = name
        self._fn = fn

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        check_keys(dict(params or {}), [])
        return {}

    def make(self, params: Mapping[str, Any]) -> Callable[[Any, Any], Any]:
        self.check_params(params)
        return self._fn


class _Asymmetric:
    """Lin-lin / quad-quad: two positive costs, C⁺ on over-prediction, C⁻ on under-prediction."""

    version = "1"

    def __init__(self, name: str, fn: Callable[..., Any]):
        self.name = name
        self._fn = fn

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        p = dict(params or {})
        check_keys(p, ["c_plus", "c_minus"])
        return {"c_plus": number(p, "c_plus", 1.0, lo=0.0, lo_open=True),
                "c_minus": number(p, "c_minus", 1.0, lo=0.0, lo_open=True)}

    def make(self, params: Mapping[str, Any]) -> Callable[[Any, Any], Any]:
        return partial(self._fn, **self.check_params(params))


class _Pinball:
    name = "pinball"
    version = "1"

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        p = dict(params or {})
        check_keys(p, ["tau"])
        # Default 0.1: a nadir predictor that over-predicts about one point in ten.
        return {"tau": number(p, "tau", 0.1, lo=0.0, hi=1.0, lo_open=True, hi_open=True)}

    def make(self, params: Mapping[str, Any]) -> Callable[[Any, Any], Any]:
        return partial(pinball, **self.check_params(params))


LOSSES = (
    _Symmetric("mae", mae),
    _Symmetric("mse", mse),
    _Asymmetric("linlin", linlin),
    _Asymmetric("quadquad", quadquad),
    _Pinball(),
)


@fscuc.hookimpl
def fscuc_register_losses(register):
    for loss in LOSSES:
        register(loss)

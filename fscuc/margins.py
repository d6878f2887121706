"""Security margins on a nadir predictor's bound: constant or split-conformal.

A nadir model calls an hour secure iff ``ŷ >= limit + margin``.  The conformal margin is the
finite-sample-corrected ``coverage`` quantile of the over-prediction ``ŷ - y`` on a calibration
split the model never saw, so for a new exchangeable point ``P(y >= ŷ - margin) >= coverage``:
whenever ``ŷ >= limit + margin`` the true nadir clears the limit with at least that probability
(split conformal prediction, one-sided; Vovk et al., Lei et al. 2018).

Study syntax: ``margin = {kind = "conformal", coverage = 0.95}``, ``{kind = "constant",
hz = 0.05}``, or no ``margin`` key (``kind = "none"``).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from fscuc.config import REQUIRED, Key, Section
from fscuc.errors import ParamError, check_keys, number
from fscuc.types import TrainedModel

KINDS = ("none", "constant", "conformal")

MARGIN = Section("margin", "A security margin on a nadir predictor's bound (`fscuc/margins.py`): "
                 "an hour is secure iff the prediction >= limit + margin.  No `margin` key, or "
                 "`{}`: none.", (
    Key("kind", KINDS, REQUIRED, "`constant`: `hz`; `conformal`: the split-conformal "
        "`coverage` quantile of the over-prediction on the calibration split"),
    Key("hz", "num", REQUIRED, "constant: the margin (Hz)", range=(0.0, None)),
    Key("coverage", "num", 0.95, "conformal: P(true nadir >= prediction - margin)",
        range=(0.0, 1.0), lo_open=True, hi_open=True),
    Key("allow_negative", "bool", False, "conformal: keep a negative quantile (the margin may "
        "then loosen the limit); false: clipped at 0"),
), form="inline")
#: The keys each kind takes.
KIND_KEYS = {"none": ("kind",), "constant": ("kind", "hz"),
             "conformal": ("kind", "coverage", "allow_negative")}


def check_margin_params(params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Normalise a study's ``margin`` table (``None`` or ``{}`` means no margin)."""
    p = dict(params or {})
    if not p:
        return {"kind": "none"}
    names = KIND_KEYS[MARGIN.key("kind").read(p)]
    check_keys(p, names)
    return MARGIN.read(p, only=names)


def min_calibration_samples(coverage: float) -> int:
    """Smallest calibration set for which the corrected quantile is finite."""
    return max(1, math.ceil(coverage / (1.0 - coverage) - 1e-12))


def conformal_margin(model: TrainedModel, x_cal: np.ndarray, y_cal: np.ndarray,
                     coverage: float) -> float:
    """One-sided split-conformal margin (Hz) so that ``y >= ŷ - margin`` with ``coverage``.

    The margin is the ``ceil((n + 1) · coverage)``-th smallest of ``ŷ - y`` over the n
    calibration points; it may be negative for a model that under-predicts (see
    :func:`apply_margin` for clipping).

    :raises ParamError: ``coverage`` out of (0, 1) or too few calibration points for it.
    """
    if model.output != "nadir_hz":
        raise ParamError("margin", f"a conformal margin in Hz needs a nadir_hz model; "
                                   f"{model.predictor!r} outputs a {model.output!r}")
    coverage = number({"coverage": coverage}, "coverage", lo=0.0, hi=1.0, lo_open=True,
                      hi_open=True)
    y_cal = np.asarray(y_cal, dtype=np.float64).reshape(-1)
    over = np.asarray(model.forward(x_cal), dtype=np.float64).reshape(-1) - y_cal
    return corrected_quantile(over[np.isfinite(over)], coverage)


def corrected_quantile(over: np.ndarray, coverage: float) -> float:
    """The ``ceil((n + 1) · coverage)``-th smallest of the n over-predictions ``over``."""
    n = over.size
    k = math.ceil((n + 1) * coverage - 1e-12)  # rank of the corrected quantile, 1-based
    if k > n:
        raise ParamError("coverage", f"{coverage} needs at least "
                                     f"{min_calibration_samples(coverage)} calibration samples, "
                                     f"got {n}")
    return float(np.partition(over, k - 1)[k - 1])


def constant_margin(hz: float) -> float:
    """A fixed margin in Hz (>= 0)."""
    return number({"hz": hz}, "hz", lo=0.0)


def apply_margin(model: TrainedModel, margin_params: Mapping[str, Any] | None, limit_hz: float,
                 x_cal: np.ndarray | None = None, y_cal: np.ndarray | None = None) -> float:
    """Set ``model.margin_hz`` and ``model.bound = limit + margin`` in place; return the margin.

    Only ``nadir_hz`` models take a margin; for ``score`` models anything but ``kind = "none"``
    raises ``ParamError``.  ``model.info`` records the margin kind and, for conformal, the
    coverage and the calibration size.
    """
    p = check_margin_params(margin_params)
    if p["kind"] == "none":
        margin = 0.0
    elif model.output != "nadir_hz":
        raise ParamError("margin", f"margins are in Hz and {model.predictor!r} outputs a "
                                   f"{model.output!r}; remove the margin for this predictor")
    elif p["kind"] == "constant":
        margin = constant_margin(p["hz"])
    else:
        if x_cal is None or y_cal is None:
            raise ParamError("margin", "a conformal margin needs a calibration split")
        margin = conformal_margin(model, x_cal, y_cal, p["coverage"])
        if not p["allow_negative"]:
            margin = max(margin, 0.0)
        model.info["margin_coverage"] = p["coverage"]
        model.info["n_calibration"] = int(np.asarray(y_cal).size)
    if model.output == "nadir_hz":
        model.margin_hz = margin
        model.bound = float(limit_hz) + margin
    model.info["margin_kind"] = p["kind"]
    return margin

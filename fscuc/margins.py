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

from fscuc.errors import ParamError, check_keys, choice, number
from fscuc.types import TrainedModel

KINDS = ("none", "constant", "conformal")


def check_margin_params(params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Normalise a study's ``margin`` table (``None`` or ``{}`` means no margin).

    ``allow_negative`` (conformal only, default false): keep a negative quantile (a model that
    already under-predicts may then call hours secure below the limit); by default the margin
    is clipped at 0 so a margin never loosens the limit.
    """
    p = dict(params or {})
    if not p:
        return {"kind": "none"}
    kind = choice(p, "kind", KINDS)
    if kind == "none":
        check_keys(p, ["kind"])
        return {"kind": "none"}
    if kind == "constant":
        check_keys(p, ["kind", "hz"])
        return {"kind": "constant", "hz": number(p, "hz", lo=0.0)}
    check_keys(p, ["kind", "coverage", "allow_negative"])
    allow = p.get("allow_negative", False)
    if not isinstance(allow, bool):
        raise ParamError("allow_negative", f"expected true or false, got {allow!r}")
    return {"kind": "conformal",
            "coverage": number(p, "coverage", 0.95, lo=0.0, hi=1.0, lo_open=True, hi_open=True),
            "allow_negative": allow}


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

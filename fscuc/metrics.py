"""Held-out accuracy and security metrics of a trained predictor (paper Table 1 and more)."""
from __future__ import annotations

import numpy as np

from fscuc.types import TrainedModel

NAN = float("nan")


def model_metrics(model: TrainedModel, x: np.ndarray, y: np.ndarray,
                  limit_hz: float) -> dict[str, float]:
    """Metrics of ``model`` on held-out features ``x`` [n, F] and true nadirs ``y`` [n] (Hz).

    Regression (NaN for ``score`` models): ``mae_hz``, ``rmse_hz``, ``r2``,
    ``conservative_share`` (share with ŷ <= y, Table 1's "proportion of conservative
    prediction"), ``max_over_prediction_hz`` (max ŷ - y).

    Classification, with "predicted secure" meaning ``forward(x) >= model.bound`` (limit plus
    margin for nadir models) and "secure" meaning ``y >= limit_hz``:
    ``false_secure_rate`` = share of the truly insecure points predicted secure (NaN if none is
    insecure), ``false_alarm_rate`` = share of the truly secure points predicted insecure (NaN if
    none is secure), ``accuracy``, and the counts ``n``, ``n_insecure``, ``n_false_secure``,
    ``n_false_alarm``.  Also ``n_parameters``.
    """
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    out = np.asarray(model.forward(x), dtype=np.float64).reshape(-1)
    n = y.size
    m: dict[str, float] = {}
    if model.output == "nadir_hz" and n:
        err = out - y
        ss_tot = float(np.sum((y - y.mean()) ** 2))
        m["mae_hz"] = float(np.mean(np.abs(err)))
        m["rmse_hz"] = float(np.sqrt(np.mean(err ** 2)))
        m["r2"] = 1.0 - float(np.sum(err ** 2)) / ss_tot if ss_tot > 0 else NAN
        m["conservative_share"] = float(np.mean(out <= y))
        m["max_over_prediction_hz"] = float(err.max())
    else:
        for key in ("mae_hz", "rmse_hz", "r2", "conservative_share", "max_over_prediction_hz"):
            m[key] = NAN
    secure = y >= limit_hz
    pred = out >= model.bound
    n_insecure = int((~secure).sum())
    n_false_secure = int((pred & ~secure).sum())
    n_false_alarm = int((~pred & secure).sum())
    m["false_secure_rate"] = n_false_secure / n_insecure if n_insecure else NAN
    m["false_alarm_rate"] = n_false_alarm / (n - n_insecure) if n - n_insecure else NAN
    m["accuracy"] = float(np.mean(pred == secure)) if n else NAN
    m["n"] = float(n)
    m["n_insecure"] = float(n_insecure)
    m["n_false_secure"] = float(n_false_secure)
    m["n_false_alarm"] = float(n_false_alarm)
    m["n_parameters"] = float(model.n_parameters)
    return m

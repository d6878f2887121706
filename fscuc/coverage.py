"""Coverage: does the training data cover the operating points the UC chose?

A learned constraint is only as good as its data where the optimiser goes.  The coverage of
a schedule is the share of its secured trips (the hour's largest unit, or every online unit)
whose feature vector lies inside the training data's support: its distance to the nearest
training sample is at most the 95th percentile of the training samples' own nearest-neighbour
distances (features standardised by the training data's spread, so MW and 0/1 columns
weigh alike).
"""
from __future__ import annotations

import numpy as np

from fscuc.closedloop import secured_trips
from fscuc.system.features import features, row_inputs

#: The training samples' own nearest-neighbour distance quantile that bounds the support.
SUPPORT_QUANTILE = 0.95


def support_share(x_train: np.ndarray, x_query: np.ndarray,
                  quantile: float = SUPPORT_QUANTILE) -> float | None:
    """Share of ``x_query`` rows inside the support of ``x_train`` (None: nothing to say)."""
    from scipy.spatial import cKDTree

    x_train = np.asarray(x_train, dtype=np.float64)
    x_query = np.asarray(x_query, dtype=np.float64)
    if len(x_train) < 3 or not len(x_query):
        return None
    scale = x_train.std(axis=0)
    scale[scale <= 1e-12] = 1.0
    tree = cKDTree(x_train / scale)
    own, _ = tree.query(x_train / scale, k=2)  # k=1 is the sample itself
    radius = float(np.quantile(own[:, 1], quantile))
    dist, _ = tree.query(x_query / scale, k=1)
    return float(np.mean(dist <= radius + 1e-12))


def schedule_features(feature_set: str, criterion: str, commitment: np.ndarray,
                      dispatch_mw: np.ndarray, load_mw: np.ndarray, wind_mw: np.ndarray,
                      pmax_mw: np.ndarray) -> np.ndarray:
    """Feature rows of every trip a schedule secures under ``criterion``."""
    u = (np.asarray(commitment) > 0.5).astype(np.int8)
    p = np.asarray(dispatch_mw, dtype=np.float64)
    rows, trips = secured_trips(u, p, criterion)
    ctx = row_inputs(feature_set, np.asarray(load_mw)[rows],
                     np.asarray(wind_mw).reshape(len(u), -1)[rows])
    return features(u[rows], p[rows], trips, feature_set=feature_set, pmax_mw=pmax_mw, **ctx)

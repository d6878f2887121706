"""The feature vector of eq. (2): the ONE function both training and the MILP use.

``x = [u_1 .. u_G, 0 .. P_trip .. 0]``: the commitment of every unit, then a slot per unit that
is zero except at the tripped unit, which holds its pre-contingency output (MW).  The feature
set ``paper+context`` appends the hour's system load and total injected wind (MW), which are
known data in the UC and so cost no binaries.

Tie rule for "the unit with the largest output" (eq. 3): the lowest unit index among online
units whose output is within ``TIE_TOL_MW`` of the maximum.  The MILP encodes exactly this
rule (see :mod:`fscuc.milp`), so an optimiser cannot pick a favourable tied unit.
"""
from __future__ import annotations

import numpy as np

from fscuc.types import TIE_TOL_MW

FEATURE_SETS = ("paper", "paper+context")


def largest_unit(commitment: np.ndarray, dispatch_mw: np.ndarray) -> np.ndarray:
    """Index of the largest-output online unit per row, ties to the lowest index (eq. 3)."""
    u = np.atleast_2d(np.asarray(commitment))
    p = np.where(u > 0, np.atleast_2d(np.asarray(dispatch_mw, dtype=np.float64)), -np.inf)
    top = p.max(axis=1, keepdims=True)
    near = p >= top - TIE_TOL_MW
    return np.argmax(near, axis=1).astype(np.int64)  # argmax of bool = first True


def n_features(n_units: int, feature_set: str = "paper") -> int:
    return 2 * n_units + (2 if feature_set == "paper+context" else 0)


def features(
    commitment: np.ndarray,
    dispatch_mw: np.ndarray,
    tripped: np.ndarray | None = None,
    *,
    feature_set: str = "paper",
    load_mw: np.ndarray | None = None,
    wind_mw: np.ndarray | None = None,
) -> np.ndarray:
    """Feature matrix [n, F] per eq. (2).

    :param commitment: [n, G] 0/1.
    :param dispatch_mw: [n, G] pre-contingency outputs.
    :param tripped: [n] index of the lost unit; ``None`` means the largest unit (eq. 3).
    :param feature_set: ``paper`` or ``paper+context`` (needs ``load_mw`` [n] and ``wind_mw``
        [n, W] or [n]).
    """
    if feature_set not in FEATURE_SETS:
        raise ValueError(f"unknown feature set {feature_set!r}; allowed: {', '.join(FEATURE_SETS)}")
    u = np.atleast_2d(np.asarray(commitment, dtype=np.float64))
    p = np.atleast_2d(np.asarray(dispatch_mw, dtype=np.float64))
    n, g = u.shape
    if tripped is None:
        tripped = largest_unit(u, p)
    tripped = np.asarray(tripped, dtype=np.int64).reshape(n)
    x = np.zeros((n, n_features(g, feature_set)))
    x[:, :g] = u
    rows = np.arange(n)
    x[rows, g + tripped] = p[rows, tripped]
    if feature_set == "paper+context":
        if load_mw is None or wind_mw is None:
            raise ValueError("feature set 'paper+context' needs load_mw and wind_mw")
        w = np.asarray(wind_mw, dtype=np.float64)
        x[:, 2 * g] = np.asarray(load_mw, dtype=np.float64).reshape(n)
        x[:, 2 * g + 1] = w.reshape(n, -1).sum(axis=1)
    return x

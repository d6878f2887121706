"""The feature vector of eq. (2): the ONE function both training and the MILP use.

``x = [u_1 .. u_G, 0 .. P_trip .. 0]``: the commitment of every unit, then a slot per unit that
is zero except at the tripped unit, which holds its pre-contingency output (MW).  The feature
set ``paper+context`` appends the hour's system load and total injected wind (MW), which are
known data in the UC and so cost no binaries.  The feature set ``headroom`` appends, for every
unit k, its headroom ``Pmax_k u_k - P_k`` (MW; what its governor could still give, including
the tripped unit's, which the network can tell from the slot) and the hour's load: the nadir
depends on how much the remaining units can pick up, which eq. (2) cannot see.  Every feature
is affine in the UC variables (u, P), so the MILP encodes it exactly.

Tie rule for "the unit with the largest output" (eq. 3): the lowest unit index among online
units whose output is within ``TIE_TOL_MW`` of the maximum.  The MILP encodes exactly this
rule (see :mod:`fscuc.milp`), so an optimiser cannot pick a favourable tied unit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fscuc.config import Key
from fscuc.types import TIE_TOL_MW

FEATURE_SETS = ("paper", "paper+context", "headroom")
#: A predictor's ``feature_set`` (``[[predictors]]``).
FEATURE_SET = Key("feature_set", FEATURE_SETS, "paper",
                  "the predictor's inputs: eq. (2) (`paper`: the commitment and the tripped "
                  "unit's output), with the hour's load and wind (`paper+context`), or with "
                  "every unit's headroom `Pmax·u − P` and the load (`headroom`)")


@dataclass(frozen=True)
class FeatureLayout:
    """Where the columns beyond ``[u, slots]`` sit, for the MILP's encoding of ``features()``.

    Falsy for ``paper`` (the network reads only the commitment and the trip slot), truthy
    when it reads more (the copies are then not 1-D in the slot)."""

    n_units: int
    load_col: int | None = None  # hour's load (data)
    wind_col: int | None = None  # total injected wind (a UC variable with curtailment)
    headroom_col: int | None = None  # first of n_units columns Pmax_k u_k - P_k
    pmax_mw: tuple[float, ...] = ()  # the units' true Pmax (headroom), not a region's cap

    def __bool__(self) -> bool:
        return self.load_col is not None or self.wind_col is not None \
            or self.headroom_col is not None


def feature_layout(feature_set: str, pmax_mw) -> FeatureLayout:
    g = len(pmax_mw)
    if feature_set == "paper":
        return FeatureLayout(g)
    if feature_set == "paper+context":
        return FeatureLayout(g, load_col=2 * g, wind_col=2 * g + 1)
    if feature_set == "headroom":
        return FeatureLayout(g, load_col=3 * g, headroom_col=2 * g,
                             pmax_mw=tuple(float(v) for v in pmax_mw))
    raise ValueError(f"unknown feature set {feature_set!r}; allowed: {', '.join(FEATURE_SETS)}")


def largest_unit(commitment: np.ndarray, dispatch_mw: np.ndarray) -> np.ndarray:
    """Index of the largest-output online unit per row, ties to the lowest index (eq. 3)."""
    u = np.atleast_2d(np.asarray(commitment))
    p = np.where(u > 0, np.atleast_2d(np.asarray(dispatch_mw, dtype=np.float64)), -np.inf)
    top = p.max(axis=1, keepdims=True)
    near = p >= top - TIE_TOL_MW
    return np.argmax(near, axis=1).astype(np.int64)  # argmax of bool = first True


def n_features(n_units: int, feature_set: str = "paper") -> int:
    extra = {"paper": 0, "paper+context": 2, "headroom": n_units + 1}
    return 2 * n_units + extra[feature_set]


def features(
    commitment: np.ndarray,
    dispatch_mw: np.ndarray,
    tripped: np.ndarray | None = None,
    *,
    feature_set: str = "paper",
    load_mw: np.ndarray | None = None,
    wind_mw: np.ndarray | None = None,
    pmax_mw: np.ndarray | None = None,
) -> np.ndarray:
    """Feature matrix [n, F] per eq. (2).

    :param commitment: [n, G] 0/1.
    :param dispatch_mw: [n, G] pre-contingency outputs.
    :param tripped: [n] index of the lost unit; ``None`` means the largest unit (eq. 3).
    :param feature_set: ``paper``, ``paper+context`` (needs ``load_mw`` [n] and ``wind_mw``
        [n, W] or [n]) or ``headroom`` (needs ``load_mw`` [n] and the units' ``pmax_mw`` [G]).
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
    elif feature_set == "headroom":
        if load_mw is None or pmax_mw is None:
            raise ValueError("feature set 'headroom' needs load_mw and pmax_mw")
        pmax = np.asarray(pmax_mw, dtype=np.float64).reshape(g)
        x[:, 2 * g:3 * g] = pmax * u - p
        x[:, 3 * g] = np.asarray(load_mw, dtype=np.float64).reshape(n)
    return x


def row_inputs(feature_set: str, load_mw, wind_mw) -> dict:
    """The per-row keyword arguments ``features()`` needs besides u and P for a feature set
    (``pmax_mw`` is per system, passed on its own)."""
    if feature_set == "paper+context":
        return {"load_mw": np.asarray(load_mw, float), "wind_mw": np.asarray(wind_mw, float)}
    if feature_set == "headroom":
        return {"load_mw": np.asarray(load_mw, float)}
    return {}

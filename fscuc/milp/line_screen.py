"""Which DC line-flow rows can bind: the exact flow range of each line over the hour's
relaxation, so that rows no dispatch can violate are never built.

A line's flow is linear in the injections, ``f = c_p . p + c_w . wind + c_s . shed - c_s . D``
(PTDF rows, load spread by share).  Over the box ``0 <= p <= Pmax`` (``Pmin`` for a unit the
initial state forces on, 0 for one forced off), ``0 <= wind <= available`` and
``0 <= shed <= D`` with the balance ``sum p + sum wind + shed = D``, its maximum is a
fractional knapsack: fill the balance with the largest coefficients first.  That is the LP
optimum of a relaxation of every UC hour, so a side whose extreme stays inside the rating is
redundant for every formulation.  Line-hours with a side that can bind: ``wecc179-wind``
398 of 5,160 (its UC's rows 13,872 -> 4,221), ``ieee39-wind`` 492 of 1,104.
"""
from __future__ import annotations

import numpy as np

#: A side is kept unless its extreme flow is this far inside the rating (MW): the knapsack is
#: exact, the margin only absorbs rounding.
KEEP_MARGIN_MW = 1e-3


def knapsack_max(coef: np.ndarray, lo: np.ndarray, hi: np.ndarray, total: float) -> np.ndarray:
    """Per row of ``coef`` [L, N]: ``max coef . x`` over ``lo <= x <= hi``, ``sum x = total``
    (``+inf`` where ``total`` is above ``sum hi``, ``nan`` where it is below ``sum lo``: no
    such x, the caller keeps the row)."""
    width = hi - lo
    rest = total - lo.sum()
    if rest < -1e-9:
        return np.full(coef.shape[0], np.nan)
    if rest > width.sum() + 1e-9:
        return np.full(coef.shape[0], np.inf)
    order = np.argsort(-coef, axis=1, kind="stable")
    c_sorted = np.take_along_axis(coef, order, axis=1)
    w_sorted = width[order]
    before = np.cumsum(w_sorted, axis=1) - w_sorted
    take = np.clip(rest - before, 0.0, w_sorted)
    return coef @ lo + (c_sorted * take).sum(axis=1)


def binding_sides(sf_units: np.ndarray, sf_wind: np.ndarray, sf_load: np.ndarray,
                  rating: np.ndarray, load_mw: float, p_lo: np.ndarray, p_hi: np.ndarray,
                  wind_lo: np.ndarray, wind_hi: np.ndarray, shed_hi: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """For one hour: (upper side can bind, lower side can bind), bool [L] each."""
    coef = np.concatenate([sf_units, sf_wind, sf_load[:, None]], axis=1)
    lo = np.concatenate([p_lo, wind_lo, [0.0]])
    hi = np.concatenate([p_hi, wind_hi, [shed_hi]])
    fixed = sf_load * load_mw
    f_max = knapsack_max(coef, lo, hi, load_mw) - fixed
    f_min = -knapsack_max(-coef, lo, hi, load_mw) - fixed
    up = ~(f_max <= rating - KEEP_MARGIN_MW)  # nan (no balance point) keeps the row
    dn = ~(f_min >= -rating + KEEP_MARGIN_MW)
    return up, dn

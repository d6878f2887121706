"""Cuts valid at every commitment, proven by a small MILP instead of by enumeration.

Branch-and-check's cuts ``s P_g <= alpha + beta . u`` must hold at every secure point of
unit g's trip: every integer commitment u (g online) and output P_g whose predicted nadir
is at least the bound.  Up to 12 units the table enumerates the commitments; beyond that,
:func:`max_secure` finds the smallest valid ``alpha`` for a given ``beta`` as the optimum of
one MILP over the commitment (G binaries), the output and the network (a binary per
neuron that can change sign: interval bounds on a box), solved by HiGHS to a 1e-9 gap.  Its
dual bound is what is returned, so an early stop still leaves a valid (larger) ``alpha``.

Only the eq. (2) features (``paper``): the copy reads the commitment and the tripped unit's
output.
"""
from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp

from fscuc.types import Layer

#: Proven answers by their arguments: a solve's largest-unit and its every-online-unit
#: stricter start, and a closed loop's rounds, ask the same MILPs again.
_CACHE: dict[bytes, float] = {}
_CACHE_MAX = 20000
_LOCK = threading.Lock()


def _key(layers, *parts) -> bytes:
    h = hashlib.blake2b(digest_size=20)
    for layer in layers:
        h.update(np.ascontiguousarray(layer.weight, float).tobytes())
        h.update(np.ascontiguousarray(layer.bias, float).tobytes())
    for part in parts:
        h.update(np.ascontiguousarray(part, float).tobytes())
    return h.digest()


def max_secure(layers: list[Layer], g: int, n_units: int, need: float, lo: float, hi: float,
               beta: np.ndarray | None = None, sign: float = 1.0,
               u_lo: np.ndarray | None = None, u_hi: np.ndarray | None = None,
               limit_s: float = 10.0, region: "Region | None" = None) -> float:
    """An upper bound (the optimum to 1e-9) of ``sign * P - beta . u`` over every u in
    {0, 1}^G with ``u_g = 1`` (within ``u_lo``/``u_hi``, and ``region``'s rows) and P in
    [lo, hi] whose network output with g tripped at P is >= ``need``; -inf if there is none
    (proven).  A MILP not finished in ``limit_s`` returns its dual bound: valid, only looser
    (+inf if it has none)."""
    G = n_units
    beta = np.zeros(G) if beta is None else np.asarray(beta, float)
    u_lo = np.zeros(G) if u_lo is None else np.asarray(u_lo, float).copy()
    u_hi = np.ones(G) if u_hi is None else np.asarray(u_hi, float).copy()
    u_lo[g] = u_hi[g] = 1.0
    if lo > hi or (u_lo > u_hi).any():
        return -np.inf
    extra = [] if region is None else region.rows(g)
    return cached(layers, _paper_inputs(layers, g, G, lo, hi, beta, sign, u_lo, u_hi, extra),
                  need, limit_s)


def cached(layers, inp: "Inputs", need: float, limit_s: float) -> float:
    """:func:`solve_inputs`' answer, from the cache when the same MILP was proven before."""
    key = _key(layers, [need, inp.offset], inp.lo, inp.hi, inp.integer, inp.weight, inp.bias,
               inp.cost, *[np.r_[c, lo_r, hi_r] for c, lo_r, hi_r in inp.rows])
    with _LOCK:
        if key in _CACHE:
            return _CACHE[key]
    out, proven = solve_inputs(layers, inp, need, limit_s)
    if proven:
        with _LOCK:
            if len(_CACHE) >= _CACHE_MAX:
                _CACHE.clear()
            _CACHE[key] = out
    return out


@dataclass
class Inputs:
    """The columns a certification MILP puts under the network: bounds, which are integer,
    the first layer on them (``weight`` [N1, n] and ``bias``, constants folded in), rows on
    them (``(coefficients, low, high)``) and the objective ``cost`` (minimised; the answer
    is ``offset - min``)."""

    lo: np.ndarray
    hi: np.ndarray
    integer: np.ndarray
    weight: np.ndarray
    bias: np.ndarray
    rows: list
    cost: np.ndarray
    offset: float = 0.0


def _paper_inputs(layers, g, G, lo, hi, beta, sign, u_lo, u_hi, extra) -> "Inputs":
    """:func:`max_secure`'s columns: the commitment and P, which sits in g's slot (every
    other slot is 0)."""
    w1 = layers[0].weight
    rows = [(np.r_[cu, cp], lo_r, hi_r) for cu, cp, lo_r, hi_r in extra]
    return Inputs(np.r_[u_lo, lo], np.r_[u_hi, hi], np.r_[np.ones(G), 0.0],
                  np.hstack([w1[:, :G], w1[:, G + g][:, None]]), layers[0].bias, rows,
                  np.r_[beta, -sign])  # min beta . u - sign P


def solve_inputs(layers, inp: Inputs, need: float, limit_s: float,
                 point: list | None = None) -> tuple[float, bool]:
    """``offset - min cost . x`` over the columns ``inp`` and every neuron (a binary per
    neuron that can change sign: interval big-M on the box) with the network's output >=
    ``need``, by HiGHS to a 1e-9 gap; (the answer, whether it is proven).  Infeasible:
    -inf (proven); stopped early: from the dual bound (valid, looser; +inf without one).
    ``point``: a list that gets the input columns of the best point found (tests)."""
    n_in = len(inp.lo)
    cols_lo, cols_hi = list(inp.lo), list(inp.hi)
    integer = [int(v) for v in inp.integer]
    rows, r_lo, r_hi = [], [], []
    for coef, lo_r, hi_r in inp.rows:
        coef = np.asarray(coef, float)
        rows.append({int(k): float(coef[k]) for k in np.nonzero(coef)[0]})
        r_lo.append(float(lo_r))
        r_hi.append(float(hi_r))
    prev = None  # (first column, count) of the previous layer's h
    z_w, z_b = inp.weight, inp.bias
    box_lo, box_hi = np.asarray(inp.lo, float), np.asarray(inp.hi, float)
    for li, layer in enumerate(layers):
        wp, wn = np.maximum(z_w, 0.0), np.minimum(z_w, 0.0)
        zl = wp @ box_lo + wn @ box_hi + z_b
        zh = wp @ box_hi + wn @ box_lo + z_b
        if li == len(layers) - 1:  # the output >= need
            rows.append(_row(z_w[0], prev, 1.0, None))
            r_lo.append(need - float(z_b[0]))
            r_hi.append(np.inf)
            break
        n = len(z_b)
        h0 = len(cols_lo)
        # h_j (continuous) then s_j (binary) for every neuron
        cols_lo += [0.0] * n + [0.0] * n
        cols_hi += list(np.maximum(zh, 0.0)) + [1.0] * n
        integer += [0] * n + [1] * n
        for j in range(n):
            hj, sj = h0 + j, h0 + n + j
            if zh[j] <= 0:  # never active
                cols_hi[hj] = 0.0
                cols_hi[sj] = 0.0
                continue
            if zl[j] >= 0:  # always active: h = z
                cols_lo[sj] = 1.0
                rows.append(_row(z_w[j], prev, -1.0, {hj: 1.0}))
                r_lo.append(float(z_b[j]))
                r_hi.append(float(z_b[j]))
                continue
            # h >= z;  h <= z - zl (1 - s);  h <= zh s
            rows.append(_row(z_w[j], prev, -1.0, {hj: 1.0}))
            r_lo.append(float(z_b[j]))
            r_hi.append(np.inf)
            rows.append(_row(z_w[j], prev, -1.0, {hj: 1.0, sj: -float(zl[j])}))
            r_lo.append(-np.inf)
            r_hi.append(float(z_b[j]) - float(zl[j]))
            rows.append({hj: 1.0, sj: -float(zh[j])})
            r_lo.append(-np.inf)
            r_hi.append(0.0)
        prev = (h0, n)
        box_lo, box_hi = np.maximum(zl, 0.0), np.maximum(zh, 0.0)
        z_w, z_b = layers[li + 1].weight, layers[li + 1].bias
    n_cols = len(cols_lo)
    a = np.zeros((len(rows), n_cols))
    for i, r in enumerate(rows):
        for k, v in r.items():
            a[i, k] += v
    c = np.zeros(n_cols)
    c[:n_in] = inp.cost
    res = milp(c, constraints=[LinearConstraint(a, r_lo, r_hi)],
               bounds=Bounds(cols_lo, cols_hi), integrality=np.asarray(integer, np.int8),
               options={"mip_rel_gap": 1e-9, "time_limit": float(limit_s)})
    if res.status == 2:  # infeasible: no secure point at all
        return -np.inf, True
    if point is not None and res.x is not None:
        point.append(np.asarray(res.x[:n_in], float))
    low = getattr(res, "mip_dual_bound", None)
    if low is None or not np.isfinite(low):
        if res.x is None:  # stopped with nothing known: no bound (+inf)
            return np.inf, False
        low = float(res.fun)
    return inp.offset - float(low), res.status == 0


@dataclass(frozen=True)
class Region:
    """What every feasible schedule of some hours implies for a trip (u, P_g): the balance
    ``sum_k p_k = load - wind - shed`` with ``Pmin_k u_k <= p_k <= Pmax_k u_k`` gives

        sum_{k != g} Pmax_k u_k + P_g >= cover_mw   (load - most wind - most shed)
        sum_{k != g} Pmin_k u_k + P_g <= floor_mw   (load - least wind)

    A cut certified over a region holds in every hour whose own region lies inside it (a
    larger ``cover_mw``, a smaller ``floor_mw``)."""

    pmin_mw: tuple[float, ...]
    pmax_mw: tuple[float, ...]
    cover_mw: float
    floor_mw: float

    def rows(self, g: int) -> list[tuple[np.ndarray, float, float, float]]:
        """The rows (u coefficients, P coefficient, low, high) for unit g's trip."""
        pmax, pmin = np.array(self.pmax_mw), np.array(self.pmin_mw)
        pmax[g] = pmin[g] = 0.0
        return [(pmax, 1.0, self.cover_mw, np.inf), (pmin, 1.0, -np.inf, self.floor_mw)]

    def holds_in(self, other: "Region") -> bool:
        """Whether every trip of ``other``'s hours lies in this region."""
        return other.cover_mw >= self.cover_mw - 1e-9 and other.floor_mw <= self.floor_mw + 1e-9


def _row(w: np.ndarray, prev, scale: float, extra: dict | None) -> dict:
    """``scale * (w . inputs)`` as a sparse row, inputs the (u, P) columns (first layer,
    ``prev`` None) or the previous layer's h columns; plus ``extra`` {column: value}."""
    row: dict[int, float] = {}
    first = 0 if prev is None else prev[0]
    for k in np.nonzero(w)[0]:
        row[first + int(k)] = scale * float(w[k])
    for k, v in (extra or {}).items():
        row[k] = row.get(k, 0.0) + v
    return row

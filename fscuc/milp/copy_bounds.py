"""Exact bounds of one gated copy of the ``tight`` formulation by enumerating the hour's
integer commitments (eq. 2 features, no context): its active and inactive regions, its
secure output cap and its envelope cut (see :func:`gated_copy_bounds`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fscuc.milp.bounds import HourPolytope
from fscuc.milp.envelopes import finish_envelope
from fscuc.milp.kinks import (commitments, enum_bounds, largest_range, max_secure_1d,
                              pad_bounds, trip_range)
from fscuc.types import Layer


@dataclass
class CopyBounds:
    """Exact bounds for one gated copy (unit g's trip, :func:`gated_copy_bounds`)."""

    on_full: list | None  # every integer point of the active region (for presolve)
    on: list | None  # the active points the model's caps and envelope cuts admit (big-M)
    off: list | None  # the inactive region
    cap: float | None  # the largest output at which g's trip can be secure
    envelope: tuple | None  # (alpha, beta, (us, ps, scale)): P_g <= alpha + beta . u
    out_max: float = -np.inf  # the largest network output while active (unpadded)


def gated_copy_bounds(layers: list[Layer], poly: HourPolytope, g: int, need: float, *,
                      largest: bool, tie_mw: float, top_cut: tuple | None = None,
                      envelope: bool = True) -> CopyBounds | None:
    """Bounds for the copy of unit g's trip by enumerating the hour's integer commitments
    (``tight`` formulation, eq. 2 features without context).  The copy reads the others'
    commitment, the constant 1 for g and its slot s; per commitment s ranges over an interval
    (every-online-unit: the balance; largest-unit: also nobody above s + tie), the network
    is piecewise linear in s, and so every bound is exact (:func:`enum_bounds`).

    Active region: u_g = 1 (every-online-unit) or mu_g = 1 (largest-unit).  ``on`` only covers
    the points the model admits with the gate on: s <= the secure ``cap``, the envelope cut
    returned here (every-online-unit) or ``top_cut`` = (alpha, beta), the hour's largest-output
    cut (largest-unit) — valid big-M because every other point is cut off by those rows
    (which the caller must add).  Inactive: u_g = 0 and s = Pmin_g (every-online-unit) or any
    commitment with s free in [Pmin_g, Pmax_g] (largest-unit).  None if too many units."""
    rows = commitments(poly)
    if rows is None:
        return None
    n = len(poly.pmin_mw)
    pmin, pmax = poly.pmin_mw, poly.pmax_mw
    w1, b1 = layers[0].weight, layers[0].bias
    ws = w1[:, n + g]

    def z0_of(u):
        x = u.copy()
        x[:, g] = 1.0
        return x @ w1[:, :n].T + b1

    on_rows = rows[rows[:, g] > 0]
    others = [k for k in range(n) if k != g]
    if largest:
        lo_p, hi_p = largest_range(poly, on_rows, g, tie_mw)
    else:
        lo_p, hi_p = trip_range(poly, on_rows, g)
    z0 = z0_of(on_rows)
    on_full = enum_bounds(layers, z0, ws, lo_p, hi_p, pad=False)
    out_max = -np.inf if on_full is None else float(on_full[-1][1][0])
    on_full = None if on_full is None else pad_bounds(on_full)
    pbar = max_secure_1d(layers, z0, ws, lo_p, hi_p, need) if len(on_rows) else np.zeros(0)
    fin = np.isfinite(pbar)
    cap = float(pbar[fin].max()) if fin.any() else None
    env = None
    top = hi_p.copy()
    if cap is not None:
        top = np.minimum(top, cap)
        if not largest and envelope:
            env = finish_envelope(on_rows[:, others], pbar, others, n, g, poly)
            if env is not None:
                top = np.minimum(top, env[0] + on_rows @ env[1])
        if largest and top_cut is not None:
            top = np.minimum(top, top_cut[0] + on_rows @ top_cut[1])
    on = enum_bounds(layers, z0, ws, lo_p, top) if cap is not None else None
    if largest:
        off_rows = rows
        lo_o, hi_o = np.full(len(rows), pmin[g]), np.full(len(rows), pmax[g])
    else:
        off_rows = rows[rows[:, g] == 0]
        lo_o = hi_o = np.full(len(off_rows), pmin[g])
    off = enum_bounds(layers, z0_of(off_rows), ws, lo_o, hi_o) if len(off_rows) else None
    return CopyBounds(on_full, on, off, cap, env, out_max)

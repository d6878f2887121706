"""Per-hour hull cuts for the every-online-unit branch-and-check master.

For one hour, the commitments the hour allows are enumerated
(:class:`fscuc.milp.cap_table.CapTable`), and with each commitment ``c`` every online unit's
output is confined to its exact secure interval ``[L_cg, H_cg]`` (``L`` and ``H`` also hold
Pmin and Pmax).  The hour's secure set is the union
over ``c`` of ``{u = c, L_c <= P <= H_c}``; its convex hull is the projection of

    u = sum_c lambda_c c,   sum_c lambda_c H_c >= P >= sum_c lambda_c L_c,
    sum_c lambda_c = 1,     lambda >= 0.

With u binary only ``lambda = e_c`` fits, so this is exact; in the LP it is far stronger than
the per-unit envelope cuts, because one ``lambda`` serves every unit of the hour at once (a
fractional commitment cannot lend the same inertia to each unit separately).  Embedding the
``lambda`` columns (about 6,000 for a day) made the master's LPs slow; instead each root round
solves, per hour, the LP that measures how far the master's LP point is from the hull, and
its duals give a cut ``phi(u, P) <= 0`` valid on the whole hull (LP duality: the dual is
feasible whatever the point) that the point violates by the distance.

Measured (every-online-unit, 8 neurons, CBC, idle): root LP 1,399,980 with envelope
separation -> 1,411,985 with these cuts (the optimum 1,423,766), the master 4-5 s instead of
6-14 s.  See docs/milp.md.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import mip
import numpy as np

from fscuc.milp import lp

#: A point closer to the hull than this (MW, u rows scaled by Pmax) gets no cut.
TOL_MW = 0.5


@dataclass
class HourSet:
    """One hour's commitments with a secure dispatch and their output intervals."""

    t: int
    rows: np.ndarray  # [C, G] 0/1
    hi: np.ndarray  # [C, G] the largest secure output (0 offline)
    lo: np.ndarray  # [C, G] the smallest
    floors: np.ndarray  # [G] bool: some lo above Pmin (the lower rows are needed)


def hour_sets(table) -> dict[int, HourSet]:
    """Per hour where the frequency constraint binds: its :class:`HourSet` (every-online-unit
    tables only: the selection is the commitment itself)."""
    uc, G = table.uc, table.G
    pmin = np.asarray(uc.system.units.pmin_mw, float)
    pmax = np.asarray(uc.system.units.pmax_mw, float)
    out: dict[int, HourSet] = {}
    for t, rows in table.hour_rows.items():
        hi = rows * pmax[None, :]
        lo = rows * pmin[None, :]
        ok = np.ones(len(rows), dtype=bool)
        for g in range(G):
            on = rows[:, g] > 0.5
            key = (t, g)
            if not on.any():
                continue
            if key not in table.rows:  # no row: the unit cannot be online here
                ok &= ~on
                continue
            b, a = table.b_up(key), table.a_dn(key)  # rows[on] is table.rows[key], in order
            fin = np.isfinite(b)
            idx = np.flatnonzero(on)
            ok[idx[~fin]] = False
            hi[idx[fin], g] = np.minimum(pmax[g], b[fin])
            lo[idx[fin], g] = np.maximum(pmin[g], a[fin])
        poly = table.polys[t]
        need_lo = poly.load_mw - poly.wind_hi_mw - poly.shed_max_mw
        need_hi = poly.load_mw - poly.wind_lo_mw
        ok &= (hi.sum(axis=1) >= need_lo - 1e-6) & (lo.sum(axis=1) <= need_hi + 1e-6)
        binds = (not ok.all()) or bool((hi < rows * pmax - 1e-6).any()) or \
            bool((lo > rows * pmin + 1e-6).any())
        if not binds or not ok.any():
            continue  # nothing to cut (no secure commitment: the static rows say so)
        floors = (lo[ok] > rows[ok] * pmin + 1e-6).any(axis=0)
        out[t] = HourSet(t, rows[ok], hi[ok], lo[ok], floors)
    return out


def _cut(hs: HourSet, u_val: np.ndarray, p_val: np.ndarray, pmax: np.ndarray):
    """(coef_u, coef_p, const) of ``coef_u . u + coef_p . P + const <= 0`` violated by the
    point by more than TOL_MW, or None (the point is within TOL_MW of the hour's hull)."""
    R, H, L = hs.rows, hs.hi, hs.lo
    n, G = R.shape
    one = np.ones((G, 1))
    fl = np.flatnonzero(hs.floors)
    # min z: |Pmax_g (sum lambda c_g - u_g)| <= z, sum lambda H_g >= P_g - z,
    # sum lambda L_g <= P_g + z (units with floors), sum lambda = 1
    a_ub = [np.hstack([pmax[:, None] * R.T, -one]), np.hstack([-pmax[:, None] * R.T, -one]),
            np.hstack([-H.T, -one])]
    b_ub = [pmax * u_val, -pmax * u_val, -p_val]
    if len(fl):
        a_ub.append(np.hstack([L[:, fl].T, -np.ones((len(fl), 1))]))
        b_ub.append(p_val[fl])
    res = lp.linprog(np.r_[np.zeros(n), 1.0], np.vstack(a_ub), np.concatenate(b_ub),
                     np.r_[np.ones(n), 0.0][None, :], [1.0])
    if res.status != 0 or res.fun <= TOL_MW:
        return None
    # z* = y0 + w . b_ub(u*, P*) and the duals stay feasible for any (u, P): phi <= z(u, P),
    # which is 0 on the hull.
    y0 = float(res.eq_duals[0])
    w = res.ub_duals
    w1, w2, w3 = w[:G], w[G:2 * G], w[2 * G:3 * G]
    coef_u = (w1 - w2) * pmax
    coef_p = -w3
    if len(fl):
        coef_p[fl] += w[3 * G:]
    # float64 safety: the cut must hold at every vertex (c, P at the worst end of [L, H])
    worst = y0 + R @ coef_u + np.where(coef_p > 0, H * coef_p, L * coef_p).sum(axis=1)
    const = y0 - max(0.0, float(worst.max())) - 1e-7 * (1.0 + abs(y0))
    return coef_u, coef_p, const


def _inside_vertex(hs: HourSet, u_val: np.ndarray, p_val: np.ndarray) -> bool:
    """An integral u whose commitment is in the set, with P inside its box: in the hull,
    no LP needed."""
    c = np.rint(u_val)
    if np.abs(u_val - c).max() > 1e-6:
        return False
    hit = np.flatnonzero((hs.rows == c[None, :]).all(axis=1))
    if not len(hit):
        return False
    i = hit[0]
    return bool((p_val <= hs.hi[i] + TOL_MW).all() and (p_val >= hs.lo[i] - TOL_MW).all())


def separate(uc, sets: dict[int, HourSet], max_rounds: int, budget_s: float,
             rounds) -> dict:
    """Root rounds: solve the master's LP, add every hour's hull cut the LP point violates,
    repeat while the bound rises by >= 1e-5 (relative), at most ``max_rounds``.  ``rounds``
    is the shared loop (:func:`fscuc.milp.rounds.root_rounds`)."""
    t0 = time.perf_counter()
    m, G = uc.model, uc.system.units.count
    pmax = np.asarray(uc.system.units.pmax_mw, float)
    count = {"cuts": 0, "lps": 0}

    def add_cuts() -> int:
        new = 0
        for t, hs in sets.items():
            u_val = np.array([v.x for v in uc.u[t]], dtype=np.float64)
            p_val = np.array([v.x for v in uc.p[t]], dtype=np.float64)
            if _inside_vertex(hs, u_val, p_val):
                continue
            count["lps"] += 1
            cut = _cut(hs, u_val, p_val, pmax)
            if cut is None:
                continue
            cu, cp, c0 = cut
            m.add_constr(mip.xsum(float(cu[g]) * uc.u[t][g] for g in range(G)
                                  if abs(cu[g]) > 1e-12)
                         + mip.xsum(float(cp[g]) * uc.p[t][g] for g in range(G)
                                    if abs(cp[g]) > 1e-12) + float(c0) <= 0.0,
                         name=f"hull_{t}_{count['cuts']}")
            count["cuts"] += 1
            new += 1
        return new

    bounds, added = rounds(m, max_rounds, budget_s, 1e-5, add_cuts)
    return {"hull_hours": len(sets), "hull_cuts": added, "hull_lps": count["lps"],
            "hull_lp_bounds": bounds, "cut_s": time.perf_counter() - t0}

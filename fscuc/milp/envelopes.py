"""Envelope cuts: valid rows ``P_g <= alpha + beta . u`` (a unit's output while its trip
is the constrained one) and ``max_k P_k <= alpha + beta . u`` (the hour's largest output,
largest-unit) fitted above the largest secure output of every secure commitment (an LP,
:func:`fit_envelope`).  They carry the network into the commitment and lift the root LP.
"""
from __future__ import annotations

import numpy as np

from fscuc.milp import lp
from fscuc.milp.bounds import HourPolytope, context_layout, interval_batch
from fscuc.milp.kinks import commitments, largest_range, max_secure_1d, trip_range
from fscuc.types import Layer


def secure_envelope(layers: list[Layer], poly: HourPolytope, g: int, context: bool,
                    need: float, n_grid: int = 24, max_units: int = 12,
                    max_work: float = 5e6):
    """A valid cut ``P_g <= alpha + beta . u_others`` while unit g trips (eq. 2 slot g).

    Every integer commitment of the other units that the hour allows is enumerated; for each,
    the output range of g that the balance allows is split into ``n_grid`` pieces and the
    network's output is bounded on each piece by interval arithmetic (the commitment fixed, so
    the boxes are thin).  ``pbar(u)`` = the upper end of the highest piece that may be secure
    (>= the largest secure output: valid).  The cut is the linear function closest above
    ``pbar`` on the secure commitments (an LP).  Returns ``(alpha, beta [G], pbar_min)`` with
    ``beta[g] = 0``, or None (too many units, too much work, nothing to cut)."""
    n_units = len(poly.pmin_mw)
    others = [k for k in range(n_units) if k != g]
    rows = commitments(poly, max_units + 1)  # poly has g online: rows[:, g] = 1
    if rows is None:
        return None
    lo_p, hi_p = trip_range(poly, rows, g)
    ok = lo_p <= hi_p + 1e-9
    u, lo_p, hi_p = rows[ok][:, others], lo_p[ok], np.maximum(hi_p[ok], lo_p[ok])
    if not len(u):
        return None
    w1, b1 = layers[0].weight, layers[0].bias
    full = np.zeros((len(u), n_units))
    full[:, others] = u
    full[:, g] = 1.0
    base = full @ w1[:, :n_units].T + b1  # [U, H]
    ws = w1[:, n_units + g]
    if not context:  # the slot is the only free input: the exact largest secure output
        return finish_envelope(u, max_secure_1d(layers, base, ws, lo_p, hi_p, need),
                                others, n_units, g, poly)
    if context_layout(context, n_units).headroom_col is not None:
        return None  # not yet: the others' outputs are free inputs too (no cut: still valid)
    # Work ~ commitments x pieces x weights: fewer pieces for big networks (coarser, valid).
    n_grid = min(n_grid, int(max_work / (len(u) * sum(l.weight.size for l in layers))))
    if n_grid < 4:
        return None
    # Context: load is data; the injected wind anywhere in its range.
    wl, ww = w1[:, 2 * n_units], w1[:, 2 * n_units + 1]
    base = base + wl * poly.load_mw
    z_ctx_lo = np.minimum(ww * poly.wind_lo_mw, ww * poly.wind_hi_mw)
    z_ctx_hi = np.maximum(ww * poly.wind_lo_mw, ww * poly.wind_hi_mw)
    frac = np.linspace(0.0, 1.0, n_grid + 1)
    edges = lo_p[:, None] + (hi_p - lo_p)[:, None] * frac[None, :]  # [U, n+1]
    a, b = edges[:, :-1].reshape(-1), edges[:, 1:].reshape(-1)
    bz = np.repeat(base, n_grid, axis=0)
    za, zb = bz + a[:, None] * ws, bz + b[:, None] * ws
    z_lo = np.minimum(za, zb) + z_ctx_lo
    z_hi = np.maximum(za, zb) + z_ctx_hi
    _, y_hi = interval_batch(layers, z_lo, z_hi)
    may = (y_hi >= need).reshape(len(u), n_grid)
    secure = may.any(axis=1)
    if not secure.any():
        return None
    top = n_grid - 1 - np.argmax(may[:, ::-1], axis=1)
    pbar = np.where(secure, edges[np.arange(len(u)), top + 1], -np.inf)
    return finish_envelope(u, pbar, others, n_units, g, poly)


def finish_envelope(u, pbar, others, n_units, g, poly):
    """The closest linear cut above ``pbar`` (-inf: insecure commitment) for unit g."""
    secure = np.isfinite(pbar)
    if not secure.any():
        return None
    us, ps = u[secure], pbar[secure]
    res = fit_envelope(us, ps, float(poly.pmax_mw[g]))
    if res is None:
        return None
    alpha, coef = res
    beta = np.zeros(n_units)
    beta[others] = coef
    if (alpha + us @ coef).min() >= poly.pmax_mw[g] - 1e-6:
        return None  # implied by P_g <= Pmax_g
    full = np.ones((len(us), n_units))  # u_g = 1 whenever the cut is active
    full[:, others] = us
    return alpha, beta, (full, ps, float(poly.pmax_mw[g]))


def fit_envelope(us: np.ndarray, ps: np.ndarray, scale: float,
                  at: np.ndarray | None = None):
    """min sum (alpha + beta.u) over rows s.t. alpha + beta.u >= ps: the closest linear
    function above ``ps`` (an LP); alpha lifted so every row holds in float64.  With ``at``
    (a fractional commitment, e.g. the LP optimum) the fit is lowest there: a separating
    cut."""
    c = np.r_[len(us), us.sum(axis=0)]
    if at is not None:
        c = 0.02 * c / len(us) + np.r_[1.0, at]
    a_ub = -np.hstack([np.ones((len(us), 1)), us])
    res = lp.linprog(c, a_ub, -ps, lb=-20 * scale, ub=20 * scale)
    if res.status != 0:
        return None
    coef = res.x
    slack = (coef[0] + us @ coef[1:]) - ps
    return float(coef[0] - min(0.0, slack.min()) + 1e-6), coef[1:]


def largest_envelope(layers: list[Layer], poly: HourPolytope, context: bool, need: float,
                     tie_mw: float, n_grid: int = 24, max_units: int = 12,
                     max_work: float = 1.2e8):
    """A valid cut ``max_k P_k <= alpha + beta . u`` for the largest-unit criterion.

    For every integer commitment u the hour allows and every online unit g that may be the
    largest, the output range of g (others at most P_g + tie, the balance met) is split into
    pieces bounded by interval arithmetic, as in :func:`secure_envelope`; ``pbar(u)`` is the
    highest output any of them may trip securely.  No mu is involved, so the cut stays strong
    when the relaxation spreads mu.  Returns ``(alpha, beta [G])`` or None."""
    n_units = len(poly.pmin_mw)
    u = commitments(poly, max_units)  # the ones the balance rules out are never reached
    if u is None or not len(u):
        return None
    if context and context_layout(context, n_units).headroom_col is not None:
        return None  # not yet: the others' outputs are free inputs too (no cut: still valid)
    if context:
        n_grid = min(n_grid, int(max_work / (len(u) * n_units
                                             * sum(l.weight.size for l in layers))))
        if n_grid < 4:
            return None
    pmin, pmax = poly.pmin_mw, poly.pmax_mw
    w1, b1 = layers[0].weight, layers[0].bias
    base = u @ w1[:, :n_units].T + b1
    z_ctx_lo = z_ctx_hi = 0.0
    if context:
        wl, ww = w1[:, 2 * n_units], w1[:, 2 * n_units + 1]
        base = base + wl * poly.load_mw
        z_ctx_lo = np.minimum(ww * poly.wind_lo_mw, ww * poly.wind_hi_mw)
        z_ctx_hi = np.maximum(ww * poly.wind_lo_mw, ww * poly.wind_hi_mw)
    frac = np.linspace(0.0, 1.0, n_grid + 1)
    pbar = np.full(len(u), -np.inf)
    pbar[u.sum(axis=1) == 0] = 0.0  # nobody online (all load shed): nothing trips
    for g in range(n_units):
        rows = np.flatnonzero(u[:, g] > 0)
        if not len(rows):
            continue
        ug = u[rows]
        if not context:  # exact: the output range where g is the largest, then the network
            lo_s, hi_s = largest_range(poly, ug, g, tie_mw)
            top = max_secure_1d(layers, base[rows], w1[:, n_units + g], lo_s, hi_s, need)
            pbar[rows] = np.maximum(pbar[rows], top + tie_mw)  # a tied unit may sit above
            continue
        edges = pmin[g] + (pmax[g] - pmin[g]) * frac  # [n+1]
        a, b = edges[:-1], edges[1:]
        # piece feasibility (a superset): others fit below b + tie, the balance can be met
        others_on = ug.copy()
        others_on[:, g] = 0.0
        cap_hi = np.minimum(pmax[None, None, :], (b + tie_mw)[None, :, None])  # [1, n, G]
        top = b[None, :] + (others_on[:, None, :] * cap_hi).sum(axis=2)
        fits = np.all((others_on[:, None, :] == 0) | (pmin[None, None, :]
                                                      <= (b + tie_mw)[None, :, None]), axis=2)
        feas = (top >= poly.load_mw - poly.wind_hi_mw - poly.shed_max_mw - 1e-9) \
            & ((a[None, :] + (others_on @ pmin)[:, None]) <= poly.load_mw - poly.wind_lo_mw
               + 1e-9) & fits
        ws = w1[:, n_units + g]
        bz = np.repeat(base[rows], n_grid, axis=0)
        aa, bb = np.tile(a, len(rows)), np.tile(b, len(rows))
        za, zb = bz + aa[:, None] * ws, bz + bb[:, None] * ws
        _, y_hi = interval_batch(layers, np.minimum(za, zb) + z_ctx_lo,
                                  np.maximum(za, zb) + z_ctx_hi)
        may = (y_hi >= need).reshape(len(rows), n_grid) & feas
        has = may.any(axis=1)
        topi = n_grid - 1 - np.argmax(may[:, ::-1], axis=1)
        pg = np.where(has, b[topi] + tie_mw, -np.inf)  # a tied unit may sit tie_mw above
        pbar[rows] = np.maximum(pbar[rows], pg)
    secure = np.isfinite(pbar)
    if not secure.any():
        return None
    fit = fit_envelope(u[secure], pbar[secure], float(pmax.max()))
    if fit is None:
        return None
    alpha, beta = fit
    if (alpha + u[secure] @ beta).min() >= pmax.max() - 1e-6:
        return None
    return alpha, beta, (u[secure], pbar[secure], float(pmax.max()))

"""The network along one input, exactly: for a fixed commitment a copy's first-layer
pre-activation is ``z0 + ws * s`` in the one free input s (the trip slot), so the network is
piecewise linear in s with kinks found layer by layer (:func:`_kink_points`) and every bound,
largest secure output and secure interval is read off the kink points exactly.  Also the
hour's integer commitments (:func:`commitments`) and the output range each allows
(:func:`trip_range`, :func:`largest_range`): the rows these functions evaluate.
"""
from __future__ import annotations

import numpy as np

from fscuc.milp.bounds import HourPolytope
from fscuc.types import Layer


def _chunk_rows(layers: list[Layer]) -> int:
    width = max(sum(layer.weight.shape[0] for layer in layers), 1)
    if len(layers) == 2:  # one hidden layer: [rows, width] arrays only
        return max(1, int(2e6 // width))
    return max(1, int(2e6 // (width * width)))  # rows per chunk: bounded memory


def pts_forward(layers: list[Layer], z0: np.ndarray, ws: np.ndarray, points: np.ndarray,
                 upto: int) -> np.ndarray:
    """Pre-activations [U, P, H] of layer ``upto`` at the scalar inputs ``points`` [U, P]."""
    z = z0[:, None, :] + points[..., None] * ws
    for layer in layers[1:upto + 1]:
        z = np.maximum(z, 0.0) @ layer.weight.T + layer.bias
    return z


def _rowwise_count_le(keys: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Per row r, for each query q[r, j]: how many of keys[r, :] are <= q[r, j] (keys sorted
    per row, finite; queries finite).  One flat searchsorted with row offsets."""
    span = float(max(np.abs(keys).max(initial=0.0), np.abs(q).max(initial=0.0))) * 2.0 + 1.0
    off = np.arange(len(keys))[:, None] * span * 2.0
    flat = (keys + off).ravel()
    idx = np.searchsorted(flat, (q + off).ravel(), side="right").reshape(q.shape)
    return idx - np.arange(len(keys))[:, None] * keys.shape[1]


def _output_1layer(layers: list[Layer], z0: np.ndarray, ws: np.ndarray, pts: np.ndarray,
                   lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """y at the points [U, P] of a one-hidden-layer network, without the [U, P, H] tensor:
    neuron n is active right of its kink (ws_n > 0) or left of it (ws_n < 0), so the active
    intercepts and slopes at a point are prefix sums over the kinks sorted per row."""
    w2, b2 = layers[1].weight[0], float(layers[1].bias[0])
    q = np.where(np.isnan(pts), lo[:, None], pts)
    y = np.full(q.shape, b2)
    zero = ws == 0.0
    if zero.any():
        y += (np.maximum(z0[:, zero], 0.0) @ w2[zero])[:, None]
    for sign in (1.0, -1.0):
        sel = ws * sign > 0
        if not sel.any():
            continue
        k = -z0[:, sel] / ws[sel]
        k = np.clip(k, (lo - 1.0)[:, None], (hi + 1.0)[:, None])  # outside: all or nothing
        order = np.argsort(k, axis=1)
        ks = np.take_along_axis(k, order, axis=1)
        ci = np.take_along_axis(z0[:, sel] * w2[sel], order, axis=1)
        cs = np.take_along_axis(np.broadcast_to(ws[sel] * w2[sel], k.shape), order, axis=1)
        zero_col = np.zeros((len(k), 1))
        ci = np.concatenate([zero_col, np.cumsum(ci, axis=1)], axis=1)
        cs = np.concatenate([zero_col, np.cumsum(cs, axis=1)], axis=1)
        n_le = _rowwise_count_le(ks, q)
        rows = np.arange(len(k))[:, None]
        if sign > 0:  # active where s >= kink: the first n_le sorted neurons
            y += ci[rows, n_le] + q * cs[rows, n_le]
        else:  # active where s <= kink: all but the first n_le (a neuron at its kink is 0)
            y += (ci[:, -1:] - ci[rows, n_le]) + q * (cs[:, -1:] - cs[rows, n_le])
    return np.where(np.isnan(pts), np.nan, y)


def _kink_points(layers: list[Layer], z0: np.ndarray, ws: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray) -> np.ndarray:
    """Sorted points [U, P] (NaN-padded) in [lo_r, hi_r], both ends included, holding every
    ReLU kink of row r's network in the scalar s (first-layer pre-activation z0[r] + ws s):
    between consecutive points every layer is linear in s.  Layer-1 kinks are -z0/ws; each
    deeper layer is linear between the earlier kinks, so its zero crossings are exact."""
    with np.errstate(divide="ignore", invalid="ignore"):
        kinks = -z0 / np.where(ws == 0.0, np.nan, ws)[None, :]
    pts = np.concatenate([lo[:, None], hi[:, None], kinks], axis=1)
    pts = np.where((pts >= lo[:, None]) & (pts <= hi[:, None]), pts, np.nan)

    def tidy(points):
        points = np.sort(points, axis=1)  # NaN last
        width = int(np.max(np.sum(~np.isnan(points), axis=1), initial=2))
        return points[:, :max(width, 2)]

    pts = tidy(pts)
    for l in range(1, len(layers) - 1):
        z = pts_forward(layers, z0, ws, pts, l)
        za, zb = z[:, :-1], z[:, 1:]
        cross = za * zb < 0
        sa, sb = pts[:, :-1, None], pts[:, 1:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = za / (za - zb)
            new = np.where(cross, sa + frac * (sb - sa), np.nan).reshape(len(pts), -1)
        pts = tidy(np.concatenate([pts, new], axis=1))
    return pts


def max_secure_1d(layers: list[Layer], z0: np.ndarray, ws: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray, need: float) -> np.ndarray:
    """Exact ``max {s in [lo_r, hi_r] : y_r(s) >= need}`` per row r (-inf where none), where
    ``y_r`` is the network with first-layer pre-activation ``z0[r] + ws * s`` (rows [U],
    z0 [U, H1]).  ``y_r`` is linear between the kink points of :func:`_kink_points`, so the
    answer is read off the segments exactly (rounded up by 1e-6 relative: valid)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    step = _chunk_rows(layers)
    if len(lo) > step:
        return np.concatenate([max_secure_1d(layers, z0[i:i + step], ws, lo[i:i + step],
                                             hi[i:i + step], need)
                               for i in range(0, len(lo), step)])
    ok = lo <= hi  # empty rows (lo > hi, possibly infinite) answer -inf
    if not ok.all():
        out = np.full(len(lo), -np.inf)
        if ok.any():
            out[ok] = max_secure_1d(layers, z0[ok], ws, lo[ok], hi[ok], need)
        return out
    pts = _kink_points(layers, z0, ws, lo, hi)
    if len(layers) == 2:
        y = _output_1layer(layers, z0, ws, pts, lo, hi)
    else:
        y = pts_forward(layers, z0, ws, pts, len(layers) - 1)[..., 0]
    ya, yb = y[:, :-1], y[:, 1:]
    sa, sb = pts[:, :-1], pts[:, 1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        cross_at = sa + (need - ya) / (yb - ya) * (sb - sa)
    cand = np.where(yb >= need, sb, np.where(ya >= need, cross_at, np.nan))
    single = np.where(y[:, 0] >= need, pts[:, 0], np.nan)  # lo == hi rows have one point
    best = np.fmax(np.nanmax(np.where(np.isnan(cand), -np.inf, cand), axis=1, initial=-np.inf),
                   np.where(np.isnan(single), -np.inf, single))
    best = np.where(ok, best, -np.inf)
    fin = np.isfinite(best)
    up = np.where(fin, best, 0.0)
    return np.where(fin, np.minimum(up + 1e-6 * (1.0 + np.abs(up)), hi), best)


def secure_span_1d(layers: list[Layer], z0: np.ndarray, ws: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray, need: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row r (as :func:`max_secure_1d`, exact, not rounded): the smallest and largest
    secure s in [lo_r, hi_r] (both -inf where none) and whether every s between them is
    secure (the secure set is one interval).  ``y_r`` is linear between kink points, so the
    set is one interval exactly when no kink point strictly inside it is insecure."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    n = len(lo)
    a, b, one = np.full(n, -np.inf), np.full(n, -np.inf), np.ones(n, dtype=bool)
    ok = lo <= hi
    step = _chunk_rows(layers)
    idx = np.nonzero(ok)[0]
    for i in range(0, len(idx), step):
        r = idx[i:i + step]
        pts = _kink_points(layers, z0[r], ws, lo[r], hi[r])
        if len(layers) == 2:
            y = _output_1layer(layers, z0[r], ws, pts, lo[r], hi[r])
        else:
            y = pts_forward(layers, z0[r], ws, pts, len(layers) - 1)[..., 0]
        ya, yb, sa, sb = y[:, :-1], y[:, 1:], pts[:, :-1], pts[:, 1:]
        with np.errstate(divide="ignore", invalid="ignore"):
            cross = sa + (need - ya) / (yb - ya) * (sb - sa)
        top = np.where(yb >= need, sb, np.where(ya >= need, cross, np.nan))
        bot = np.where(ya >= need, sa, np.where(yb >= need, cross, np.nan))
        first_ok = y[:, 0] >= need  # a single-point row has no segment
        hi_r = np.fmax(np.nanmax(np.where(np.isnan(top), -np.inf, top), axis=1,
                                 initial=-np.inf), np.where(first_ok, pts[:, 0], -np.inf))
        lo_r = np.fmin(np.nanmin(np.where(np.isnan(bot), np.inf, bot), axis=1,
                                 initial=np.inf), np.where(first_ok, pts[:, 0], np.inf))
        fin = np.isfinite(hi_r)
        lo_r = np.where(fin, lo_r, -np.inf)
        between = (pts > lo_r[:, None]) & (pts < hi_r[:, None])
        hole = (between & (y < need)).any(axis=1)
        a[r], b[r], one[r] = lo_r, hi_r, ~hole
    return a, b, one


def secure_intervals_1d(layers: list[Layer], z0: np.ndarray, ws: np.ndarray, lo: np.ndarray,
                        hi: np.ndarray, need: float) -> list[list[tuple[float, float]]]:
    """Per row r: the secure set of s in [lo_r, hi_r] as sorted disjoint closed intervals
    (exact: ``y_r`` is linear between consecutive kink points, so each segment's secure part
    is one piece, cut at the crossing of ``need``).  For the rows :func:`secure_span_1d`
    finds with holes; [] where nothing is secure."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    out: list[list[tuple[float, float]]] = [[] for _ in range(len(lo))]
    ok = np.nonzero(lo <= hi)[0]
    if not len(ok):
        return out
    pts = _kink_points(layers, z0[ok], ws, lo[ok], hi[ok])
    if len(layers) == 2:
        y = _output_1layer(layers, z0[ok], ws, pts, lo[ok], hi[ok])
    else:
        y = pts_forward(layers, z0[ok], ws, pts, len(layers) - 1)[..., 0]
    for j, r in enumerate(ok):
        keep = ~np.isnan(pts[j])
        s, v = pts[j][keep], y[j][keep]
        pieces: list[list[float]] = []
        if len(s) == 1 and v[0] >= need:
            pieces.append([s[0], s[0]])
        for k in range(len(s) - 1):
            sa, sb, ya, yb = s[k], s[k + 1], v[k], v[k + 1]
            if ya >= need and yb >= need:
                piece = [sa, sb]
            elif ya >= need or yb >= need:
                cross = sa + (need - ya) / (yb - ya) * (sb - sa)
                piece = [sa, cross] if ya >= need else [cross, sb]
            else:
                continue
            if pieces and piece[0] <= pieces[-1][1]:
                pieces[-1][1] = max(pieces[-1][1], piece[1])
            else:
                pieces.append(piece)
        out[r] = [(float(x), float(z)) for x, z in pieces]
    return out


def enum_bounds(layers: list[Layer], z0: np.ndarray, ws: np.ndarray, lo: np.ndarray,
                hi: np.ndarray, pad: bool = True) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """Exact bounds of every layer's pre-activation (last = output) over the union of the
    segments ``{row r, s in [lo_r, hi_r]}`` (rows with lo > hi are empty; None if all are).

    Each row is one integer commitment, so this is the tightest possible big-M over it:
    a piecewise-linear function of s takes its extremes at the kink points."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    keep = lo <= hi
    if not keep.any():
        return None
    z0, lo, hi = z0[keep], lo[keep], hi[keep]
    out = None
    step = _chunk_rows(layers)
    for i in range(0, len(lo), step):
        zc, lc, hc = z0[i:i + step], lo[i:i + step], hi[i:i + step]
        # Layer 1 is linear in s: its extremes are at the segment ends.
        ends = np.stack([zc + lc[:, None] * ws, zc + hc[:, None] * ws])
        part = [(ends.min(axis=(0, 1)), ends.max(axis=(0, 1)))]
        pts = _kink_points(layers, zc, ws, lc, hc)
        if len(layers) == 2:
            y = _output_1layer(layers, zc, ws, pts, lc, hc)
            part.append((np.nanmin(y, axis=(0, 1))[None], np.nanmax(y, axis=(0, 1))[None]))
        else:
            z = pts_forward(layers, zc, ws, pts, 0)
            for layer in layers[1:]:
                z = np.maximum(z, 0.0) @ layer.weight.T + layer.bias
                part.append((np.nanmin(z, axis=(0, 1)), np.nanmax(z, axis=(0, 1))))
        out = part if out is None else [(np.minimum(a[0], b[0]), np.maximum(a[1], b[1]))
                                         for a, b in zip(out, part)]
    return out if not pad else pad_bounds(out)


def pad_bounds(bounds: list) -> list:
    """Widen by a hair against float error in the kinks (the bounds stay valid)."""
    return [(a - 1e-7 * (1.0 + np.abs(a)), b + 1e-7 * (1.0 + np.abs(b))) for a, b in bounds]


def commitments(poly: HourPolytope, max_units: int = 12) -> np.ndarray | None:
    """Every integer commitment [U, G] the hour allows (status and balance), or None if
    there are too many units to enumerate."""
    from itertools import product
    n = len(poly.pmin_mw)
    if n > max_units:
        return None
    on_ok = poly.allowed[:, 1] | poly.allowed[:, 2]
    off_ok = poly.allowed[:, 0]
    choices = [([0.0] if not on_ok[k] else [1.0] if not off_ok[k] else [0.0, 1.0])
               for k in range(n)]
    u = np.array(list(product(*choices)), dtype=np.float64).reshape(-1, n)
    ok = (u @ poly.pmin_mw <= poly.load_mw - poly.wind_lo_mw + 1e-9) & \
        (u @ poly.pmax_mw + poly.wind_hi_mw + poly.shed_max_mw >= poly.load_mw - 1e-9)
    return u[ok]


def trip_range(poly: HourPolytope, u: np.ndarray, g: int):
    """Per commitment row (u_g = 1): the range of P_g that the hour's balance allows with
    the other online units anywhere within their limits (lo > hi: none)."""
    others = u.copy()
    others[:, g] = 0.0
    lo = np.maximum(poly.pmin_mw[g], poly.load_mw - poly.wind_hi_mw - poly.shed_max_mw
                    - others @ poly.pmax_mw)
    hi = np.minimum(poly.pmax_mw[g], poly.load_mw - poly.wind_lo_mw - others @ poly.pmin_mw)
    return lo, hi


def largest_range(poly: HourPolytope, u: np.ndarray, g: int, tie_mw: float):
    """Per commitment row (u_g = 1): the exact range of P_g over the hour's points at which no
    other online unit exceeds P_g + tie (every other online unit in [Pmin_k, min(Pmax_k,
    P_g + tie)], the balance met).  Empty rows get lo > hi."""
    pmin, pmax = poly.pmin_mw, poly.pmax_mw
    others = u.copy()
    others[:, g] = 0.0
    lo = np.maximum(pmin[g], np.max(np.where(others > 0, pmin[None, :] - tie_mw, -np.inf),
                                    axis=1))
    hi = np.minimum(pmax[g], poly.load_mw - poly.wind_lo_mw - others @ pmin)
    # The most the hour can produce is f(s) = s + sum_k min(Pmax_k, s + tie) (+ wind, shed),
    # increasing and piecewise linear in s: the balance needs f(s) >= target.
    target = poly.load_mw - poly.wind_hi_mw - poly.shed_max_mw
    f = lambda s: s + (others * np.minimum(pmax[None, :], s[:, None] + tie_mw)).sum(axis=1)  # noqa: E731
    need_lo = f(lo) < target
    if need_lo.any():
        cand = np.concatenate([lo[:, None], hi[:, None],
                               np.broadcast_to(pmax[None, :] - tie_mw, (len(u), len(pmax)))],
                              axis=1)
        cand = np.sort(np.clip(cand, lo[:, None], np.maximum(hi, lo)[:, None]), axis=1)
        fv = np.stack([f(cand[:, j]) for j in range(cand.shape[1])], axis=1)
        reach = fv >= target
        j = np.argmax(reach, axis=1)
        has = reach.any(axis=1)
        jm = np.maximum(j - 1, 0)
        r = np.arange(len(u))
        a, b, fa, fb = cand[r, jm], cand[r, j], fv[r, jm], fv[r, j]
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.where(fb > fa, a + (target - fa) / (fb - fa) * (b - a), b)
        root = np.where(j == 0, cand[:, 0], root)
        root = root - 1e-6 * (1.0 + np.abs(root))  # round down: the range only widens
        lo = np.where(need_lo, np.where(has, np.maximum(lo, root), np.inf), lo)
    return lo, hi

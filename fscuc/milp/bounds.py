"""Pre-activation bounds for the embedded ReLU networks (the big-M constants of eq. 8).

Two methods:

* ``interval`` — interval arithmetic over the plain feature box (u in [0, 1], the trip slot in
  [0, Pmax], wind in its range).  Valid everywhere, loose.
* ``lp`` — bounds over the hour's own UC relaxation (commitment forced by the initial state,
  Pmin u <= p <= Pmax u, the power balance with this hour's load, wind and shedding), taken
  separately for each *disjunct* (which unit trips) and then hulled.  First-layer bounds are the
  exact LP optimum, computed in closed form through the Lagrangian dual of the single coupling
  constraint (the balance): ``L(lam) = lam*D + sum_g max_vertex(...) + ...`` is convex and
  piecewise linear, so its minimum is at one of ~3G+2 breakpoints — no LP solver, vectorised
  over neurons.  Deeper layers use the CROWN linear relaxation of the earlier ReLUs
  back-substituted to the features, then the same exact LP over the hour polytope.

A neuron whose bounds do not straddle zero is *stable* and is folded (no binary): always
active => z = Z, always inactive => z = 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fscuc.system.features import FeatureLayout
from fscuc.types import Layer


@dataclass(frozen=True)
class HourPolytope:
    """The relaxation of one hour that bounds the features: per-unit vertex sets and balance.

    ``allowed`` [G, 3] says which of the unit vertices (u, p) = (0, 0), (1, Pmin), (1, Pmax)
    are allowed (the initial state or a disjunct may force a unit on or off).
    """

    load_mw: float
    wind_lo_mw: float
    wind_hi_mw: float
    shed_max_mw: float
    pmin_mw: np.ndarray
    pmax_mw: np.ndarray
    allowed: np.ndarray  # bool [G, 3]

    def with_status(self, g: int, on: bool) -> "HourPolytope":
        allowed = self.allowed.copy()
        allowed[g] = [False, True, True] if on else [True, False, False]
        return HourPolytope(self.load_mw, self.wind_lo_mw, self.wind_hi_mw, self.shed_max_mw,
                            self.pmin_mw, self.pmax_mw, allowed)

    def with_pmax(self, pmax_mw: np.ndarray) -> "HourPolytope":
        """The same hour with lower output ceilings (a unit whose Pmin exceeds its new
        ceiling must stay off)."""
        pmax_mw = np.minimum(self.pmax_mw, pmax_mw)
        allowed = self.allowed.copy()
        cannot = pmax_mw < self.pmin_mw
        allowed[cannot, 1:] = False
        pmax_mw = np.maximum(pmax_mw, self.pmin_mw)
        return HourPolytope(self.load_mw, self.wind_lo_mw, self.wind_hi_mw, self.shed_max_mw,
                            self.pmin_mw, pmax_mw, allowed)

    def with_range(self, g: int, lo_mw: float, hi_mw: float) -> "HourPolytope":
        """Unit g online with its output in [lo_mw, hi_mw] (inside its limits)."""
        pmin, pmax = self.pmin_mw.copy(), self.pmax_mw.copy()
        pmin[g], pmax[g] = max(pmin[g], lo_mw), min(pmax[g], hi_mw)
        allowed = self.allowed.copy()
        allowed[g] = [False, True, True] if pmin[g] <= pmax[g] else [False, False, False]
        return HourPolytope(self.load_mw, self.wind_lo_mw, self.wind_hi_mw, self.shed_max_mw,
                            pmin, np.maximum(pmax, pmin), allowed)

    def all_off(self) -> "HourPolytope":
        allowed = np.zeros_like(self.allowed)
        allowed[:, 0] = True
        return HourPolytope(self.load_mw, self.wind_lo_mw, self.wind_hi_mw, self.shed_max_mw,
                            self.pmin_mw, self.pmax_mw, allowed)

    def feasible(self) -> bool:
        if not self.allowed.any(axis=1).all():
            return False
        p_lo = np.where(self.allowed[:, 0], 0.0, np.where(self.allowed[:, 1], self.pmin_mw,
                                                          self.pmax_mw)).sum()
        p_hi = np.where(self.allowed[:, 1] | self.allowed[:, 2], self.pmax_mw, 0.0).sum()
        d = self.load_mw
        return p_lo + self.wind_lo_mw <= d + 1e-9 and p_hi + self.wind_hi_mw + self.shed_max_mw >= d - 1e-9


def lp_max(poly: HourPolytope, c_u: np.ndarray, d_p: np.ndarray, e_w: np.ndarray,
           k: np.ndarray, box: tuple | None = None) -> np.ndarray:
    """Exact max over ``poly`` of ``c_u·u + d_p·p + e_w·wind + k`` per row (N rows).

    Lagrangian dual of the balance ``sum p + wind + shed = D``; strong duality holds (LP), and
    the dual function is convex piecewise linear with kinks at the returned breakpoints.
    ``box = (coef [N, m], lo [m], hi [m])`` adds free variables in a box, outside the balance
    (the decoupled trip slot of a gated copy, see :func:`region_bounds`).
    """
    if box is not None:
        b, b_lo, b_hi = box
        k = k + np.maximum(b * b_lo[None, :], b * b_hi[None, :]).sum(axis=1)
    n, g = c_u.shape
    pmin, pmax = poly.pmin_mw[None, :], poly.pmax_mw[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        b1 = d_p + np.where(pmin > 0, c_u / np.where(pmin > 0, pmin, 1.0), 0.0)
        b2 = d_p + c_u / pmax
    lam = np.concatenate([d_p, b1, b2, e_w[:, None], np.zeros((n, 1))], axis=1)  # [N, B]
    lam = lam[:, :, None]  # [N, B, 1]
    cu, dp = c_u[:, None, :], d_p[:, None, :]
    neg = -np.inf
    v0 = np.where(poly.allowed[None, None, :, 0], 0.0, neg)
    v1 = np.where(poly.allowed[None, None, :, 1], cu + (dp - lam) * pmin[:, None, :], neg)
    v2 = np.where(poly.allowed[None, None, :, 2], cu + (dp - lam) * pmax[:, None, :], neg)
    units = np.maximum(np.maximum(v0, v1), v2).sum(axis=2)  # [N, B]
    lam2 = lam[:, :, 0]
    ew = e_w[:, None]
    wind = np.maximum((ew - lam2) * poly.wind_lo_mw, (ew - lam2) * poly.wind_hi_mw)
    shed = np.maximum(0.0, -lam2 * poly.shed_max_mw)
    dual = k[:, None] + lam2 * poly.load_mw + units + wind + shed
    return dual.min(axis=1)


def _split(a: np.ndarray, n_units: int, trip: int | None, load_mw: float, context: bool,
           one: int | None = None, slot_box: tuple | None = None):
    """Map coefficients over the feature vector (eq. 2) to (c_u, d_p, e_w, k, box) for a
    region: slot ``trip`` coupled to P_trip, or ``slot_box = (g, lo, hi)`` a free slot g;
    ``one``: the commitment entry of that unit is the constant 1 (a copy gated on it)."""
    g = n_units
    c_u = a[:, :g].copy()
    d_p = np.zeros_like(c_u)
    box = None
    if trip is not None:
        d_p[:, trip] = a[:, g + trip]
    if slot_box is not None:
        s, lo, hi = slot_box
        box = (a[:, g + s:g + s + 1], np.array([lo]), np.array([hi]))
    lay = _layout(context, g)
    k = np.zeros(a.shape[0])
    e_w = np.zeros(a.shape[0])
    if lay.load_col is not None:
        k = a[:, lay.load_col] * load_mw
    if lay.wind_col is not None:
        e_w = a[:, lay.wind_col].copy()
    if lay.headroom_col is not None:  # w . (Pmax u - P): onto the u and P coefficients
        a_h = a[:, lay.headroom_col:lay.headroom_col + g]
        c_u += a_h * np.asarray(lay.pmax_mw)[None, :]
        d_p -= a_h
    if one is not None:
        k = k + c_u[:, one]
        c_u[:, one] = 0.0
    return c_u, d_p, e_w, k, box


def _layout(context, n_units: int) -> FeatureLayout:
    """The feature layout behind a ``context`` argument: a :class:`FeatureLayout`, or a bool
    (True: ``paper+context``, False: ``paper``)."""
    if isinstance(context, FeatureLayout):
        return context
    if context:
        return FeatureLayout(n_units, load_col=2 * n_units, wind_col=2 * n_units + 1)
    return FeatureLayout(n_units)


def _relax(lo: np.ndarray, hi: np.ndarray):
    """CROWN relaxation of ReLU: z <= s*Z + o (upper), z >= a*Z (lower)."""
    active, inactive = lo >= 0, hi <= 0
    unstable = ~(active | inactive)
    width = np.where(unstable, hi - lo, 1.0)
    s = np.where(active, 1.0, np.where(unstable, hi / width, 0.0))
    o = np.where(unstable, -s * lo, 0.0)
    a = np.where(active, 1.0, np.where(unstable, (hi > -lo).astype(float), 0.0))
    return s, o, a


def _back_substitute(layers: list[Layer], l: int, pre: list[tuple[np.ndarray, np.ndarray]],
                     upper: bool) -> tuple[np.ndarray, np.ndarray]:
    """Linear (A, c) with Z_l <= A x + c (upper) or >= (lower) over the relaxed network."""
    a = layers[l].weight.astype(np.float64).copy()
    c = layers[l].bias.astype(np.float64).copy()
    for k in range(l - 1, -1, -1):
        s, o, al = _relax(*pre[k])
        pos = a > 0
        use_upper = pos if upper else ~pos
        slope = np.where(use_upper, s[None, :], al[None, :])
        c = c + (a * np.where(use_upper, o[None, :], 0.0)).sum(axis=1)
        a = a * slope
        c = c + a @ layers[k].bias
        a = a @ layers[k].weight
    return a, c


def interval_forward(layers: list[Layer], x_lo: np.ndarray, x_hi: np.ndarray):
    """Interval bounds [(lo, hi)] of every layer's pre-activation (last = output)."""
    out = []
    lo, hi = np.asarray(x_lo, float), np.asarray(x_hi, float)
    for i, layer in enumerate(layers):
        wp, wn = np.maximum(layer.weight, 0), np.minimum(layer.weight, 0)
        z_lo = wp @ lo + wn @ hi + layer.bias
        z_hi = wp @ hi + wn @ lo + layer.bias
        out.append((z_lo, z_hi))
        lo, hi = np.maximum(z_lo, 0), np.maximum(z_hi, 0)
    return out


def disjunct_bounds(layers: list[Layer], poly: HourPolytope, trip: int | None, context: bool,
                    interval: list[tuple[np.ndarray, np.ndarray]]):
    """Bounds of every layer (incl. output) over one disjunct; None if the disjunct is empty."""
    return region_bounds(layers, poly, context, interval, trip=trip)


def region_bounds(layers: list[Layer], poly: HourPolytope, context: bool,
                  interval: list[tuple[np.ndarray, np.ndarray]], *, trip: int | None = None,
                  one: int | None = None, slot_box: tuple | None = None):
    """Bounds of every layer (incl. output) over one input region; None if it is empty.

    The region is the hour polytope ``poly`` mapped to features: slot ``trip`` holds P_trip
    (or ``slot_box = (g, lo, hi)``: slot g is a free variable in [lo, hi]) and, with ``one``,
    that unit's commitment entry is the constant 1.  Layer 1 is the exact LP optimum; deeper
    layers use CROWN relaxations built from this region's own earlier bounds."""
    if not poly.feasible():
        return None
    g = len(poly.pmin_mw)
    pre: list[tuple[np.ndarray, np.ndarray]] = []
    for l in range(len(layers)):
        bounds = []
        for upper in (True, False):
            a, c = _back_substitute(layers, l, pre, upper)
            cu, dp, ew, k, box = _split(a, g, trip, poly.load_mw, context, one, slot_box)
            if upper:
                bounds.append(lp_max(poly, cu, dp, ew, k + c, box))
            else:
                nbox = None if box is None else (-box[0], box[1], box[2])
                bounds.append(-lp_max(poly, -cu, -dp, -ew, -(k + c), nbox))
        hi, lo = bounds
        i_lo, i_hi = interval[l]
        lo, hi = np.maximum(lo, i_lo), np.minimum(hi, i_hi)
        if l > 0:  # interval step from the tightened previous layer
            p_lo, p_hi = np.maximum(pre[-1][0], 0), np.maximum(pre[-1][1], 0)
            wp, wn = np.maximum(layers[l].weight, 0), np.minimum(layers[l].weight, 0)
            lo = np.maximum(lo, wp @ p_lo + wn @ p_hi + layers[l].bias)
            hi = np.minimum(hi, wp @ p_hi + wn @ p_lo + layers[l].bias)
        hi = np.maximum(hi, lo)  # guard round-off
        pre.append((lo, hi))
    return pre


@dataclass
class NetBounds:
    """Hull of the per-disjunct bounds for one embedded copy of the network."""

    pre: list[tuple[np.ndarray, np.ndarray]]  # hidden layers and output, each (lo, hi)
    out_by_disjunct: dict = field(default_factory=dict)  # trip unit (or None) -> (lo, hi)

    @property
    def n_neurons(self) -> int:
        return int(sum(len(lo) for lo, _ in self.pre[:-1]))

    @property
    def n_stable(self) -> int:
        return int(sum(((lo >= 0) | (hi <= 0)).sum() for lo, hi in self.pre[:-1]))


def hull(parts: dict) -> NetBounds | None:
    items = [(k, v) for k, v in parts.items() if v is not None]
    if not items:
        return None
    n_layers = len(items[0][1])
    pre = []
    for l in range(n_layers):
        lo = np.min([v[l][0] for _, v in items], axis=0)
        hi = np.max([v[l][1] for _, v in items], axis=0)
        pre.append((lo, hi))
    return NetBounds(pre, {k: (float(v[-1][0][0]), float(v[-1][1][0])) for k, v in items})


def feature_box(poly: HourPolytope, context: bool) -> tuple[np.ndarray, np.ndarray]:
    """Plain box of eq. (2) features for interval arithmetic."""
    g = len(poly.pmin_mw)
    on_ok = poly.allowed[:, 1] | poly.allowed[:, 2]
    off_ok = poly.allowed[:, 0]
    u_lo = np.where(off_ok, 0.0, 1.0)
    u_hi = np.where(on_ok, 1.0, 0.0)
    s_hi = np.where(on_ok, poly.pmax_mw, 0.0)
    lo = [u_lo, np.zeros(g)]
    hi = [u_hi, s_hi]
    lay = _layout(context, g)
    if lay.headroom_col is not None:
        # Pmax u - P lies in [0, Pmax] for every unit, also in a copy that reads u_g as 1
        lo.append(np.zeros(g))
        hi.append(np.asarray(lay.pmax_mw, dtype=np.float64))
    if lay.load_col is not None:
        lo.append(np.array([poly.load_mw]))
        hi.append(np.array([poly.load_mw]))
    if lay.wind_col is not None:
        lo.append(np.array([poly.wind_lo_mw]))
        hi.append(np.array([poly.wind_hi_mw]))
    return np.concatenate(lo), np.concatenate(hi)


def secure_output_cap(layers: list[Layer], poly: HourPolytope, g: int, context: bool,
                      interval, need: float, iters: int = 12) -> float | None:
    """Smallest c (to within (Pmax - Pmin) / 2**iters, rounded up) such that no point of
    ``poly`` with unit g online at an output >= c can have a network output >= ``need`` (g in
    the trip slot): a valid cap ``P_g <= c`` while g trips.  None if no cap is proven."""
    lo_g, hi_g = float(poly.pmin_mw[g]), float(poly.pmax_mw[g])

    def upper(c: float) -> float:
        b = region_bounds(layers, poly.with_range(g, c, hi_g), context, interval, trip=g,
                          one=g)
        return -np.inf if b is None else float(b[-1][1][0])

    if upper(hi_g) >= need:
        return None  # even at Pmax some commitment may be secure
    a, b = lo_g, hi_g  # upper(b) < need; find the smallest such b
    for _ in range(iters):
        mid = 0.5 * (a + b)
        if upper(mid) < need:
            b = mid
        else:
            a = mid
    return b


def _interval_batch(layers: list[Layer], z_lo: np.ndarray, z_hi: np.ndarray):
    """Interval propagation from first-layer pre-activation boxes [N, H1] to the output."""
    for layer in layers[1:]:
        lo, hi = np.maximum(z_lo, 0.0), np.maximum(z_hi, 0.0)
        wp, wn = np.maximum(layer.weight, 0.0), np.minimum(layer.weight, 0.0)
        z_lo = lo @ wp.T + hi @ wn.T + layer.bias
        z_hi = hi @ wp.T + lo @ wn.T + layer.bias
    return z_lo[:, 0], z_hi[:, 0]


def _chunk_rows(layers: list[Layer]) -> int:
    width = max(sum(layer.weight.shape[0] for layer in layers), 1)
    if len(layers) == 2:  # one hidden layer: [rows, width] arrays only
        return max(1, int(2e6 // width))
    return max(1, int(2e6 // (width * width)))  # rows per chunk: bounded memory


def _pts_forward(layers: list[Layer], z0: np.ndarray, ws: np.ndarray, points: np.ndarray,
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
        z = _pts_forward(layers, z0, ws, pts, l)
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
        y = _pts_forward(layers, z0, ws, pts, len(layers) - 1)[..., 0]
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
            y = _pts_forward(layers, z0[r], ws, pts, len(layers) - 1)[..., 0]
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
        y = _pts_forward(layers, z0[ok], ws, pts, len(layers) - 1)[..., 0]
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
            z = _pts_forward(layers, zc, ws, pts, 0)
            for layer in layers[1:]:
                z = np.maximum(z, 0.0) @ layer.weight.T + layer.bias
                part.append((np.nanmin(z, axis=(0, 1)), np.nanmax(z, axis=(0, 1))))
        out = part if out is None else [(np.minimum(a[0], b[0]), np.maximum(a[1], b[1]))
                                         for a, b in zip(out, part)]
    return out if not pad else _pad(out)


def _pad(bounds: list) -> list:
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
        lo_p, hi_p = _largest_range(poly, on_rows, g, tie_mw)
    else:
        lo_p, hi_p = _trip_range(poly, on_rows, g)
    z0 = z0_of(on_rows)
    on_full = enum_bounds(layers, z0, ws, lo_p, hi_p, pad=False)
    out_max = -np.inf if on_full is None else float(on_full[-1][1][0])
    on_full = None if on_full is None else _pad(on_full)
    pbar = max_secure_1d(layers, z0, ws, lo_p, hi_p, need) if len(on_rows) else np.zeros(0)
    fin = np.isfinite(pbar)
    cap = float(pbar[fin].max()) if fin.any() else None
    env = None
    top = hi_p.copy()
    if cap is not None:
        top = np.minimum(top, cap)
        if not largest and envelope:
            env = _finish_envelope(on_rows[:, others], pbar, others, n, g, poly)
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
    lo_p, hi_p = _trip_range(poly, rows, g)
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
        return _finish_envelope(u, max_secure_1d(layers, base, ws, lo_p, hi_p, need),
                                others, n_units, g, poly)
    if _layout(context, n_units).headroom_col is not None:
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
    _, y_hi = _interval_batch(layers, z_lo, z_hi)
    may = (y_hi >= need).reshape(len(u), n_grid)
    secure = may.any(axis=1)
    if not secure.any():
        return None
    top = n_grid - 1 - np.argmax(may[:, ::-1], axis=1)
    pbar = np.where(secure, edges[np.arange(len(u)), top + 1], -np.inf)
    return _finish_envelope(u, pbar, others, n_units, g, poly)


def _finish_envelope(u, pbar, others, n_units, g, poly):
    """The closest linear cut above ``pbar`` (-inf: insecure commitment) for unit g."""
    secure = np.isfinite(pbar)
    if not secure.any():
        return None
    us, ps = u[secure], pbar[secure]
    res = _fit_envelope(us, ps, float(poly.pmax_mw[g]))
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


def _fit_envelope(us: np.ndarray, ps: np.ndarray, scale: float,
                  at: np.ndarray | None = None):
    """min sum (alpha + beta.u) over rows s.t. alpha + beta.u >= ps: the closest linear
    function above ``ps`` (an LP); alpha lifted so every row holds in float64.  With ``at``
    (a fractional commitment, e.g. the LP optimum) the fit is lowest there: a separating
    cut."""
    from fscuc.milp import lp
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


def _trip_range(poly: HourPolytope, u: np.ndarray, g: int):
    """Per commitment row (u_g = 1): the range of P_g that the hour's balance allows with
    the other online units anywhere within their limits (lo > hi: none)."""
    others = u.copy()
    others[:, g] = 0.0
    lo = np.maximum(poly.pmin_mw[g], poly.load_mw - poly.wind_hi_mw - poly.shed_max_mw
                    - others @ poly.pmax_mw)
    hi = np.minimum(poly.pmax_mw[g], poly.load_mw - poly.wind_lo_mw - others @ poly.pmin_mw)
    return lo, hi


def _largest_range(poly: HourPolytope, u: np.ndarray, g: int, tie_mw: float):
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
    if context and _layout(context, n_units).headroom_col is not None:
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
            lo_s, hi_s = _largest_range(poly, ug, g, tie_mw)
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
        _, y_hi = _interval_batch(layers, np.minimum(za, zb) + z_ctx_lo,
                                  np.maximum(za, zb) + z_ctx_hi)
        may = (y_hi >= need).reshape(len(rows), n_grid) & feas
        has = may.any(axis=1)
        topi = n_grid - 1 - np.argmax(may[:, ::-1], axis=1)
        pg = np.where(has, b[topi] + tie_mw, -np.inf)  # a tied unit may sit tie_mw above
        pbar[rows] = np.maximum(pbar[rows], pg)
    secure = np.isfinite(pbar)
    if not secure.any():
        return None
    fit = _fit_envelope(u[secure], pbar[secure], float(pmax.max()))
    if fit is None:
        return None
    alpha, beta = fit
    if (alpha + u[secure] @ beta).min() >= pmax.max() - 1e-6:
        return None
    return alpha, beta, (u[secure], pbar[secure], float(pmax.max()))

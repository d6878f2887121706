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
    lay = context_layout(context, g)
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


def context_layout(context, n_units: int) -> FeatureLayout:
    """The feature layout behind a ``context`` argument: a :class:`FeatureLayout`, or a bool
    (True: ``paper+context``, False: ``paper``)."""
    if isinstance(context, FeatureLayout):
        return context
    if context:
        return FeatureLayout(n_units, load_col=2 * n_units, wind_col=2 * n_units + 1)
    return FeatureLayout(n_units)


def _crown(lo: np.ndarray, hi: np.ndarray):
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
        s, o, al = _crown(*pre[k])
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
    lay = context_layout(context, g)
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


def interval_batch(layers: list[Layer], z_lo: np.ndarray, z_hi: np.ndarray):
    """Interval propagation from first-layer pre-activation boxes [N, H1] to the output."""
    for layer in layers[1:]:
        lo, hi = np.maximum(z_lo, 0.0), np.maximum(z_hi, 0.0)
        wp, wn = np.maximum(layer.weight, 0.0), np.minimum(layer.weight, 0.0)
        z_lo = lo @ wp.T + hi @ wn.T + layer.bias
        z_hi = hi @ wp.T + lo @ wn.T + layer.bias
    return z_lo[:, 0], z_hi[:, 0]

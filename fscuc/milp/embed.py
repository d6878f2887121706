"""The pieces of the frequency-security constraint of eqs. (5)-(8) that every embedding
shares: the copy and cut records, one network copy as MILP rows (eqs. 8a-8g), the eq. (3)
``mu`` tie rule and a copy's MIP start values.  The formulations that place the copies are
:mod:`fscuc.milp.embed_tight` and :mod:`fscuc.milp.embed_paper` (picked by
:func:`fscuc.milp.build.embed_network`); branch-and-check embeds none, or copies at visited
commitments (:mod:`fscuc.milp.lazy_copies`).

Criteria
--------
``largest-unit`` (the paper): the trip slot of eq. (2) holds the output of the unit with the
largest output, chosen by binaries ``mu``.  The encoding follows the tie rule of
:func:`fscuc.system.features.largest_unit` exactly (lowest index among online units within
``TIE_TOL_MW`` of the max)::

    mu_g = 1  =>  u_g = 1,  P_g >= P_k - a  (k > g),  P_g >= P_k + b*u_k  (k < g)

with ``a = 0.9 TIE_TOL`` and ``b = 1.1 TIE_TOL``.  Any solution with ``mu_g = 1`` makes
``features()`` pick g too, even with solver noise up to ``0.1 TIE_TOL`` (max <= P_g + a + eps
keeps g inside the tie window; every lower-index unit is at least b - eps > TIE_TOL below).
The only schedules it forbids are pairs whose outputs differ by a value in (a, b), a band of
0.2 TIE_TOL = 0.2 kW; exact ties go to the lower index, as in ``features()``.  An hour with no
unit online is covered by a continuous ``mu_none`` (all slots zero).

``every-online-unit``: for each hour and unit g, the network with g's output in slot g must be
>= bound whenever u_g = 1, gated by ``(1 - u_g)`` times the smallest valid big-M (bound minus
the network's lower bound with g offline).  No mu binaries, no ties.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mip
import numpy as np

from fscuc.milp import bounds as bd
from fscuc.milp.envelopes import fit_envelope
from fscuc.milp.uc import UCModel
from fscuc.system.features import FeatureLayout, feature_layout
from fscuc.types import TIE_TOL_MW, TrainedModel


TIE_BELOW = 0.9 * TIE_TOL_MW  # a: a higher-index unit may exceed the chosen one by this
TIE_ABOVE = 1.1 * TIE_TOL_MW  # b: the chosen one must exceed every lower-index unit by this
#: The MILP asks forward(x) >= bound + FEAS_EPS_HZ so that solver feasibility tolerance can
#: never leave the float64 forward pass of the returned schedule below the bound.
FEAS_EPS_HZ = 1e-6


@dataclass
class NetCopy:
    """One embedded copy of the network: its output variable and, per layer, the neurons."""

    key: tuple  # (t,) one copy per hour (paper largest-unit), (t, g) a copy for unit g
    output: mip.Var
    layers: list[list[tuple[str, Any, Any]]]  # per hidden layer, per neuron (kind, z, a)
    gate: Any = None  # the binary that activates the copy (u_g or mu_g); None: always on
    slot: Any = None  # the copy's own trip-slot variable (gated copies)
    trip: int | None = None  # the unit whose slot the copy reads (None: mu-selected slots)


@dataclass
class Envelope:
    """A family of valid cuts ``lhs <= alpha + beta . u (+ M (1 - gate))``: ``lhs`` is a unit's
    output (every-online-unit, gated by u_g) or the hour's largest output (largest-unit), and
    every (alpha, beta) lying above ``pbar`` on the enumerated secure commitments is valid.
    :meth:`separate` fits one that is lowest at a fractional LP point."""

    lhs: Any
    gate: Any
    u: list
    us: np.ndarray
    pbar: np.ndarray
    scale: float
    n_cuts: int = 0
    off_max: float = 0.0  # the largest lhs while the gate is off (0: u_g = 0 => P_g = 0)
    tol: float = 1.0  # a violation below this is not worth a cut (lhs units: MW or Hz)

    def _big(self, alpha: float, beta: np.ndarray) -> float:
        """Off: lhs <= off_max must fit whatever u is."""
        return max(0.0, self.off_max - (float(alpha) + float(np.minimum(beta, 0.0).sum())))

    def add(self, m: mip.Model, alpha: float, beta: np.ndarray) -> None:
        rhs = mip.xsum(float(b) * v for b, v in zip(beta, self.u) if b != 0.0) + float(alpha)
        if self.gate is not None:
            rhs = rhs + self._big(alpha, beta) * (1 - self.gate)
        m.add_constr(self.lhs <= rhs)
        self.n_cuts += 1

    def violation(self, alpha: float, beta: np.ndarray, u_val: np.ndarray, lhs_val: float,
                  gate_val: float) -> float:
        rhs = alpha + beta @ u_val
        if self.gate is not None:
            rhs += self._big(alpha, beta) * (1 - gate_val)
        return lhs_val - rhs

    def separate(self, m: mip.Model, tol: float | None = None) -> bool:
        """Add the cut lowest at the current LP solution if it cuts it off by > tol (default
        ``self.tol``)."""
        tol = self.tol if tol is None else tol
        u_val = np.array([v.x for v in self.u], dtype=np.float64)
        gate_val = 1.0 if self.gate is None else float(self.gate.x)
        fit = fit_envelope(self.us, self.pbar, self.scale, at=u_val)
        if fit is None:
            return False
        alpha, beta = fit
        if self.violation(alpha, beta, u_val, float(self.lhs.x), gate_val) <= tol:
            return False
        self.add(m, alpha, beta)
        return True


@dataclass
class Embedding:
    copies: list[NetCopy] = field(default_factory=list)
    mu: dict = field(default_factory=dict)  # t -> list of mu vars (largest-unit)
    mu_none: dict = field(default_factory=dict)  # t -> continuous var
    slots: dict = field(default_factory=dict)  # t -> list of slot vars
    neurons_total: int = 0
    neurons_folded: int = 0
    copies_dropped: int = 0
    units_fixed_off: int = 0
    big_m: float | None = None
    envelopes: list = field(default_factory=list)
    info: dict = field(default_factory=dict)
    #: t -> {neuron: (kind, z, a)}: hidden neurons shared by every copy of hour t
    #: (:func:`fscuc.milp.shared_neurons.shared_neurons`)
    shared: dict = field(default_factory=dict)


def hour_polytopes(uc: UCModel) -> list[bd.HourPolytope]:
    """The per-hour relaxation that bounds the features (see :mod:`fscuc.milp.bounds`)."""
    un, s = uc.system.units, uc.settings
    avail = uc.info["wind_avail_mw"].sum(axis=1)
    out = []
    for t in range(uc.hours):
        allowed = np.ones((un.count, 3), dtype=bool)
        allowed[uc.forced[t] > 0] = [False, True, True]
        allowed[uc.forced[t] < 0] = [True, False, False]
        load = float(uc.day.load_mw[t])
        out.append(bd.HourPolytope(load, 0.0 if s.curtailment else float(avail[t]),
                                   float(avail[t]),
                                   min(load, uc.info.get("shed_cap_mw", load))
                                   if s.shedding else 0.0,
                                   np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float),
                                   allowed))
    return out


def layout_of(net: TrainedModel, system) -> FeatureLayout:
    """Where ``net``'s inputs beyond ``[u, slots]`` sit (falsy for the paper's eq. 2)."""
    return feature_layout(net.feature_set, system.units.pmax_mw)


def extra_columns(lay: FeatureLayout, u: list, p: list, load_mw: float, wind) -> list:
    """The MILP terms of the feature columns after the slots, in ``features()``'s order
    (headroom ``Pmax_k u_k - P_k``, load, wind), from per-unit terms ``u`` and ``p`` (MILP
    variables or constants) and the hour's load and injected wind."""
    out: list = []
    if lay.headroom_col is not None:
        out += [pmax_k * u_k - p_k for pmax_k, u_k, p_k in zip(lay.pmax_mw, u, p)]
    if lay.load_col is not None:
        out.append(float(load_mw))
    if lay.wind_col is not None:
        out.append(wind)
    return out


def extra_exprs(uc: UCModel, t: int, lay: FeatureLayout, one: int | None = None) -> list:
    """:func:`extra_columns` of hour t; ``one``: that unit's commitment reads as the constant
    1 (a gated copy), so its headroom is ``Pmax - P`` (= the feature whenever the copy is
    active)."""
    u = [1.0 if k == one else v for k, v in enumerate(uc.u[t])]
    return extra_columns(lay, u, uc.p[t], uc.day.load_mw[t],
                         uc.wind_expr(t) if lay.wind_col is not None else None)


def input_exprs(uc: UCModel, t: int, slots: list, context: FeatureLayout) -> list:
    return [uc.u[t][g] for g in range(uc.system.units.count)] + list(slots) + \
        extra_exprs(uc, t, context)


def lin_expr(weights: np.ndarray, bias: float, terms: list) -> mip.LinExpr:
    """w . terms + b, skipping zero weights and constant-zero terms (folded neurons)."""
    expr = mip.LinExpr(const=float(bias))
    for wgt, term in zip(weights, terms):
        if wgt != 0.0 and not (isinstance(term, float) and term == 0.0):
            expr.add_term(term, float(wgt))
    return expr


def hypograph_neurons(net: TrainedModel) -> set[int]:
    """Last-hidden-layer neurons of a ``concave-dispatch`` network (see the ``mlp``
    predictor's ``shape``) whose output weight is negative.

    The network only ever appears as ``y >= bound`` (or that gated), so such a neuron needs no
    binary: ``s >= z, s >= 0`` lets the MILP take any ``s >= relu(z)``, which only lowers
    ``y``; the constraint holds iff it holds at ``s = relu(z)``, the forward pass.  So the
    constraint stays exact while ``y`` may sit below the forward pass (``exactness_err`` is
    then one-sided: how far ``y`` exceeds it).  A one-hidden-layer network whose neurons on
    the dispatch all have negative weights is concave in the dispatch for each commitment:
    its only binaries are those of the commitment-only neurons.  The repair's linearisation
    of a free network (``shape = "dc-linearised"``, :mod:`fscuc.milp.dc_polish`) is one."""
    if net.info.get("shape") not in ("concave-dispatch", "dc-linearised") \
            or len(net.layers) < 2:
        return set()
    return {int(n) for n in np.flatnonzero(np.asarray(net.layers[-1].weight)[0] < 0)}


def add_network(m: mip.Model, net: TrainedModel, x: list, pre: list, *, fold: bool,
                const_m: float | None, name: str, shared: dict | None = None
                ) -> tuple[mip.Var, list, int]:
    """Eqs. (8a)-(8g) for one copy.  Returns (output var, neurons, folded count); the
    neurons of :func:`hypograph_neurons` get the hypograph rows instead (no binary), those in
    ``shared`` (first hidden layer, see :mod:`fscuc.milp.shared_neurons`) are the hour's."""
    terms = x
    neurons_per_layer = []
    folded = 0
    n_layers = len(net.layers)
    hypo = hypograph_neurons(net)
    for l, layer in enumerate(net.layers[:-1]):
        lo, hi = pre[l]
        nxt, neurons = [], []
        last_hidden = l == n_layers - 2
        for n in range(layer.weight.shape[0]):
            if l == 0 and shared and n in shared:
                nxt.append(shared[n][1])
                neurons.append(("shared", None, None))
                continue
            z_pre = lin_expr(layer.weight[n], layer.bias[n], terms)
            if fold and hi[n] <= 0:  # stably inactive: z = 0
                nxt.append(0.0)
                neurons.append(("off", None, None))
                folded += 1
                continue
            if fold and lo[n] >= 0:  # stably active: z = Z, substituted into the next layer
                nxt.append(z_pre)
                neurons.append(("on", None, None))
                folded += 1
                continue
            h_lo, h_hi = (-const_m, const_m) if const_m is not None else (lo[n], hi[n])
            z = m.add_var(f"{name}_z{l}_{n}", lb=0.0, ub=float(max(h_hi, 0.0)))
            if last_hidden and n in hypo:  # s >= relu(z): exact for y >= bound, no binary
                m.add_constr(z >= z_pre)
                nxt.append(z)
                neurons.append(("hypo", z, None))
                continue
            a = m.add_var(f"{name}_a{l}_{n}", var_type=mip.BINARY)
            m.add_constr(z >= z_pre)  # (8d)
            m.add_constr(z <= z_pre - float(h_lo) * (1 - a))  # (8c)
            m.add_constr(z <= float(h_hi) * a)  # (8e)
            nxt.append(z)
            neurons.append(("relu", z, a))
        terms = nxt
        neurons_per_layer.append(neurons)
    last = net.layers[n_layers - 1]
    y = m.add_var(f"{name}_y", lb=-mip.INF)
    m.add_constr(y == lin_expr(last.weight[0], last.bias[0], terms))
    return y, neurons_per_layer, folded

def add_top_cut(uc: UCModel, emb: Embedding, t: int, env: tuple) -> None:
    """Largest-unit: the hour's largest output ``top_t`` (>= every output) and the envelope
    cut ``top_t <= alpha + beta . u`` of ``env`` = (alpha, beta, (us, pbar, scale))."""
    m = uc.model
    top = m.add_var(f"top_{t}", lb=0.0)
    for g in range(uc.system.units.count):
        m.add_constr(top >= uc.p[t][g])
    emb.envelopes.append(Envelope(top, None, list(uc.u[t]), *env[2]))
    emb.envelopes[-1].add(m, env[0], env[1])


def copy_input(x: np.ndarray, g: int, n_units: int, pmin_g: float,
               lay: FeatureLayout | None = None) -> np.ndarray:
    """The input a gated copy for unit g sees, given the schedule's eq. (2) features with g
    in the trip slot: commitment entry g is the constant 1 and the slot is the copy's own
    variable, max(P_g, Pmin_g) (equal to the features whenever the copy is active); g's
    headroom reads ``Pmax_g - P_g`` (:func:`extra_exprs`)."""
    x = np.array(x, dtype=np.float64)
    if lay is not None and lay.headroom_col is not None:
        x[..., lay.headroom_col + g] = lay.pmax_mw[g] - x[..., n_units + g]
    x[..., g] = 1.0
    x[..., n_units + g] = np.maximum(x[..., n_units + g], pmin_g)
    return x

def mu_tie_rule(uc: UCModel, emb: Embedding, t: int, poly) -> list:
    """mu_g = 1 iff g is the largest unit by the tie rule of ``features.largest_unit``."""
    m, un = uc.model, uc.system.units
    G = un.count
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    u, p = uc.u[t], uc.p[t]
    mu = [m.add_var(f"mu_{t}_{g}", var_type=mip.BINARY, ub=u[g].ub) for g in range(G)]
    total = mip.xsum(mu)
    if poly.all_off().feasible():  # an hour may have no unit online (all load shed)
        none = m.add_var(f"mu_none_{t}", lb=0.0, ub=1.0)
        for g in range(G):
            m.add_constr(none <= 1 - u[g])
        total = total + none
        emb.mu_none[t] = none
    m.add_constr(total == 1, name=f"mu_{t}")
    for g in range(G):
        m.add_constr(mu[g] <= u[g])
        for k in range(G):
            if k > g:  # mu_g = 1 => P_g >= P_k - a
                if pmax[k] <= pmin[g] + TIE_BELOW:
                    continue
                m.add_constr(p[g] - p[k] >= -TIE_BELOW - float(pmax[k]) * (1 - mu[g]))
            elif k < g:  # mu_g = 1 => P_g >= P_k + b u_k
                if pmax[k] + TIE_ABOVE <= pmin[g]:
                    continue
                m.add_constr(p[g] - p[k] - TIE_ABOVE * u[k]
                             >= -float(pmax[k] + TIE_ABOVE) * (1 - mu[g]))
    emb.mu[t] = mu
    return mu

def start_values(emb: Embedding, net: TrainedModel, x_by_key: dict, mu_by_t: dict
                 ) -> list[tuple[mip.Var, float]]:
    """Values of every embedding variable for given feature vectors (a complete MIP start)."""
    out: list[tuple[mip.Var, float]] = []
    for t, mu in emb.mu.items():
        sel = mu_by_t[t]
        for g, var in enumerate(mu):
            out.append((var, 1.0 if sel == g else 0.0))
        if t in emb.mu_none:
            out.append((emb.mu_none[t], 1.0 if sel is None else 0.0))
    for t, slots in emb.slots.items():
        x = x_by_key[(t,)]
        G = len(slots)
        out += [(slots[g], float(x[G + g])) for g in range(G)]
    shared_h = {}  # the shared neurons at the hour's real commitment and load
    for t, neurons in emb.shared.items():
        z_pre = net.layers[0].weight @ np.asarray(x_by_key[(t,)], float) + net.layers[0].bias
        shared_h[t] = np.maximum(z_pre, 0.0)
        for n, (kind, z, a, *_) in neurons.items():
            if kind == "relu":
                out += [(z, float(shared_h[t][n])), (a, 1.0 if z_pre[n] > 0 else 0.0)]
    for copy in emb.copies:
        h = np.asarray(x_by_key[copy.key], dtype=np.float64)
        if copy.slot is not None:
            out.append((copy.slot, float(h[emb.info["units"] + copy.trip])))
        for l, layer in enumerate(net.layers[:-1]):
            z_pre = layer.weight @ h + layer.bias
            h = np.maximum(z_pre, 0.0)
            for n, (kind, z, a) in enumerate(copy.layers[l]):
                if kind == "shared":
                    h[n] = shared_h[copy.key[0]][n]
                    continue
                if kind == "off":
                    h[n] = 0.0
                    continue
                if kind == "on":
                    h[n] = z_pre[n]
                    continue
                out.append((z, float(h[n])))
                if a is not None:  # a hypograph neuron has no binary
                    out.append((a, 1.0 if z_pre[n] > 0 else 0.0))
        y = float(net.layers[-1].weight[0] @ h + net.layers[-1].bias[0])
        out.append((copy.output, y))
    return out

"""The frequency-security constraint of eqs. (5)-(8), one network copy per hour (or per
online unit and hour), built on top of a :class:`fscuc.milp.uc.UCModel`.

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

Formulations
------------
``tight`` (default): a network copy per hour t and unit g, active when its gate is 1 (u_g, or
mu_g = "g is the largest unit" — the disjunctive form of eqs. 6-7, with the tie rule above).
Each copy reads the others' commitment, the constant 1 for g and its own slot variable, so
its input region is narrow and per-copy bounds (:mod:`fscuc.milp.bounds`, with the proven cap
on shed load) are the big-M constants; stable neurons are folded (active ones substituted,
no variable), copies proven always secure dropped, gates proven never secure fixed to 0.
*Envelope cuts* carry the network into the commitment: ``P_g <= alpha + beta . u`` (per unit,
every-online-unit) or ``max_k P_k <= alpha + beta . u`` (per hour, largest-unit), valid for
every secure integer commitment (enumerated with interval bounds); more are separated at
the root LP by :func:`fscuc.milp.solve._separate`.  These, not big-M, lift the root LP.
``paper``: one copy per hour with one constant big-M for every neuron and the eq. (7c)
pairwise ``mu`` encoding with a constant Gamma, as published (ties are then the optimiser's
choice; ``exactness_err`` shows it).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mip
import numpy as np

from fscuc.milp import bounds as bd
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

    def separate(self, m: mip.Model, tol: float = 1.0) -> bool:
        """Add the cut lowest at the current LP solution if it cuts it off by > tol MW."""
        u_val = np.array([v.x for v in self.u], dtype=np.float64)
        gate_val = 1.0 if self.gate is None else float(self.gate.x)
        fit = bd._fit_envelope(self.us, self.pbar, self.scale, at=u_val)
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
    #: (:func:`shared_neurons`)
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
        out.append(bd.HourPolytope(load, 0.0 if s["curtailment"] else float(avail[t]),
                                   float(avail[t]),
                                   min(load, uc.info.get("shed_cap_mw", load))
                                   if s["shedding"] else 0.0,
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


def _extra_exprs(uc: UCModel, t: int, lay: FeatureLayout, one: int | None = None) -> list:
    """:func:`extra_columns` of hour t; ``one``: that unit's commitment reads as the constant
    1 (a gated copy), so its headroom is ``Pmax - P`` (= the feature whenever the copy is
    active)."""
    u = [1.0 if k == one else v for k, v in enumerate(uc.u[t])]
    return extra_columns(lay, u, uc.p[t], uc.day.load_mw[t],
                         uc.wind_expr(t) if lay.wind_col is not None else None)


def _input_exprs(uc: UCModel, t: int, slots: list, context: FeatureLayout) -> list:
    return [uc.u[t][g] for g in range(uc.system.units.count)] + list(slots) + \
        _extra_exprs(uc, t, context)


def _lin(weights: np.ndarray, bias: float, terms: list) -> mip.LinExpr:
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
    its only binaries are those of the commitment-only neurons."""
    if net.info.get("shape") != "concave-dispatch" or len(net.layers) < 2:
        return set()
    return {int(n) for n in np.flatnonzero(np.asarray(net.layers[-1].weight)[0] < 0)}


def shared_neurons(net: TrainedModel, lay: FeatureLayout) -> list[int]:
    """Neurons of a one-hidden-layer network that read only the commitment and the hour's
    load (a ``concave-dispatch`` network's commitment neurons).

    A gated copy for unit g reads the constant 1 for u_g and the real commitment elsewhere,
    so whenever the copy is active (u_g = 1) such a neuron equals the same neuron evaluated
    at the real commitment: one neuron per hour, shared by all the hour's copies, is exact
    where it matters (the inactive copies are relaxed by their big-M), and it gives the hour
    one set of binaries instead of one per copy."""
    if len(net.layers) != 2:
        return []
    w = np.asarray(net.layers[0].weight)
    allowed = np.zeros(w.shape[1], dtype=bool)
    allowed[:lay.n_units] = True
    if lay.load_col is not None:
        allowed[lay.load_col] = True
    hypo = hypograph_neurons(net)
    return [n for n in range(w.shape[0]) if n not in hypo and not np.any(w[n, ~allowed])]


def _interval(bias: float, wn: np.ndarray, drop: int | None = None) -> tuple[float, float]:
    """Bounds of ``bias + wn . u`` over binary u (``drop``: that unit offline)."""
    if drop is not None:
        wn = np.where(np.arange(len(wn)) == drop, 0.0, wn)
    return bias + float(np.minimum(wn, 0).sum()), bias + float(np.maximum(wn, 0).sum())


def _add_shared(m: mip.Model, net: TrainedModel, lay: FeatureLayout, u: list, load_mw: float,
                neurons: list[int], name: str) -> dict:
    """The hour's shared neurons (eqs. 8c-8e, interval bounds over the commitments its units
    can take): ``{neuron: (kind, term, binary, bias, weights)}`` (kind as in NetCopy)."""
    w, b = np.asarray(net.layers[0].weight), np.asarray(net.layers[0].bias)
    can_on = np.array([v.ub >= 0.5 for v in u])
    out = {}
    for n in neurons:
        bias = float(b[n]) + (float(w[n, lay.load_col]) * float(load_mw)
                              if lay.load_col is not None else 0.0)
        wn = w[n, :lay.n_units] * can_on
        lo, hi = _interval(bias, wn)
        z_pre = _lin(wn, bias, u)
        if hi <= 0:
            out[n] = ("off", 0.0, None, bias, wn)
        elif lo >= 0:
            out[n] = ("on", z_pre, None, bias, wn)
        else:
            z = m.add_var(f"{name}_z{n}", lb=0.0, ub=hi)
            a = m.add_var(f"{name}_a{n}", var_type=mip.BINARY)
            m.add_constr(z >= z_pre)
            m.add_constr(z <= z_pre - lo * (1 - a))
            m.add_constr(z <= hi * a)
            out[n] = ("relu", z, a, bias, wn)
    return out


def _output_floor(net: TrainedModel, off: list, shared: dict, off_unit: int | None) -> float:
    """A lower bound of a one-hidden-layer copy's output while its gate is off (the big-M of
    the gate): its own neurons' bounds over the inactive region ``off``, the shared neurons'
    over the commitments left (``off_unit``: the unit then offline, every-online-unit)."""
    w2, b2 = np.asarray(net.layers[-1].weight[0]), float(net.layers[-1].bias[0])
    lo_off, hi_off = off[0]
    total = b2
    for n, wgt in enumerate(w2):
        if n in shared:
            lo, hi = _interval(shared[n][3], shared[n][4], off_unit)
        else:
            lo, hi = lo_off[n], hi_off[n]
        lo, hi = max(lo, 0.0), max(hi, 0.0)
        total += wgt * (lo if wgt >= 0 else hi)
    return float(total)


def add_network(m: mip.Model, net: TrainedModel, x: list, pre: list, *, fold: bool,
                const_m: float | None, name: str, shared: dict | None = None
                ) -> tuple[mip.Var, list, int]:
    """Eqs. (8a)-(8g) for one copy.  Returns (output var, neurons, folded count); the
    neurons of :func:`hypograph_neurons` get the hypograph rows instead (no binary), those in
    ``shared`` (first hidden layer, see :func:`shared_neurons`) are the hour's."""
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
            z_pre = _lin(layer.weight[n], layer.bias[n], terms)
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
    m.add_constr(y == _lin(last.weight[0], last.bias[0], terms))
    return y, neurons_per_layer, folded


def embed(uc: UCModel, net: TrainedModel, criterion: str, formulation: str,
          tighten: bool, presolve: bool = True, cut_deadline: float | None = None,
          bounds: str = "enumerate") -> Embedding:
    """Add the frequency constraint of ``net`` for every hour of ``uc``.

    ``presolve`` (tight formulation with tightening): drop copies proven always secure and
    fix off units (or mu) proven never secure.  ``bounds``: ``"enumerate"`` (exact over the
    hour's integer commitments, where the case is small enough and the features have no
    context) or ``"lp"`` (the hour's relaxation)."""
    m, un = uc.model, uc.system.units
    T, G = uc.hours, un.count
    context = layout_of(net, uc.system)
    pmax = np.asarray(un.pmax_mw, float)
    polys = hour_polytopes(uc)
    emb = Embedding()
    paper = formulation == "paper"
    fold = not paper
    presolve = presolve and tighten and not paper
    n_hidden = sum(net.hidden)
    if not paper:
        return _embed_gated(uc, net, criterion, tighten, presolve, polys, emb, cut_deadline,
                            bounds == "enumerate")

    # Per-copy bounds.
    def interval_for(poly, trip_units):
        lo, hi = bd.feature_box(poly, context)
        mask = np.zeros(G, dtype=bool)
        mask[list(trip_units)] = True
        hi = hi.copy()
        hi[G:2 * G] = np.where(mask, hi[G:2 * G], 0.0)
        return bd.interval_forward(net.layers, lo, hi)

    plans = []  # (key, bounds, trip)
    for t in range(T):
        poly = polys[t]
        if criterion == "largest-unit":
            ib = interval_for(poly, range(G))
            if tighten:
                parts = {g: bd.disjunct_bounds(net.layers, poly.with_status(g, True), g, context,
                                               ib) for g in range(G)}
                parts[None] = bd.disjunct_bounds(net.layers, poly.all_off(), None, context, ib)
                nb = bd.hull(parts)
            else:
                nb = bd.NetBounds(ib)
            plans.append(((t,), nb, None))
        else:
            for g in range(G):
                ib = interval_for(poly, [g])
                if tighten:
                    parts = {g: bd.disjunct_bounds(net.layers, poly.with_status(g, True), g,
                                                   context, ib),
                             None: bd.disjunct_bounds(net.layers, poly.with_status(g, False),
                                                      None, context, ib)}
                    nb = bd.hull(parts)
                else:
                    nb = bd.NetBounds(ib)
                plans.append(((t, g), nb, g))

    if paper:  # one constant for all neurons (valid: the largest interval bound)
        emb.big_m = float(max(max(np.abs(lo).max(), np.abs(hi).max())
                              for _, nb, _ in plans if nb is not None
                              for lo, hi in nb.pre[:-1])) if n_hidden else 0.0
    gamma = float(pmax.max())

    for key, nb, g in plans:
        t = key[0]
        emb.neurons_total += n_hidden
        if nb is None:  # hour/unit relaxation empty: nothing to constrain
            emb.neurons_folded += n_hidden
            emb.copies_dropped += 1
            continue
        out_lo = nb.pre[-1][0][0]
        if criterion == "every-online-unit":
            on = nb.out_by_disjunct.get(g)
            off = nb.out_by_disjunct.get(None)
            if presolve and on is not None and on[0] >= net.bound + FEAS_EPS_HZ:
                emb.neurons_folded += n_hidden  # always secure when online: no copy needed
                emb.copies_dropped += 1
                continue
            if presolve and (on is None or on[1] < net.bound + FEAS_EPS_HZ):
                uc.u[t][g].ub = 0.0  # never secure when online: the unit stays off
                emb.units_fixed_off += 1
                emb.neurons_folded += n_hidden
                emb.copies_dropped += 1
                continue
            slots = [0.0] * G
            slots[g] = uc.p[t][g]
            x = _input_exprs(uc, t, slots, context)
            y, neurons, folded = add_network(m, net, x, nb.pre, fold=fold, const_m=emb.big_m,
                                             name=f"n{t}_{g}")
            if paper:
                big = max(emb.big_m or 0.0, net.bound - out_lo, 0.0) * 1.0 + 1.0
            else:
                big = max(0.0, net.bound + FEAS_EPS_HZ - (off[0] if off is not None else out_lo))
            m.add_constr(y >= net.bound + FEAS_EPS_HZ - big * (1 - uc.u[t][g]), name=f"freq_{t}_{g}")
        else:
            if presolve and out_lo >= net.bound + FEAS_EPS_HZ:
                emb.neurons_folded += n_hidden  # every disjunct secure: the hour is safe
                emb.copies_dropped += 1
                continue
            slots = _largest_unit_slots(uc, emb, t, nb, net, paper, gamma, presolve)
            x = _input_exprs(uc, t, slots, context)
            y, neurons, folded = add_network(m, net, x, nb.pre, fold=fold, const_m=emb.big_m,
                                             name=f"n{t}")
            m.add_constr(y >= net.bound + FEAS_EPS_HZ, name=f"freq_{t}")  # (8h)
        emb.neurons_folded += folded
        emb.copies.append(NetCopy(key, y, neurons))
    return emb


def copy_input(x: np.ndarray, g: int, n_units: int, pmin_g: float,
               lay: FeatureLayout | None = None) -> np.ndarray:
    """The input a gated copy for unit g sees, given the schedule's eq. (2) features with g
    in the trip slot: commitment entry g is the constant 1 and the slot is the copy's own
    variable, max(P_g, Pmin_g) (equal to the features whenever the copy is active); g's
    headroom reads ``Pmax_g - P_g`` (``_extra_exprs``)."""
    x = np.array(x, dtype=np.float64)
    if lay is not None and lay.headroom_col is not None:
        x[..., lay.headroom_col + g] = lay.pmax_mw[g] - x[..., n_units + g]
    x[..., g] = 1.0
    x[..., n_units + g] = np.maximum(x[..., n_units + g], pmin_g)
    return x


def _embed_gated(uc: UCModel, net: TrainedModel, criterion: str, tighten: bool,
                 presolve: bool, polys: list, emb: Embedding,
                 cut_deadline: float | None = None, enumerate_ok: bool = True) -> Embedding:
    """The ``tight`` formulation: one network copy per hour t and unit g, active when its
    gate is 1 — ``u_g`` (every-online-unit) or ``mu_g``, "g is the largest unit" (largest-unit,
    the disjunctive form of eqs. 6-7).

    The copy reads the real commitment of the other units, the constant 1 for unit g and its
    own slot variable ``s`` in [Pmin_g, Pmax_g] with ``s = P_g`` when the gate is 1 (free
    otherwise).  So every copy's input stays in a narrow region — g online, its slot between
    its limits, the hour's load served — whose per-copy bounds (:func:`bounds.region_bounds`)
    are the big-M constants; stable neurons are folded.  The constraint
    ``y >= bound - M (1 - gate)`` uses the smallest valid M, from the bound of y over the
    inactive region."""
    m, un = uc.model, uc.system.units
    T, G = uc.hours, un.count
    context = layout_of(net, uc.system)
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    n_hidden = sum(net.hidden)
    emb.info["units"] = G
    emb.info["hours_no_secure"] = {}
    need = net.bound + FEAS_EPS_HZ
    lu = criterion == "largest-unit"
    import time

    def cuts_ok() -> bool:  # envelope cuts are optional: skip them past the deadline
        ok = cut_deadline is None or time.perf_counter() < cut_deadline
        if not ok:
            emb.info["envelopes_skipped"] = emb.info.get("envelopes_skipped", 0) + 1
        return ok

    exact = enumerate_ok and tighten and not context and G <= 12
    share = shared_neurons(net, context) if context else []
    for t in range(T):
        poly = polys[t]
        shared = None
        if share:
            shared = _add_shared(m, net, context, list(uc.u[t]), uc.day.load_mw[t], share,
                                 f"sh{t}")
            emb.shared[t] = shared
            emb.info["shared_neurons"] = emb.info.get("shared_neurons", 0) + len(share)
        mu = None
        if lu:
            mu = mu_tie_rule(uc, emb, t, poly)
        top_cut = None
        if lu and tighten and cuts_ok():  # the largest output this commitment can trip securely
            env = bd.largest_envelope(net.layers, poly, context, need, TIE_BELOW)
            if env is not None:
                top = m.add_var(f"top_{t}", lb=0.0)  # >= every output: the largest
                for g in range(G):
                    m.add_constr(top >= uc.p[t][g])
                emb.envelopes.append(Envelope(top, None, list(uc.u[t]), *env[2]))
                emb.envelopes[-1].add(m, env[0], env[1])
                top_cut = (env[0], env[1])
        best_hi = -np.inf
        n_possible = 0
        for g in range(G):
            gate = mu[g] if lu else uc.u[t][g]
            emb.neurons_total += n_hidden
            if gate.ub < 0.5:  # the unit is off by the initial state
                emb.neurons_folded += n_hidden
                emb.copies_dropped += 1
                continue
            if exact:
                cb = bd.gated_copy_bounds(net.layers, poly, g, need, largest=lu,
                                          tie_mw=TIE_BELOW, top_cut=top_cut,
                                          envelope=not lu and cuts_ok())
                on_full, on, off = cb.on_full, cb.on, cb.off
                never = cb.cap is None or on is None
                best_hi = max(best_hi, cb.out_max)
            else:
                p_on, box = _active_region(net, uc, poly, g, lu, context)
                on, off = _region_bounds(net, poly, g, lu, context, tighten, p_on, box)
                on_full = on
                never = on is None or on[-1][1][0] < need
                if on is not None:
                    best_hi = max(best_hi, float(on[-1][1][0]))
            if presolve and never:
                gate.ub = 0.0  # no secure point while active: g must not be online / largest
                emb.units_fixed_off += 1
                emb.neurons_folded += n_hidden
                emb.copies_dropped += 1
                continue
            n_possible += 1
            if presolve and on_full[-1][0][0] >= need:
                emb.neurons_folded += n_hidden  # always secure while active: no copy needed
                emb.copies_dropped += 1
                continue
            if exact:  # the rows the active region's bounds rely on: added always
                _add_cap(uc, emb, t, g, lu, gate, cb.cap)
                if cb.envelope is not None:
                    env = cb.envelope
                    emb.envelopes.append(Envelope(uc.p[t][g], gate, list(uc.u[t]), *env[2]))
                    emb.envelopes[-1].add(m, env[0], env[1])
            elif tighten:
                _add_caps(uc, emb, net, p_on, box, t, g, lu, context, gate, need, cuts_ok)
            pre = _hull(on, off)
            slot = m.add_var(f"s_{t}_{g}", lb=float(pmin[g]), ub=float(pmax[g]))
            if lu:
                m.add_constr(slot >= uc.p[t][g], name=f"slot_lo_{t}_{g}")
                m.add_constr(slot <= uc.p[t][g] + float(pmax[g]) * (1 - gate),
                             name=f"slot_hi_{t}_{g}")
            else:  # P_g online, Pmin_g offline: the inactive region is one point per commitment
                m.add_constr(slot == uc.p[t][g] + float(pmin[g]) * (1 - gate),
                             name=f"slot_{t}_{g}")
            x = [uc.u[t][k] if k != g else 1.0 for k in range(G)]
            x += [0.0] * G
            x[G + g] = slot
            x += _extra_exprs(uc, t, context, one=g)
            y, neurons, folded = add_network(m, net, x, pre, fold=True, const_m=None,
                                             name=f"n{t}_{g}", shared=shared)
            if shared:  # the shared neurons range over every commitment, the copy's own not
                floor = _output_floor(net, off if off is not None else pre, shared,
                                      None if lu else g)
                big = max(0.0, need - floor)
            else:
                off_lo = off[-1][0][0] if off is not None else pre[-1][0][0]
                big = max(0.0, need - float(min(off_lo, pre[-1][0][0])))
            m.add_constr(y >= need - big * (1 - gate), name=f"freq_{t}_{g}")
            emb.neurons_folded += folded
            emb.copies.append(NetCopy((t, g), y, neurons, gate=gate, slot=slot, trip=g))
        if n_possible == 0:
            emb.info["hours_no_secure"][t] = best_hi
    return emb


def _active_region(net, uc, poly, g, lu, context):
    """Copy g's active region as an hour polytope (g online; for largest-unit nobody above
    P_g + tie) and the interval bounds over the copy's plain input box."""
    un = uc.system.units
    G = un.count
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    p_on = poly.with_status(g, True)
    if lu:
        cap = np.full(G, pmax[g] + TIE_BELOW)
        cap[g] = pmax[g]
        p_on = p_on.with_pmax(cap)
    lo_x, hi_x = bd.feature_box(poly, context)
    lo_x[G:2 * G], hi_x[G:2 * G] = 0.0, 0.0
    lo_x[g] = hi_x[g] = 1.0
    lo_x[G + g], hi_x[G + g] = pmin[g], pmax[g]
    return p_on, bd.interval_forward(net.layers, lo_x, hi_x)


def _region_bounds(net, poly, g, lu, context, tighten, p_on, box):
    """Bounds of copy g over its active region ``p_on`` and its inactive region from the
    hour's relaxation (LP over the hour polytope; used with context features or too many
    units to enumerate); ``box``: the interval bounds of :func:`_active_region`."""
    pmin, pmax = poly.pmin_mw, poly.pmax_mw
    p_off = poly if lu else poly.with_status(g, False)  # the others as the hour allows
    if not tighten:
        return (box if p_on.feasible() else None), (box if p_off.feasible() else None)
    on = bd.region_bounds(net.layers, p_on, context, box, trip=g, one=g)
    # Inactive: largest-unit leaves the slot free in [Pmin, Pmax]; every-online-unit pins it
    # to Pmin (slot = P_g + Pmin_g (1 - u_g)).
    s_hi = float(pmax[g]) if lu else float(pmin[g])
    off = bd.region_bounds(net.layers, p_off, context, box, one=g,
                           slot_box=(g, float(pmin[g]), s_hi))
    return on, off


def _add_cap(uc, emb, t, g, lu, gate, cap):
    """P_g <= cap while the copy of g is active (a proven secure output cap)."""
    pmax_g = float(uc.system.units.pmax_mw[g])
    if cap is None or cap >= pmax_g - 1e-6:
        return
    emb.info["caps"] = emb.info.get("caps", 0) + 1
    p = uc.p[t][g]
    if lu:
        uc.model.add_constr(p <= cap + (pmax_g - cap) * (1 - gate), name=f"cap_{t}_{g}")
    else:
        uc.model.add_constr(p <= cap * gate, name=f"cap_{t}_{g}")


def _add_caps(uc, emb, net, p_on, box, t, g, lu, context, gate, need, cuts_ok):
    """Relaxation-based output cap and envelope cut (the non-enumerated path)."""
    _add_cap(uc, emb, t, g, lu, gate,
             bd.secure_output_cap(net.layers, p_on, g, context, box, need))
    if not lu and cuts_ok():
        env = bd.secure_envelope(net.layers, p_on, g, context, need)
        if env is not None:
            emb.envelopes.append(Envelope(uc.p[t][g], gate, list(uc.u[t]), *env[2]))
            emb.envelopes[-1].add(uc.model, env[0], env[1])


def _hull(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return [(np.minimum(x[0], y[0]), np.maximum(x[1], y[1])) for x, y in zip(a, b)]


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


def _largest_unit_slots(uc, emb, t, nb, net, paper, gamma, tighten):
    """Eqs. (6)-(7): mu selects the tripped unit, slot_g = P_g * mu_g."""
    m, un = uc.model, uc.system.units
    G = un.count
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    u, p = uc.u[t], uc.p[t]
    mu = [m.add_var(f"mu_{t}_{g}", var_type=mip.BINARY) for g in range(G)]
    slots = [m.add_var(f"slot_{t}_{g}", lb=0.0, ub=float(pmax[g])) for g in range(G)]
    if paper:
        m.add_constr(mip.xsum(mu) == 1)  # (7d)
        for g in range(G):
            for k in range(G):
                if k != g:
                    m.add_constr(p[k] - p[g] <= gamma * (1 - mu[g]))  # (7c)
            m.add_constr(slots[g] - p[g] >= -gamma * (1 - mu[g]))  # (7e)
            m.add_constr(slots[g] - p[g] <= gamma * (1 - mu[g]))  # (7f)
            m.add_constr(slots[g] <= gamma * mu[g])  # (7g)
    else:
        any_off = nb.out_by_disjunct.get(None) is not None
        total = mip.xsum(mu)
        if any_off:
            none = m.add_var(f"mu_none_{t}", lb=0.0, ub=1.0)
            for g in range(G):
                m.add_constr(none <= 1 - u[g])
            total = total + none
            emb.mu_none[t] = none
        m.add_constr(total == 1)
        for g in range(G):
            m.add_constr(mu[g] <= u[g])
            on = nb.out_by_disjunct.get(g)
            if tighten and (on is None or on[1] < net.bound + FEAS_EPS_HZ):
                mu[g].ub = 0.0  # g tripping is never secure: g must not be the largest
            for k in range(G):
                if k == g:
                    continue
                if k > g:  # mu_g = 1 => P_g >= P_k - a
                    if pmax[k] <= pmin[g] + TIE_BELOW:
                        continue
                    m.add_constr(p[g] - p[k] >= -TIE_BELOW - float(pmax[k]) * (1 - mu[g]))
                else:  # mu_g = 1 => P_g >= P_k + b u_k
                    if pmax[k] + TIE_ABOVE <= pmin[g]:
                        continue
                    m.add_constr(p[g] - p[k] - TIE_ABOVE * u[k]
                                 >= -float(pmax[k] + TIE_ABOVE) * (1 - mu[g]))
            # slot_g = P_g * mu_g, exact for binary mu
            m.add_constr(slots[g] <= float(pmax[g]) * mu[g])
            m.add_constr(slots[g] <= p[g])
            m.add_constr(slots[g] >= p[g] - float(pmax[g]) * (1 - mu[g]))
    emb.mu[t] = mu
    emb.slots[t] = slots
    return slots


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

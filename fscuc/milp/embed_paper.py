"""The ``paper`` formulation, as published (kept for comparison): one copy per hour
(largest-unit, the slots chosen by ``mu`` with the pairwise eq. 7c encoding and a constant
Gamma) or per hour and unit (every-online-unit), one constant big-M for every neuron, no
folding and no presolve.  Ties are then the optimiser's choice (``exactness_err`` shows it).
"""
from __future__ import annotations

import mip
import numpy as np

from fscuc.milp import bounds as bd
from fscuc.milp.embed import (FEAS_EPS_HZ, Embedding, NetCopy, add_network, input_exprs,
                              layout_of)
from fscuc.milp.uc import UCModel
from fscuc.types import TrainedModel


def embed_paper(uc: UCModel, net: TrainedModel, criterion: str, tighten: bool, polys: list,
                emb: Embedding, bound_t: np.ndarray) -> Embedding:
    """Add every hour's copies; ``tighten``: per-copy bounds over the disjuncts (the
    largest interval bound is the constant big-M either way); ``bound_t``: each hour's
    bound."""
    m = uc.model
    G = uc.system.units.count
    context = layout_of(net, uc.system)
    n_hidden = sum(net.hidden)
    plans = _plans(uc, net, criterion, tighten, polys, context)
    # one constant for all neurons (valid: the largest interval bound)
    emb.big_m = float(max(max(np.abs(lo).max(), np.abs(hi).max())
                          for _, nb, _ in plans if nb is not None
                          for lo, hi in nb.pre[:-1])) if n_hidden else 0.0
    gamma = float(np.asarray(uc.system.units.pmax_mw, float).max())
    for key, nb, g in plans:
        t = key[0]
        bound = float(bound_t[t])
        need = bound + FEAS_EPS_HZ
        emb.neurons_total += n_hidden
        if nb is None:  # hour/unit relaxation empty: nothing to constrain
            emb.neurons_folded += n_hidden
            emb.copies_dropped += 1
            continue
        out_lo = nb.pre[-1][0][0]
        if criterion == "every-online-unit":
            slots = [0.0] * G
            slots[g] = uc.p[t][g]
            x = input_exprs(uc, t, slots, context)
            y, neurons, folded = add_network(m, net, x, nb.pre, fold=False,
                                             const_m=emb.big_m, name=f"n{t}_{g}")
            big = max(emb.big_m or 0.0, bound - out_lo, 0.0) * 1.0 + 1.0
            m.add_constr(y >= need - big * (1 - uc.u[t][g]), name=f"freq_{t}_{g}")
        else:
            slots = _largest_unit_slots(uc, emb, t, gamma)
            x = input_exprs(uc, t, slots, context)
            y, neurons, folded = add_network(m, net, x, nb.pre, fold=False,
                                             const_m=emb.big_m, name=f"n{t}")
            m.add_constr(y >= need, name=f"freq_{t}")  # (8h)
        emb.neurons_folded += folded
        emb.copies.append(NetCopy(key, y, neurons))
    return emb


def _plans(uc, net, criterion, tighten, polys, context) -> list:
    """(key, bounds, trip unit) per copy: (t,) for largest-unit, (t, g) otherwise; the
    bounds are interval bounds, hulled over the disjuncts with ``tighten``."""
    G = uc.system.units.count

    def interval_for(poly, trip_units):
        lo, hi = bd.feature_box(poly, context)
        mask = np.zeros(G, dtype=bool)
        mask[list(trip_units)] = True
        hi = hi.copy()
        hi[G:2 * G] = np.where(mask, hi[G:2 * G], 0.0)
        return bd.interval_forward(net.layers, lo, hi)

    plans = []
    for t in range(uc.hours):
        poly = polys[t]
        if criterion == "largest-unit":
            ib = interval_for(poly, range(G))
            if tighten:
                parts = {g: bd.disjunct_bounds(net.layers, poly.with_status(g, True), g,
                                               context, ib) for g in range(G)}
                parts[None] = bd.disjunct_bounds(net.layers, poly.all_off(), None, context, ib)
                nb = bd.hull(parts)
            else:
                nb = bd.NetBounds(ib)
            plans.append(((t,), nb, None))
            continue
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
    return plans


def _largest_unit_slots(uc, emb, t, gamma):
    """Eqs. (6)-(7): mu selects the tripped unit, slot_g = P_g mu_g (7c-7g)."""
    m, un = uc.model, uc.system.units
    G = un.count
    pmax = np.asarray(un.pmax_mw, float)
    p = uc.p[t]
    mu = [m.add_var(f"mu_{t}_{g}", var_type=mip.BINARY) for g in range(G)]
    slots = [m.add_var(f"slot_{t}_{g}", lb=0.0, ub=float(pmax[g])) for g in range(G)]
    m.add_constr(mip.xsum(mu) == 1)  # (7d)
    for g in range(G):
        for k in range(G):
            if k != g:
                m.add_constr(p[k] - p[g] <= gamma * (1 - mu[g]))  # (7c)
        m.add_constr(slots[g] - p[g] >= -gamma * (1 - mu[g]))  # (7e)
        m.add_constr(slots[g] - p[g] <= gamma * (1 - mu[g]))  # (7f)
        m.add_constr(slots[g] <= gamma * mu[g])  # (7g)
    emb.mu[t] = mu
    emb.slots[t] = slots
    return slots

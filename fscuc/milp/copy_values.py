"""An embedded model's copies at a given schedule: their inputs (the schedule's features as
each copy reads them), the complete MIP start, and the exactness of a solution (the MILP's
network outputs against the float64 forward pass)."""
from __future__ import annotations

import numpy as np

from fscuc.milp import embed as em
from fscuc.milp.uc import UCModel
from fscuc.system.features import features, largest_unit, row_inputs
from fscuc.types import TrainedModel


def features_by_key(uc: UCModel, emb: em.Embedding, net: TrainedModel, sched: dict) -> dict:
    """Copy key -> the input that copy reads at ``sched`` ((t,): the hour's eq. 3 features;
    (t, g): g in the trip slot, as a gated copy sees it)."""
    u, p = sched["commitment"], sched["dispatch_mw"]
    T, G = u.shape
    ctx = row_inputs(net.feature_set, uc.day.load_mw, sched["wind_used_mw"])
    pmax = uc.system.units.pmax_mw
    out = {}
    x = features(u, p, feature_set=net.feature_set, pmax_mw=pmax, **ctx)
    for t in range(T):
        out[(t,)] = x[t]
    if emb.copies and len(emb.copies[0].key) == 2:
        pmin = np.asarray(uc.system.units.pmin_mw, float)
        gated = any(c.trip is not None for c in emb.copies)
        for g in range(G):
            xg = features(u, p, np.full(T, g), feature_set=net.feature_set, pmax_mw=pmax,
                          **ctx)
            if gated:
                xg = em.copy_input(xg, g, G, float(pmin[g]), em.layout_of(net, uc.system))
            for t in range(T):
                out[(t, g)] = xg[t]
    return out


def mip_start_values(uc: UCModel, emb: em.Embedding | None, net: TrainedModel | None,
                     sched: dict) -> list:
    """A complete MIP start for ``sched``: the UC's variables and every copy's."""
    values = uc.start_values(sched["commitment"], sched["dispatch_mw"], sched["wind_used_mw"],
                             sched["shed_mw"])
    if emb is not None:
        x = features_by_key(uc, emb, net, sched)
        lu = largest_unit(sched["commitment"], sched["dispatch_mw"])
        mu = {t: (int(lu[t]) if sched["commitment"][t].any() else None) for t in emb.mu}
        values += em.start_values(emb, net, x, mu)
    return values


def exactness(uc: UCModel, emb: em.Embedding, net: TrainedModel, sched: dict,
              y_mip: dict) -> float:
    """max |MILP output - forward(features(schedule))| over the copies that constrain the
    schedule (a gated copy that is inactive evaluates a stand-in input and is skipped)."""
    u, p = sched["commitment"], sched["dispatch_mw"]
    ctx = row_inputs(net.feature_set, uc.day.load_mw, sched["wind_used_mw"])
    pmax = uc.system.units.pmax_mw
    lu = features(u, p, feature_set=net.feature_set, pmax_mw=pmax, **ctx)  # eq. (3) tie rule
    one_sided = bool(em.hypograph_neurons(net))
    errs = []
    for c in emb.copies:
        t = c.key[0]
        if c.gate is not None and c.gate.x < 0.5:
            continue
        if len(c.key) == 1 or emb.mu:
            x = lu[t]  # largest unit: the copy must evaluate features() itself
        else:
            x = features(u[t:t + 1], p[t:t + 1], np.array([c.key[1]]),
                         feature_set=net.feature_set, pmax_mw=pmax,
                         **{k: v[t:t + 1] for k, v in ctx.items()})[0]
        diff = y_mip[c.key] - float(net.forward(x))
        # hypograph neurons let y sit below the forward pass: only overstating is an error
        errs.append(max(diff, 0.0) if one_sided else abs(diff))
    return float(max(errs)) if errs else 0.0

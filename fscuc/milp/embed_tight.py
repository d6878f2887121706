"""The ``tight`` formulation: one network copy per hour t and unit g, active when its gate
is 1 — ``u_g`` (every-online-unit) or ``mu_g``, "g is the largest unit" (largest-unit, the
disjunctive form of eqs. 6-7 with the tie rule of :func:`fscuc.milp.embed.mu_tie_rule`).

The copy reads the real commitment of the other units, the constant 1 for unit g and its own
slot variable ``s`` in [Pmin_g, Pmax_g] with ``s = P_g`` when the gate is 1 (free otherwise).
So every copy's input stays in a narrow region — g online, its slot between its limits, the
hour's load served — whose per-copy bounds are the big-M constants: exact over the hour's
integer commitments (:mod:`fscuc.milp.copy_bounds`, eq. 2 features and at most 12 units) or
over the hour's relaxation (:func:`fscuc.milp.bounds.region_bounds`).  Stable neurons are
folded, copies proven always secure dropped, gates proven never secure fixed to 0.  The row
``y >= bound - M (1 - gate)`` uses the smallest valid M, from the bound of y over the inactive
region.  *Envelope cuts* carry the network into the commitment (``P_g <= alpha + beta . u``
per unit, every-online-unit, or ``max_k P_k <= alpha + beta . u`` per hour, largest-unit);
more are separated at the root LP (:func:`fscuc.milp.rounds.separate_envelopes`).
"""
from __future__ import annotations

import time

import numpy as np

from fscuc.milp import bounds as bd
from fscuc.milp.copy_bounds import gated_copy_bounds
from fscuc.milp.embed import (FEAS_EPS_HZ, TIE_BELOW, Embedding, Envelope, NetCopy,
                              add_network, add_top_cut, extra_exprs, layout_of, mu_tie_rule)
from fscuc.milp.envelopes import largest_envelope, secure_envelope
from fscuc.milp.kinks import commitments
from fscuc.milp.shared_neurons import add_shared, output_floor, shared_envelope, shared_neurons
from fscuc.milp.uc import UCModel
from fscuc.types import TrainedModel


def embed_tight(uc: UCModel, net: TrainedModel, criterion: str, tighten: bool,
                presolve: bool, polys: list, emb: Embedding, bound_t: np.ndarray,
                cut_deadline: float | None = None, enumerate_ok: bool = True) -> Embedding:
    """Add every hour's gated copies of ``net`` to ``uc`` (see the module doc).
    ``bound_t``: each hour's bound; ``cut_deadline``: envelope cuts are skipped past it
    (they are optional); ``enumerate_ok``: exact enumerated bounds where the case allows
    them."""
    _Tight(uc, net, criterion, tighten, presolve, emb, bound_t, cut_deadline,
           enumerate_ok).embed(polys)
    return emb


class _Tight:
    """The state every copy of one embedding shares."""

    def __init__(self, uc, net, criterion, tighten, presolve, emb, bound_t, cut_deadline,
                 enumerate_ok):
        self.uc, self.net, self.emb, self.m = uc, net, emb, uc.model
        self.G = uc.system.units.count
        self.context = layout_of(net, uc.system)
        self.tighten, self.presolve, self.cut_deadline = tighten, presolve, cut_deadline
        self.lu = criterion == "largest-unit"
        self.need_t = [float(b) + FEAS_EPS_HZ for b in bound_t]  # what hour t's rows ask
        self.n_hidden = sum(net.hidden)
        self.exact = enumerate_ok and tighten and not self.context and self.G <= 12
        self.share = shared_neurons(net, self.context) if self.context else []

    def cuts_ok(self) -> bool:
        """Envelope cuts are optional: skip them past the deadline (and count it)."""
        ok = self.cut_deadline is None or time.perf_counter() < self.cut_deadline
        if not ok:
            self.emb.info["envelopes_skipped"] = self.emb.info.get("envelopes_skipped", 0) + 1
        return ok

    def embed(self, polys: list) -> None:
        self.emb.info["units"] = self.G
        self.emb.info["hours_no_secure"] = {}
        for t in range(self.uc.hours):
            self.hour(t, polys[t])

    def hour(self, t: int, poly) -> None:
        uc, emb = self.uc, self.emb
        shared = None
        if self.share:
            shared = add_shared(self.m, self.net, self.context, list(uc.u[t]),
                                uc.day.load_mw[t], self.share, f"sh{t}")
            emb.shared[t] = shared
            emb.info["shared_neurons"] = emb.info.get("shared_neurons", 0) + len(self.share)
            if self.tighten and self.cuts_ok():
                env = shared_envelope(self.m, self.net, shared, list(uc.u[t]),
                                      commitments(poly))
                if env is not None:
                    emb.envelopes.append(env)
                    emb.info["shared_cuts"] = emb.info.get("shared_cuts", 0) + 1
        mu = mu_tie_rule(uc, emb, t, poly) if self.lu else None
        top_cut = self.top_cut(t, poly) if self.lu and self.tighten and self.cuts_ok() else None
        best_hi, n_possible = -np.inf, 0
        for g in range(self.G):
            gate = mu[g] if self.lu else uc.u[t][g]
            emb.neurons_total += self.n_hidden
            if gate.ub < 0.5:  # the unit is off by the initial state
                self.drop()
                continue
            possible, hi = self.copy(t, g, gate, poly, top_cut, shared)
            best_hi = max(best_hi, hi)
            n_possible += possible
        if n_possible == 0:
            emb.info["hours_no_secure"][t] = best_hi

    def drop(self) -> None:
        self.emb.neurons_folded += self.n_hidden
        self.emb.copies_dropped += 1

    def top_cut(self, t: int, poly) -> tuple | None:
        """The largest output this commitment can trip securely (largest-unit): a ``top_t``
        above every output and its envelope cut; returns the cut's (alpha, beta)."""
        env = largest_envelope(self.net.layers, poly, self.context, self.need_t[t], TIE_BELOW)
        if env is None:
            return None
        add_top_cut(self.uc, self.emb, t, env)
        return env[0], env[1]

    def copy(self, t: int, g: int, gate, poly, top_cut, shared) -> tuple[bool, float]:
        """The copy of g's trip in hour t, unless the bounds drop it; returns (whether g's
        trip can be secure, the largest output seen while active)."""
        emb, need = self.emb, self.need_t[t]
        if self.exact:
            cb = gated_copy_bounds(self.net.layers, poly, g, need, largest=self.lu,
                                   tie_mw=TIE_BELOW, top_cut=top_cut,
                                   envelope=not self.lu and self.cuts_ok())
            on_full, on, off = cb.on_full, cb.on, cb.off
            never = cb.cap is None or on is None
            hi = cb.out_max
        else:
            p_on, box = self.active_region(poly, g)
            on, off = self.region_bounds(poly, g, p_on, box)
            on_full = on
            never = on is None or on[-1][1][0] < need
            hi = -np.inf if on is None else float(on[-1][1][0])
        if self.presolve and never:
            gate.ub = 0.0  # no secure point while active: g must not be online / largest
            emb.units_fixed_off += 1
            self.drop()
            return False, hi
        if self.presolve and on_full[-1][0][0] >= need:
            self.drop()  # always secure while active: no copy needed
            return True, hi
        if self.exact:  # the rows the active region's bounds rely on: added always
            self.add_cap(t, g, gate, cb.cap)
            if cb.envelope is not None:
                self.add_envelope(t, g, gate, cb.envelope)
        elif self.tighten:
            self.add_cap(t, g, gate, bd.secure_output_cap(self.net.layers, p_on, g,
                                                          self.context, box, need))
            if not self.lu and self.cuts_ok():
                env = secure_envelope(self.net.layers, p_on, g, self.context, need)
                if env is not None:
                    self.add_envelope(t, g, gate, env)
        self.add_copy(t, g, gate, on, off, shared)
        return True, hi

    def add_copy(self, t: int, g: int, gate, on, off, shared) -> None:
        """The slot, the network (eqs. 8a-8g) and the gated row y >= bound - M (1 - gate)."""
        uc, m, G, need = self.uc, self.m, self.G, self.need_t[t]
        pmin_g, pmax_g = float(uc.system.units.pmin_mw[g]), float(uc.system.units.pmax_mw[g])
        pre = _hull(on, off)
        slot = m.add_var(f"s_{t}_{g}", lb=pmin_g, ub=pmax_g)
        if self.lu:
            m.add_constr(slot >= uc.p[t][g], name=f"slot_lo_{t}_{g}")
            m.add_constr(slot <= uc.p[t][g] + pmax_g * (1 - gate), name=f"slot_hi_{t}_{g}")
        else:  # P_g online, Pmin_g offline: the inactive region is one point per commitment
            m.add_constr(slot == uc.p[t][g] + pmin_g * (1 - gate), name=f"slot_{t}_{g}")
        x = [uc.u[t][k] if k != g else 1.0 for k in range(G)]
        x += [0.0] * G
        x[G + g] = slot
        x += extra_exprs(uc, t, self.context, one=g)
        y, neurons, folded = add_network(m, self.net, x, pre, fold=True, const_m=None,
                                         name=f"n{t}_{g}", shared=shared)
        if shared:  # the shared neurons range over every commitment, the copy's own not
            floor = output_floor(self.net, off if off is not None else pre, shared,
                                 None if self.lu else g)
            big = max(0.0, need - floor)
        else:
            off_lo = off[-1][0][0] if off is not None else pre[-1][0][0]
            big = max(0.0, need - float(min(off_lo, pre[-1][0][0])))
        m.add_constr(y >= need - big * (1 - gate), name=f"freq_{t}_{g}")
        self.emb.neurons_folded += folded
        self.emb.copies.append(NetCopy((t, g), y, neurons, gate=gate, slot=slot, trip=g))

    def add_cap(self, t: int, g: int, gate, cap: float | None) -> None:
        """P_g <= cap while the copy of g is active (a proven secure output cap)."""
        uc = self.uc
        pmax_g = float(uc.system.units.pmax_mw[g])
        if cap is None or cap >= pmax_g - 1e-6:
            return
        self.emb.info["caps"] = self.emb.info.get("caps", 0) + 1
        p = uc.p[t][g]
        if self.lu:
            uc.model.add_constr(p <= cap + (pmax_g - cap) * (1 - gate), name=f"cap_{t}_{g}")
        else:
            uc.model.add_constr(p <= cap * gate, name=f"cap_{t}_{g}")

    def add_envelope(self, t: int, g: int, gate, env: tuple) -> None:
        uc = self.uc
        self.emb.envelopes.append(Envelope(uc.p[t][g], gate, list(uc.u[t]), *env[2]))
        self.emb.envelopes[-1].add(uc.model, env[0], env[1])

    def active_region(self, poly, g: int):
        """Copy g's active region as an hour polytope (g online; for largest-unit nobody
        above P_g + tie) and the interval bounds over the copy's plain input box."""
        G, un = self.G, self.uc.system.units
        pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
        p_on = poly.with_status(g, True)
        if self.lu:
            cap = np.full(G, pmax[g] + TIE_BELOW)
            cap[g] = pmax[g]
            p_on = p_on.with_pmax(cap)
        lo_x, hi_x = bd.feature_box(poly, self.context)
        lo_x[G:2 * G], hi_x[G:2 * G] = 0.0, 0.0
        lo_x[g] = hi_x[g] = 1.0
        lo_x[G + g], hi_x[G + g] = pmin[g], pmax[g]
        return p_on, bd.interval_forward(self.net.layers, lo_x, hi_x)

    def region_bounds(self, poly, g: int, p_on, box):
        """Bounds of copy g over its active region ``p_on`` and its inactive region from the
        hour's relaxation (LP over the hour polytope; used with context features or too
        many units to enumerate); ``box``: the interval bounds of :meth:`active_region`."""
        layers, context = self.net.layers, self.context
        pmin, pmax = poly.pmin_mw, poly.pmax_mw
        p_off = poly if self.lu else poly.with_status(g, False)  # the others as the hour allows
        if not self.tighten:
            return (box if p_on.feasible() else None), (box if p_off.feasible() else None)
        on = bd.region_bounds(layers, p_on, context, box, trip=g, one=g)
        # Inactive: largest-unit leaves the slot free in [Pmin, Pmax]; every-online-unit pins
        # it to Pmin (slot = P_g + Pmin_g (1 - u_g)).
        s_hi = float(pmax[g]) if self.lu else float(pmin[g])
        off = bd.region_bounds(layers, p_off, context, box, one=g,
                               slot_box=(g, float(pmin[g]), s_hi))
        return on, off


def _hull(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return [(np.minimum(x[0], y[0]), np.maximum(x[1], y[1])) for x, y in zip(a, b)]

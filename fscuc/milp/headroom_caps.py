"""Certified static rows for ``check-lazy`` beyond 12 units (headroom features).

With the headroom features a copy of unit g's trip reads the commitment u, g's output P_g,
every unit's headroom ``Pmax_k u_k - P_k`` and the hour's load, so its secure set is a
region of the whole dispatch and there is no interval to table.  Up to 12 units the
commitment-cost bound enumerates commitments; beyond, nothing lifted check-lazy's bound above
case (a)'s.  Here, per group of hours (:func:`fscuc.milp.cap_certified.hour_groups`) and
unit, rows valid at every secure trip of the group's hours go into the master before its
first solve:

- a cap ``P_g <= cap`` and an envelope ``P_g <= alpha + beta . u`` while g's trip is
  secured (its gate: u_g, or mu_g for largest-unit), each right-hand side the optimum of
  one MILP (:func:`max_secure_headroom`) over every commitment, every dispatch of the other
  units and every load of the group whose total output lies in the group's balance region
  (:class:`fscuc.milp.certify.Region`) and whose trip of g the network calls secure;
- the envelope's ``beta`` is fitted on sampled commitments, the others dispatched at one
  common loading: only its tightness depends on that guess, its ``alpha`` is certified.

Each row only removes insecure schedules, so the master stays a relaxation and its bound
is valid.
"""
from __future__ import annotations

import time

import numpy as np

from fscuc.milp import embed as em
from fscuc.milp.cap_certified import (N_GROUPS, N_SAMPLES, STATIC_LIMIT_S, fit_beta,
                                      hour_groups, sample_commitments)
from fscuc.milp.cap_table import INWARD
from fscuc.milp.commit_costs import MAX_UNITS
from fscuc.milp.certify import Inputs, Region, cached
from fscuc.milp.kinks import secure_span_1d
from fscuc.system.features import FeatureLayout

#: One certification MILP's limit here (an unfinished one gives its dual bound: a looser,
#: valid alpha).  On wecc179-wind's headroom [32] network 15 of 38 envelope MILPs reached
#: 10 s (161 s in all, with the caps' 87 MILPs, none below Pmax).
LIMIT_S = 4.0


def max_secure_headroom(layers, lay: FeatureLayout, g: int, pmin_mw, pmax_mw, need: float,
                        region: Region, load_lo_mw: float, load_hi_mw: float,
                        beta: np.ndarray | None = None, sign: float = 1.0,
                        limit_s: float = STATIC_LIMIT_S) -> float:
    """An upper bound (the optimum to 1e-9) of ``sign * P_g - beta . u`` over every u in
    {0, 1}^G with ``u_g = 1``, every dispatch ``Pmin_k u_k <= P_k <= Pmax_k u_k`` whose
    total lies in ``[region.cover_mw, region.floor_mw]`` and every load in
    ``[load_lo_mw, load_hi_mw]`` at which the network predicts g's trip secure (>= ``need``);
    -inf if none (proven); an unfinished MILP's dual bound after ``limit_s`` (valid)."""
    inp = headroom_inputs(layers, lay, g, pmin_mw, pmax_mw, region, load_lo_mw, load_hi_mw,
                          beta, sign)
    return cached(layers, inp, need, limit_s)


def headroom_inputs(layers, lay: FeatureLayout, g: int, pmin_mw, pmax_mw, region: Region,
                    load_lo_mw: float, load_hi_mw: float, beta=None, sign: float = 1.0
                    ) -> Inputs:
    """:func:`max_secure_headroom`'s columns: the commitment u, every unit's headroom h and
    the load L (P_k = Pmax_k u_k - h_k)."""
    pmin, pmax = np.asarray(pmin_mw, float), np.asarray(pmax_mw, float)
    G = len(pmax)
    beta = np.zeros(G) if beta is None else np.asarray(beta, float)
    w, b = layers[0].weight, layers[0].bias
    hc, lc = lay.headroom_col, lay.load_col
    w_h = w[:, hc:hc + G]
    # columns (u, h, L) with h_k = Pmax_k u_k - P_k the headroom against the bounds' Pmax;
    # the feature's Pmax (the layout's) differs from it by a multiple of u_k
    w_u = w[:, :G] + w_h * (_feature_pmax(lay, pmax) - pmax)[None, :]
    w_hh = w_h.copy()
    w_hh[:, g] -= w[:, G + g]  # the trip slot reads P_g = Pmax_g - h_g
    span = pmax - pmin
    lo = np.r_[np.zeros(G), np.zeros(G), load_lo_mw]
    hi = np.r_[np.ones(G), span, load_hi_mw]
    lo[g] = 1.0
    rows = []
    for k in range(G):  # h_k <= (Pmax_k - Pmin_k) u_k: P_k >= Pmin_k u_k, and 0 when off
        coef = np.zeros(2 * G + 1)
        coef[G + k], coef[k] = 1.0, -span[k]
        rows.append((coef, -np.inf, 0.0))
    total = np.r_[pmax, -np.ones(G), 0.0]  # sum_k P_k
    rows.append((total, region.cover_mw, region.floor_mw))
    cost = np.r_[beta, np.zeros(G), 0.0]
    cost[G + g] = sign  # sign P_g = sign Pmax_g - sign h_g
    return Inputs(lo, hi, np.r_[np.ones(G), np.zeros(G + 1)],
                  np.hstack([w_u, w_hh, w[:, lc][:, None]]), b + w[:, G + g] * pmax[g],
                  rows, cost, offset=sign * float(pmax[g]))


def _feature_pmax(lay: FeatureLayout, pmax: np.ndarray) -> np.ndarray:
    """The Pmax the headroom feature reads (the layout's; the units' own by default)."""
    return np.asarray(lay.pmax_mw, float) if lay.pmax_mw else pmax


def applies(lay: FeatureLayout, n_units: int) -> bool:
    """Whether a check-lazy master gets these rows: headroom features (no wind column)
    beyond the commitment-cost bound's 12 units."""
    return lay.headroom_col is not None and lay.wind_col is None and n_units > MAX_UNITS


class HeadroomCaps:
    """The static rows of the module doc for one check-lazy master."""

    def __init__(self, uc, net, lay: FeatureLayout, polys: list, gates, bound_t, seed: int = 0):
        self.uc, self.net, self.lay, self.polys, self.gates = uc, net, lay, polys, gates
        self.G = uc.system.units.count
        self.pmin = np.asarray(uc.system.units.pmin_mw, float)
        self.pmax = np.asarray(uc.system.units.pmax_mw, float)
        self.need_t = [float(v) + em.FEAS_EPS_HZ for v in bound_t]
        self.groups = hour_groups(polys, self.pmin, self.pmax, N_GROUPS)
        self.rng = np.random.default_rng(seed)
        self.info = {"certify_milps": 0, "certify_s": 0.0,
                     "caps": 0, "envelopes": 0}

    def gate(self, t: int, g: int):
        return self.uc.u[t][g] if self.gates is None else self.gates[t][g]

    def _certify(self, g, need, region, loads, beta=None, limit_s=STATIC_LIMIT_S) -> float:
        tc = time.perf_counter()
        out = max_secure_headroom(self.net.layers, self.lay, g, self.pmin, self.pmax, need,
                                  region, loads[0], loads[1], beta=beta, limit_s=limit_s)
        self.info["certify_milps"] += 1
        self.info["certify_s"] += time.perf_counter() - tc
        return out

    def _caps_at(self, g: int, us: np.ndarray, region: Region, load_mw: float, need: float
                 ) -> np.ndarray:
        """The largest secure P_g at each commitment row with the others at one common
        loading that puts the total output mid-region (a guess, for the fit only)."""
        G, lay, pmin, pmax = self.G, self.lay, self.pmin, self.pmax
        w, b = self.net.layers[0].weight, self.net.layers[0].bias
        others = us.copy()
        others[:, g] = 0.0
        base = others @ pmin
        room = others @ (pmax - pmin)
        mid = 0.5 * (region.cover_mw + region.floor_mw) - 0.5 * (pmin[g] + pmax[g])
        frac = np.clip((mid - base) / np.maximum(room, 1e-9), 0.0, 1.0)
        p = others * (pmin + frac[:, None] * (pmax - pmin))
        x = np.zeros((len(us), w.shape[1]))
        x[:, :G] = us
        x[:, lay.headroom_col:lay.headroom_col + G] = _feature_pmax(lay, pmax) * us - p  # P_g = 0
        x[:, lay.load_col] = load_mw
        ws = w[:, G + g] - w[:, lay.headroom_col + g]  # P_g up: its slot up, its headroom down
        n = len(us)
        _, top, _ = secure_span_1d(self.net.layers, x @ w.T + b, ws, np.full(n, pmin[g]),
                                   np.full(n, pmax[g]), need)
        return top

    def add(self, deadline_s: float) -> dict:
        """Every group's caps and envelopes into the master, within ``deadline_s`` seconds
        (what is past it is left out: only a looser master)."""
        uc, G = self.uc, self.G
        end = time.perf_counter() + deadline_s

        def left() -> float:
            return min(LIMIT_S, end - time.perf_counter())

        for hours, region in self.groups:  # the loosest region (most commitments) first
            need = min(self.need_t[t] for t in hours)
            loads = (min(self.polys[t].load_mw for t in hours),
                     max(self.polys[t].load_mw for t in hours))
            for g in range(G):
                gates = [(t, self.gate(t, g)) for t in sorted(hours)
                         if self.gate(t, g).ub > 0.5]
                if not gates or left() <= 0.2:
                    continue
                top = self._certify(g, need, region, loads, limit_s=left())
                if not np.isfinite(top):  # none secure (the copies' bounds say so too)
                    continue
                off = float(self.pmax[g]) if self.gates is not None else 0.0
                cap = top * (1 + INWARD) + INWARD
                if cap < self.pmax[g] - 1e-6:
                    for t, gate in gates:
                        uc.model.add_constr(uc.p[t][g] <= cap * gate + off * (1 - gate))
                        self.info["caps"] += 1
                if left() <= 0.2:
                    continue
                us = sample_commitments(self.rng, G, g, N_SAMPLES, self.pmin, self.pmax,
                                        region)
                beta = fit_beta(us, self._caps_at(g, us, region, 0.5 * sum(loads), need), g,
                                float(self.pmax[g]))
                alpha = None if beta is None else \
                    self._certify(g, need, region, loads, beta=beta, limit_s=left())
                if alpha is None or not np.isfinite(alpha):
                    continue
                for t, gate in gates:
                    env = em.Envelope(uc.p[t][g], gate, list(uc.u[t]), None, None, 1.0,
                                      off_max=off)
                    env.add(uc.model, alpha + 1e-7 * (1.0 + abs(alpha)), beta)
                    self.info["envelopes"] += 1
        return self.info

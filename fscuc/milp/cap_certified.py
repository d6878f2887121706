"""Branch-and-check's interval table beyond 12 units: nothing enumerated.

:class:`~fscuc.milp.cap_table.CapTable` tables the exact secure interval of every (hour,
unit, commitment) up front and fits its cuts above all of them: 2^G commitments, at most 12
units.  :class:`CertifiedCapTable` keeps its interface (the loop of
:mod:`fscuc.milp.branch_check` runs unchanged) and computes instead

- an interval exactly (the same kink arithmetic) at each commitment a round visits, when
  it first asks;
- static rows (a cap, a floor, an envelope ``P_g <= alpha + beta . u`` per unit and group
  of hours) whose ``beta`` is fitted on sampled commitments and whose ``alpha`` is the
  optimum of a small MILP (:func:`fscuc.milp.certify.max_secure`) over every commitment —
  for an envelope, every commitment and output inside the region its hours' balance
  implies (:class:`fscuc.milp.certify.Region`: what the others can produce must cover the
  load less wind and shed), so it is valid at every feasible schedule of those hours (the
  shed's cap, as everywhere, only removes schedules worse than the start's);
- round cuts: the same, fitted at the master's commitment u* and its one-unit neighbours,
  certified over the region of the hour's group and added to every hour of the group,
  plus, where that linear cut is not exact at u*, a row that binds at u* only (relaxed by
  the Hamming distance to u*, as the gap cuts are).  A commitment whose cuts are in can
  only come back with its output inside its interval, so the loop cannot cycle.

Each master is still a relaxation of the embedded model: its bound is a valid lower bound.
"""
from __future__ import annotations

import time

import mip
import numpy as np

from fscuc.milp import embed as em
from fscuc.milp import lp
from fscuc.milp.backoff import hour_bounds
from fscuc.milp.cap_table import INWARD, CapTable, fit_at
from fscuc.milp.certify import Region, max_secure
from fscuc.milp.kinks import largest_range, secure_intervals_1d, secure_span_1d, trip_range
from fscuc.milp.uc import UCModel
from fscuc.types import TrainedModel

#: Sampled commitments per unit for the static envelope's fit (its alpha is certified, so
#: the sample only decides how tight it is).
N_SAMPLES = 2000
#: A linear round cut more than this (MW) above the exact cap at u* gets the u*-only row.
EXACT_TOL_MW = 1e-3
#: Time limits of one certification MILP (static rows, round cuts): one stopped early
#: returns its dual bound, a valid but looser alpha.
STATIC_LIMIT_S = 10.0
ROUND_LIMIT_S = 0.5
#: The hours, sorted by the output their commitment must cover, in this many groups: each
#: group's envelopes are fitted and certified over its own region
#: (:class:`fscuc.milp.certify.Region`).  wecc179-wind every-online-unit [32], CBC 300 s:
#: first master's bound 15.633 M with one group (the whole cube), 15.682 M with 3, and
#: 15.663 M / 15.679 M with 2 / 6 (6: 122 s of certification, its master unfinished);
#: slopes fitted on the whole cube with a region's alpha: 15.643 M (docs/milp.md).
N_GROUPS = 3


class CertifiedCapTable(CapTable):
    """:class:`CapTable` without enumeration (see the module doc)."""

    def __init__(self, uc: UCModel, net: TrainedModel, polys: list, mu: dict | None = None,
                 bound_t: np.ndarray | None = None, seed: int = 0):
        self.uc, self.net, self.polys, self.mu = uc, net, polys, mu
        self.G = G = uc.system.units.count
        self.largest = mu is not None
        self.mu_none: dict = {}
        if bound_t is None:
            bound_t = hour_bounds(net, uc.settings, uc.system, uc.day)
        self.need_t = [float(b) + em.FEAS_EPS_HZ for b in bound_t]
        self.rows: dict[tuple, np.ndarray] = {}
        self.hour_rows: dict[int, np.ndarray] = {}  # none: the hull cuts need every commitment
        self.index: dict[tuple, dict[bytes, int]] = {}
        self.a: dict[tuple, np.ndarray] = {}
        self.b: dict[tuple, np.ndarray] = {}
        self.lo: dict[tuple, np.ndarray] = {}
        self.hi: dict[tuple, np.ndarray] = {}
        self.gaps: dict[tuple, dict[int, list[tuple[float, float]]]] = {}
        self.holes = 0
        self.cuts = 0
        self.hole_cuts: list[tuple] = []
        self.rng = np.random.default_rng(seed)
        self.info = {"certify_milps": 0, "certify_s": 0.0, "local_rows": 0}
        self.deadline = None  # the solve's: round cuts skip certification near its end
        self._shared: dict[tuple, tuple | None] = {}  # (g, bound, group, u*) -> linear cut
        self.pmin = np.asarray(uc.system.units.pmin_mw, float)
        self.pmax = np.asarray(uc.system.units.pmax_mw, float)
        self.groups = hour_groups(polys, self.pmin, self.pmax, N_GROUPS)
        self.group_of = {t: i for i, (hours, _) in enumerate(self.groups) for t in hours}

    # -- exact intervals, on demand ---------------------------------------------------------
    def lookup(self, t: int, g: int, u_t: np.ndarray) -> int | None:
        u = np.rint(np.asarray(u_t, float))
        if u[g] < 0.5:
            return None
        key, code = (t, g), u.astype(np.int8).tobytes()
        idx = self.index.setdefault(key, {})
        if code not in idx:
            self._tabulate_at(t, g, u)
        return idx[code]

    def _tabulate_at(self, t: int, g: int, u: np.ndarray) -> None:
        net, G, poly = self.net, self.G, self.polys[t]
        w1, b1 = net.layers[0].weight, net.layers[0].bias
        on = u[None, :]
        rng = largest_range(poly, on, g, em.TIE_BELOW) if self.largest else \
            trip_range(poly, on, g)
        lo, hi = np.asarray(rng[0], float), np.asarray(rng[1], float)
        z0 = on @ w1[:, :G].T + b1
        need = self.need_t[t]
        a, b, one = secure_span_1d(net.layers, z0, w1[:, G + g], lo, hi, need)
        key = (t, g)
        i = len(self.index[key])
        self.index[key][u.astype(np.int8).tobytes()] = i
        self.rows[key] = on if key not in self.rows else np.vstack([self.rows[key], on])
        for store, val in ((self.a, a), (self.b, b), (self.lo, lo), (self.hi, hi)):
            store[key] = val if key not in store else np.concatenate([store[key], val])
        if not one[0] and np.isfinite(b[0]):
            self.holes += 1
            iv = secure_intervals_1d(net.layers, z0, w1[:, G + g], lo, hi, need)[0]
            self.gaps.setdefault(key, {})[i] = [(iv[q][1], iv[q + 1][0])
                                                for q in range(len(iv) - 1)]

    # -- certified rows -----------------------------------------------------------------
    def _certify(self, g: int, need: float, beta=None, sign: float = 1.0,
                 limit_s: float = STATIC_LIMIT_S, region: Region | None = None) -> float:
        tc = time.perf_counter()
        out = max_secure(self.net.layers, g, self.G, need, float(self.pmin[g]),
                         float(self.pmax[g]), beta=beta, sign=sign, limit_s=limit_s,
                         region=region)
        self.info["certify_milps"] += 1
        self.info["certify_s"] += time.perf_counter() - tc
        return out

    def _caps_at(self, g: int, us: np.ndarray, need: float) -> np.ndarray:
        """The exact cap of g's output at each commitment row of ``us`` over [Pmin, Pmax]
        (-inf where no output is secure)."""
        w1, b1 = self.net.layers[0].weight, self.net.layers[0].bias
        n = len(us)
        _, b, _ = secure_span_1d(self.net.layers, us @ w1[:, :self.G].T + b1, w1[:, self.G + g],
                                 np.full(n, self.pmin[g]), np.full(n, self.pmax[g]), need)
        return b

    def _fitted_beta(self, g: int, need: float, region: Region | None = None
                     ) -> np.ndarray | None:
        """An envelope's slopes, fitted above the exact caps of sampled commitments."""
        us = sample_commitments(self.rng, self.G, g, N_SAMPLES, self.pmin, self.pmax, region)
        return fit_beta(us, self._caps_at(g, us, need), g, float(self.pmax[g]))

    def add_static_rows(self, emb: em.Embedding) -> dict:  # noqa: ARG002 (the interface's)
        """Per unit: no secure point at all fixes its gates off; else a cap and a floor,
        certified over every commitment at the lowest of the hours' bounds (a back-off
        gives each hour its own: one set holds in every hour); then, per group of hours
        (:func:`hour_groups`), a fitted envelope certified over the group's region at the
        group's lowest bound.  All within the ``certify`` share of the limit (what is past
        it is left out: only a looser master); the rounds' cuts use each hour's bound."""
        uc, m, G = self.uc, self.uc.model, self.G
        out = {"units_fixed_off": 0, "caps": 0, "floors": 0, "envelopes": 0,
               "envelopes_skipped": 0}
        end = None if self.deadline is None else \
            time.perf_counter() + self.deadline.share_s("certify")

        def left() -> float:
            return STATIC_LIMIT_S if end is None else min(STATIC_LIMIT_S,
                                                          end - time.perf_counter())

        need = min(self.need_t)
        todo = []
        for g in range(G):
            gates = [(t, self.gate(t, g)) for t in range(uc.hours) if self.gate(t, g).ub > 0.5]
            if not gates or left() <= 0.2:
                continue
            top = self._certify(g, need, limit_s=left())
            if top == -np.inf:  # proven: no commitment makes g's trip secure
                for _, gate in gates:
                    gate.ub = 0.0
                out["units_fixed_off"] += len(gates)
                continue
            off = self._off_max(g)
            cap = top * (1 + INWARD) + INWARD
            # a floor is rare (an output too small to trip securely): its MILP gets the
            # round cuts' limit (stopped early, its dual bound is still a valid floor)
            floor = -self._certify(g, need, sign=-1.0, limit_s=min(left(), ROUND_LIMIT_S)) \
                * (1 - INWARD) - INWARD
            for t, gate in gates:
                if cap < self.pmax[g] - 1e-6:
                    m.add_constr(uc.p[t][g] <= cap * gate + off * (1 - gate), name=f"cap_{t}_{g}")
                    out["caps"] += 1
                if floor > self.pmin[g] + 1e-6:
                    m.add_constr(uc.p[t][g] >= floor * gate, name=f"floor_{t}_{g}")
                    out["floors"] += 1
            todo.append((g, gates))
        for hours, region in self.groups:  # the loosest region (most commitments) first
            need = min(self.need_t[t] for t in hours)
            for g, gates in todo:
                beta = self._fitted_beta(g, need, region) if left() > 0.2 else None
                alpha = None if beta is None else \
                    self._certify(g, need, beta, limit_s=left(), region=region)
                if alpha is None or not np.isfinite(alpha):
                    out["envelopes_skipped"] += left() <= 0.2
                    continue
                for t, _ in gates:
                    if t in hours:
                        self._envelope(t, g, alpha, beta)
                        out["envelopes"] += 1
        return out

    def _envelope(self, t: int, g: int, alpha: float, beta: np.ndarray,
                  lhs=None, off_max: float | None = None) -> None:
        uc = self.uc
        env = em.Envelope(uc.p[t][g] if lhs is None else lhs, self.gate(t, g), list(uc.u[t]),
                          None, None, 1.0,
                          off_max=self._off_max(g) if off_max is None else off_max)
        env.add(uc.model, alpha + 1e-7 * (1.0 + abs(alpha)), beta)

    # -- round cuts -------------------------------------------------------------------------
    def add_cut(self, t: int, g: int, u_t: np.ndarray, kind: str) -> bool:
        """A cut exact at commitment ``u_t`` and valid at every other one (module doc)."""
        if kind.startswith("gap"):
            return self._gap_cut(t, g, u_t, int(kind[3:]))
        ustar = np.rint(np.asarray(u_t, float))
        i = self.lookup(t, g, ustar)
        if kind == "never":  # no secure output at u*: the gate is off there
            self.uc.model.add_constr(self.gate(t, g) <= self._distance(t, g, ustar))
        elif kind == "below":
            a = float(self.a_dn((t, g))[i])
            self.uc.model.add_constr(self.uc.p[t][g] >=
                                     a * (self.gate(t, g) - self._distance(t, g, ustar)))
        else:
            self._above_cut(t, g, ustar, float(self.b_up((t, g))[i]))
        self.cuts += 1
        return True

    def _above_cut(self, t: int, g: int, ustar: np.ndarray, target: float) -> None:
        """``P_g <= alpha + beta . u`` fitted at u* and its one-unit neighbours, alpha
        certified; plus the u*-only row where that misses the exact cap there.  The linear
        cut is certified over the region of t's group (the box is [Pmin, Pmax]), so it goes
        into every hour of the group with the same bound: a commitment a master visits in
        one hour is cut in all of them."""
        need, grp = self.need_t[t], self.group_of[t]
        key = (g, need, grp, ustar.astype(np.int8).tobytes())
        if key not in self._shared:
            self._shared[key] = self._linear_cut(g, need, ustar, target, self.groups[grp][1])
            if self._shared[key] is not None:
                alpha, beta = self._shared[key]
                for h in self.groups[grp][0]:
                    if self.need_t[h] == need and self.gate(h, g).ub > 0.5:
                        self._envelope(h, g, alpha, beta)
        cut = self._shared[key]
        if cut is None or cut[0] + float(cut[1] @ ustar) > target + EXACT_TOL_MW:
            # binds at u* only: P_g <= b* + (off - b*)(d(u, u*) + 1 - gate)
            off = float(self.pmax[g])
            d = self._distance(t, g, ustar)
            self.uc.model.add_constr(self.uc.p[t][g] <= target + (off - target) *
                                     (d + 1 - self.gate(t, g)))
            self.info["local_rows"] += 1

    def _linear_cut(self, g: int, need: float, ustar: np.ndarray, target: float,
                    region: Region):
        """(alpha, beta) fitted at u* (value ``target``) above its one-unit neighbours'
        exact caps, alpha certified over every commitment of ``region``; None near the
        deadline or where no fit exists."""
        G = self.G
        if self.deadline is not None and self.deadline.left() < 10 * ROUND_LIMIT_S:
            return None
        others = [k for k in range(G) if k != g]
        us = np.repeat(ustar[None, :], len(others), axis=0)
        us[np.arange(len(others)), others] = 1.0 - us[np.arange(len(others)), others]
        vals = self._caps_at(g, us, need) * (1 + INWARD) + INWARD
        fin = np.isfinite(vals)
        if fin.sum() < 2:
            return None
        fit = fit_at(us[fin][:, others], vals[fin], ustar[others], target)
        if fit is None:
            return None
        beta = np.zeros(G)
        beta[others] = fit[1]
        alpha = self._certify(g, need, beta, limit_s=ROUND_LIMIT_S, region=region)
        return (alpha, beta) if np.isfinite(alpha) else None

    def _distance(self, t: int, g: int, ustar: np.ndarray) -> mip.LinExpr:
        """The Hamming distance of hour t's commitment (g excluded) to u*."""
        u = self.uc.u[t]
        return mip.xsum((1 - u[k]) if ustar[k] > 0.5 else u[k] for k in range(self.G) if k != g)


def sample_commitments(rng, n_units: int, g: int, n: int, pmin_mw, pmax_mw,
                       region: Region | None = None) -> np.ndarray:
    """Commitments to fit on (g online): each unit online with one probability per row,
    drawn uniformly (every count of online units about equally often), kept if inside
    ``region`` (at the largest output of g); fitting near the start's case (a)
    commitments was no better on the 29-unit case (docs/milp.md)."""
    pmin, pmax = np.asarray(pmin_mw, float), np.asarray(pmax_mw, float)
    out, tries = [], 0
    while sum(len(o) for o in out) < n and tries < 50:
        us = (rng.random((n, n_units)) < rng.random((n, 1))).astype(float)
        us[:, g] = 1.0
        if region is not None:
            # at g's largest output (cover) and smallest (floor): a superset
            us = us[(us @ pmax >= region.cover_mw) & (us @ pmin <= region.floor_mw)]
        out.append(us)
        tries += 1
    return np.vstack(out)[:n]


def fit_beta(us: np.ndarray, caps: np.ndarray, g: int, pmax_g: float) -> np.ndarray | None:
    """An envelope's slopes: the linear function of the commitment above ``caps`` (the
    largest secure P_g at each row of ``us``, -inf where none) with the least mean slack
    (a certification then sets its alpha); None with too few secure rows or none capped."""
    G = us.shape[1]
    fin = np.isfinite(caps)
    if fin.sum() < G + 1 or (caps[fin] >= pmax_g - 1e-6).all():
        return None
    others = [k for k in range(G) if k != g]  # u_g = 1 at every secure point
    us, b = us[fin][:, others], caps[fin]
    c = np.r_[1.0, us.mean(axis=0)]
    a_ub = -np.hstack([np.ones((len(us), 1)), us])
    span = 4.0 * float(pmax_g)
    res = lp.linprog(c, a_ub, -b, lb=np.r_[-span * G, np.full(G - 1, -span)],
                     ub=np.r_[span * G, np.full(G - 1, span)])
    if res.status != 0:
        return None
    beta = np.zeros(G)
    beta[others] = res.x[1:]
    return beta


def hour_groups(polys: list, pmin_mw: np.ndarray, pmax_mw: np.ndarray, n_groups: int
                ) -> list[tuple[set[int], Region]]:
    """The hours sorted by the output their commitment must cover, split into ``n_groups``
    groups, each with the region that holds in all of its hours (the group's smallest
    cover, largest floor)."""
    own = [(p.load_mw - p.wind_hi_mw - p.shed_max_mw, p.load_mw - p.wind_lo_mw) for p in polys]
    order = np.argsort([c for c, _ in own], kind="stable")
    out = []
    for part in np.array_split(order, max(1, min(n_groups, len(polys)))):
        if len(part):
            out.append(({int(t) for t in part},
                        Region(tuple(map(float, pmin_mw)), tuple(map(float, pmax_mw)),
                               float(min(own[t][0] for t in part)),
                               float(max(own[t][1] for t in part)))))
    return out

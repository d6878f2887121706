"""The exact secure intervals of branch-and-check (eq. 2 features, at most 12 units).

For one integer commitment u the copy of unit g in hour t is piecewise linear in P_g, so
"tripping g is predicted secure" is exactly ``a(u) <= P_g <= b(u)`` where the secure set is
one interval (:func:`fscuc.milp.kinks.secure_span_1d`), and that interval minus insecure
gaps otherwise (:func:`fscuc.milp.kinks.secure_intervals_1d`).  :class:`CapTable` holds them
for every (hour, unit, commitment) the hour allows, adds the master's static rows (caps,
floors, envelope cuts fitted above every commitment's ``b``) and the round cuts, exact at
the master's commitment and valid at every other one.
"""
from __future__ import annotations

import mip
import numpy as np

from fscuc.milp import embed as em
from fscuc.milp import lp
from fscuc.milp.backoff import hour_bounds
from fscuc.milp.envelopes import finish_envelope
from fscuc.milp.kinks import (commitments, largest_range, secure_intervals_1d,
                              secure_span_1d, trip_range)
from fscuc.milp.uc import UCModel
from fscuc.system.features import largest_unit
from fscuc.types import TrainedModel

#: An output beyond its secure interval by less than this (MW) is the solver's tolerance;
#: the polish step puts it inside.
TOL_MW = 1e-4
#: a, b are moved inward by this relative amount for the polish LP (never leaves the set).
INWARD = 1e-6

class CapTable:
    """Per (hour, unit): every commitment the hour allows with the unit online and the exact
    secure interval of the unit's output for each; plus the cuts added so far."""

    def __init__(self, uc: UCModel, net: TrainedModel, polys: list, mu: dict | None = None,
                 bound_t: np.ndarray | None = None):
        """``mu``: t -> the selection binaries of the largest-unit criterion (None:
        every-online-unit, gated by the commitment); ``bound_t``: each hour's bound
        (default: from ``uc.settings.backoff_hz``)."""
        self.uc, self.net, self.polys, self.mu = uc, net, polys, mu
        G = uc.system.units.count
        self.G = G
        self.largest = mu is not None
        self.mu_none: dict = {}  # t -> the "nobody online" variable (largest-unit)
        if bound_t is None:
            bound_t = hour_bounds(net, uc.settings, uc.system, uc.day)
        need_t = [float(b) + em.FEAS_EPS_HZ for b in bound_t]
        self.rows: dict[tuple, np.ndarray] = {}
        self.hour_rows: dict[int, np.ndarray] = {}  # t -> every commitment the hour allows
        self.index: dict[tuple, dict[bytes, int]] = {}
        self.a: dict[tuple, np.ndarray] = {}
        self.b: dict[tuple, np.ndarray] = {}
        self.lo: dict[tuple, np.ndarray] = {}  # the output range the hour admits
        self.hi: dict[tuple, np.ndarray] = {}
        self.holes = 0
        # (t, g) -> commitment row -> [(end of a secure interval, start of the next)]: the
        # insecure gaps inside [a, b] where a secure set is not one interval
        self.gaps: dict[tuple, dict[int, list[tuple[float, float]]]] = {}
        per_g: dict[int, list] = {g: [] for g in range(G)}
        for t, poly in enumerate(polys):
            rows = commitments(poly)
            self.hour_rows[t] = rows
            for g in range(G):
                on = rows[rows[:, g] > 0]
                if self.largest:  # g's output while it is the largest (others <= P_g + tie)
                    lo, hi = largest_range(poly, on, g, em.TIE_BELOW)
                else:
                    lo, hi = trip_range(poly, on, g)
                per_g[g].append((t, on, lo, hi))
        for g in range(G):  # one batched evaluation per unit (the slot weights are g's)
            parts = [p for p in per_g[g] if len(p[1])]
            # and per bound: one batch without back-off, one per distinct bound with it
            for need in dict.fromkeys(need_t[p[0]] for p in parts):
                self._tabulate(g, [p for p in parts if need_t[p[0]] == need], need)
        self.cuts = 0
        self.hole_cuts: list[tuple] = []  # (z, t, g, gap middle): the disjunctions added

    def _tabulate(self, g: int, parts: list, need: float) -> None:
        """The secure intervals of unit g's output at every commitment of ``parts`` ((t, the
        commitments with g online, the output range each admits)), all of bound ``need``."""
        net, G = self.net, self.G
        w1, b1 = net.layers[0].weight, net.layers[0].bias
        on_all = np.concatenate([p[1] for p in parts])
        z0 = on_all @ w1[:, :G].T + b1
        lo = np.concatenate([p[2] for p in parts])
        hi = np.concatenate([p[3] for p in parts])
        a, b, one = secure_span_1d(net.layers, z0, w1[:, G + g], lo, hi, need)
        holed = np.nonzero(~one & np.isfinite(b))[0]
        self.holes += len(holed)
        spans = secure_intervals_1d(net.layers, z0[holed], w1[:, G + g], lo[holed],
                                    hi[holed], need) if len(holed) else []
        k = 0
        for t, on, lo_t, hi_t in parts:
            n = len(on)
            key = (t, g)
            self.rows[key] = on
            self.lo[key], self.hi[key] = lo_t, hi_t
            self.a[key], self.b[key] = a[k:k + n], b[k:k + n]
            self.index[key] = {r.astype(np.int8).tobytes(): i for i, r in enumerate(on)}
            for j in np.nonzero((holed >= k) & (holed < k + n))[0]:
                iv = spans[j]  # the insecure gaps between consecutive secure intervals
                self.gaps.setdefault(key, {})[int(holed[j] - k)] = [
                    (iv[q][1], iv[q + 1][0]) for q in range(len(iv) - 1)]
            k += n

    def gate(self, t: int, g: int):
        """The binary that makes (t, g) binding: u_g (every-online-unit) or mu_g."""
        return self.mu[t][g] if self.largest else self.uc.u[t][g]

    def _off_max(self, g: int) -> float:
        """P_g's largest value while the gate is off (0, or Pmax_g: online, not largest)."""
        return float(self.uc.system.units.pmax_mw[g]) if self.largest else 0.0

    def selection(self, sched: dict, mu_values: dict | None = None) -> dict:
        """t -> the units whose trip must be secure: every online one, or the largest
        (``mu_values`` t -> g or None from the master; default the tie rule of eq. 3)."""
        u = sched["commitment"]
        if not self.largest:
            return {t: [g for g in range(self.G) if u[t, g] > 0.5] for t in range(len(u))}
        if mu_values is None:
            lu = largest_unit(u, sched["dispatch_mw"])
            mu_values = {t: (int(lu[t]) if u[t].any() else None) for t in range(len(u))}
        return {t: ([] if h is None else [h]) for t, h in mu_values.items()}

    def mu_values(self) -> dict:
        """The master solution's largest unit per hour (None: nobody online)."""
        out = {}
        for t, mu in self.mu.items():
            x = [v.x for v in mu]
            out[t] = int(np.argmax(x)) if max(x) > 0.5 else None
        return out

    def lookup(self, t: int, g: int, u_t: np.ndarray) -> int | None:
        idx = self.index.get((t, g))
        if idx is None:
            return None
        return idx.get(np.rint(u_t).astype(np.int8).tobytes())

    # -- master rows ----------------------------------------------------------------------
    def add_static_rows(self, emb: em.Embedding) -> dict:
        """Fix units that are never secure online, add caps and envelope cuts; returns the
        counts (stored in the solve's info)."""
        uc, m, G = self.uc, self.uc.model, self.G
        pmin = np.asarray(uc.system.units.pmin_mw, float)
        pmax = np.asarray(uc.system.units.pmax_mw, float)
        fixed = caps = floors = envs = 0
        for t in range(uc.hours):
            for g in range(G):
                gate = self.gate(t, g)
                key = (t, g)
                if gate.ub < 0.5 or key not in self.rows:
                    continue
                b, a = self.b[key], self.a[key]
                fin = np.isfinite(b)
                if not fin.any():
                    gate.ub = 0.0  # no commitment makes g's trip secure: g stays off
                    # (largest-unit: g is never the largest)
                    fixed += 1
                    continue
                cap = float(b[fin].max()) * (1 + INWARD) + INWARD
                if cap < pmax[g] - 1e-6:
                    off = self._off_max(g)
                    m.add_constr(uc.p[t][g] <= cap * gate + off * (1 - gate),
                                 name=f"cap_{t}_{g}")
                    caps += 1
                floor = float(a[fin].min()) * (1 - INWARD) - INWARD
                if floor > pmin[g] + 1e-6:
                    m.add_constr(uc.p[t][g] >= floor * gate, name=f"floor_{t}_{g}")
                    floors += 1
                if np.all(b[fin] >= self.hi[key][fin] - 1e-6) and fin.all():
                    continue  # secure wherever the hour admits: no envelope needed
                others = [k for k in range(G) if k != g]
                env = finish_envelope(self.rows[key][:, others], self.b_up(key), others,
                                          G, g, self.polys[t])
                if env is not None:
                    emb.envelopes.append(em.Envelope(uc.p[t][g], gate, list(uc.u[t]),
                                                     *env[2], off_max=self._off_max(g)))
                    emb.envelopes[-1].add(m, env[0], env[1])
                    envs += 1
        return {"units_fixed_off": fixed, "caps": caps, "floors": floors, "envelopes": envs}

    def a_dn(self, key):
        a = self.a[key]
        return np.where(np.isfinite(a), a * (1 - INWARD) - INWARD, a)

    def b_up(self, key):
        b = self.b[key]
        return np.where(np.isfinite(b), b * (1 + INWARD) + INWARD, b)

    # -- round: violations, cuts and the secure repair -------------------------------------
    def violations(self, sched: dict, sel: dict) -> list[tuple[int, int, str]]:
        """(t, g, "above" | "below" | "never") for every selected output outside its
        interval (``sel`` from :meth:`selection`)."""
        u, p = sched["commitment"], sched["dispatch_mw"]
        out = []
        for t, units in sel.items():
            for g in units:
                i = self.lookup(t, g, u[t])
                if i is None or not np.isfinite(self.b[(t, g)][i]):
                    out.append((t, g, "never"))
                elif p[t, g] > self.b_up((t, g))[i] + TOL_MW:
                    out.append((t, g, "above"))
                elif p[t, g] < self.a_dn((t, g))[i] - TOL_MW:
                    out.append((t, g, "below"))
                else:
                    k = self._in_gap(t, g, i, p[t, g])
                    if k is not None:
                        out.append((t, g, f"gap{k}"))
        return out

    def _in_gap(self, t: int, g: int, i: int, p: float) -> int | None:
        """Which insecure gap of commitment row ``i`` holds output ``p`` (None: none)."""
        for k, (h1, h2) in enumerate(self.gaps.get((t, g), {}).get(i, ())):
            if h1 * (1 + INWARD) + INWARD + TOL_MW < p < h2 * (1 - INWARD) - INWARD - TOL_MW:
                return k
        return None

    def add_cut(self, t: int, g: int, u_t: np.ndarray, kind: str) -> bool:
        """A cut exact at commitment ``u_t`` and valid at every other one (see module doc)."""
        if kind.startswith("gap"):
            return self._gap_cut(t, g, u_t, int(kind[3:]))
        uc, G = self.uc, self.G
        key = (t, g)
        others = [k for k in range(G) if k != g]
        rows, b, a = self.rows[key], self.b[key], self.a[key]
        fin = np.isfinite(b)
        us = rows[fin][:, others]
        ustar = np.rint(u_t)[others]
        i = self.lookup(t, g, u_t)
        pmin_g = float(uc.system.units.pmin_mw[g])
        if kind == "below":  # -P_g <= -a(u): the same fit on the negated floor
            vals = -(a[fin] * (1 - INWARD) - INWARD)
            target = -(a[i] * (1 - INWARD) - INWARD)
            lhs = -1.0 * uc.p[t][g]
        else:
            vals = b[fin] * (1 + INWARD) + INWARD
            # "never": no secure output at u*: the cut forces u_g = 0 there (P_g >= Pmin_g)
            target = vals[fin[:i].sum()] if kind == "above" else pmin_g - 1.0
            lhs = uc.p[t][g]
        fit = fit_at(us, vals, ustar, target)
        if fit is None:
            return False
        alpha, coef = fit
        beta = np.zeros(G)
        beta[others] = coef
        env = em.Envelope(lhs, self.gate(t, g), list(uc.u[t]), None, None, 1.0,
                          off_max=self._off_max(g) if kind != "below" else 0.0)
        env.add(uc.model, alpha, beta)
        self.cuts += 1
        return True

    def _gap_cut(self, t: int, g: int, u_t: np.ndarray, k: int) -> bool:
        """Exclude gap ``k`` of (t, g) at commitment ``u*`` only: a binary z picks the side,
        and both rows relax by the Hamming distance d(u, u*) (and the gate), so they bind
        only at u* (a disjunction no single linear cut can express):
        ``P <= h1 + (Pmax - h1)(z + d + 1 - gate)``, ``P >= h2 (z - d - (1 - gate))``."""
        uc, m = self.uc, self.uc.model
        i = self.lookup(t, g, u_t)
        h1, h2 = self.gaps[(t, g)][i][k]
        h1 = h1 * (1 + INWARD) + INWARD  # widened, as a and b: the master stays a relaxation
        h2 = h2 * (1 - INWARD) - INWARD
        ustar = np.rint(u_t)
        d = mip.xsum((1 - uc.u[t][j]) if ustar[j] > 0.5 else uc.u[t][j]
                     for j in range(self.G) if j != g)
        off = 1 - self.gate(t, g)
        pmax = float(uc.system.units.pmax_mw[g])
        z = m.add_var(f"gap_{t}_{g}_{len(self.hole_cuts)}", var_type=mip.BINARY)
        p = uc.p[t][g]
        m.add_constr(p <= h1 + (pmax - h1) * (z + d + off))
        m.add_constr(p >= h2 * (z - d - off))
        self.hole_cuts.append((z, t, g, 0.5 * (h1 + h2)))
        self.cuts += 1
        return True

    def gap_start(self, sched: dict) -> list:
        """MIP start values of the gap binaries: the side the schedule's output is on."""
        p = sched["dispatch_mw"]
        return [(z, 1.0 if p[t, g] > mid else 0.0) for z, t, g, mid in self.hole_cuts]

    def _interval(self, t: int, g: int, i: int, p: float, a: float, b: float):
        """The secure interval of a set with gaps that holds ``p``, or the nearest one."""
        ends = [a] + [x for h in self.gaps[(t, g)][i] for x in h] + [b]
        spans = [(ends[q], ends[q + 1]) for q in range(0, len(ends), 2)]
        return min(spans, key=lambda ab: max(ab[0] - p, p - ab[1], 0.0))

    def secure_bounds(self, sched: dict, sel: dict) -> dict | None:
        """Per selected (t, g) the output bounds inside the secure interval (moved inward),
        or None if one has no secure output at its commitment."""
        u = sched["commitment"]
        out = {}
        for t, units in sel.items():
            for g in units:
                i = self.lookup(t, g, u[t])
                if i is None or not np.isfinite(self.b[(t, g)][i]):
                    return None
                a, b = float(self.a[(t, g)][i]), float(self.b[(t, g)][i])
                if i in self.gaps.get((t, g), {}):  # one interval: the output's (or nearest)
                    a, b = self._interval(t, g, i, float(sched["dispatch_mw"][t, g]), a, b)
                # An end of the range the hour admits needs no bound (and moving it inward
                # could clash with a ramp or Pmin/Pmax row).
                at_lo = a <= float(self.lo[(t, g)][i]) + 1e-9
                at_hi = b >= float(self.hi[(t, g)][i]) - 1e-9
                lo = -np.inf if at_lo else a + INWARD * (1 + abs(a))
                hi = np.inf if at_hi else b - INWARD * (1 + abs(b))
                if lo > hi:  # a one-point interval: the exact point
                    lo = hi = b
                out[(t, g)] = (lo, hi)
        return out


def fit_at(us: np.ndarray, vals: np.ndarray, ustar: np.ndarray, target: float):
    """``alpha + beta . u >= vals`` on every row of ``us`` with equality at ``ustar``: the
    linear function closest to ``vals`` near ``ustar`` (slack weighted by 2^-hamming)."""
    d = us - ustar[None, :]
    w = 0.5 ** np.abs(d).sum(axis=1)
    # alpha = target - beta . ustar.  Small |beta| first: a coefficient c lets a solver's
    # integrality tolerance (1e-6 on u) leak c * 1e-6 MW past the cut.
    span = float(np.abs(vals).max(initial=1.0))
    for lim in (4.0 * span, 1e5):
        res = lp.linprog(w @ d, -d, -(vals - target), lb=-lim, ub=lim)
        if res.status == 0:
            break
    if res.status != 0:
        return None
    beta = res.x
    slack = target + d @ beta - vals
    alpha = target - float(beta @ ustar) - min(0.0, float(slack.min()))
    return alpha + 1e-7 * (1.0 + abs(alpha)), beta

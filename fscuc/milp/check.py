"""Branch-and-check (``[uc] formulation = "check"``, the default), for both criteria.

With the eq. (2) features (no context), the copy of unit g in hour t reads only the hour's
commitment u and g's own output P_g.  For one integer commitment the network is piecewise
linear in P_g, so the constraint "tripping g is predicted secure" is exactly
``a(u) <= P_g <= b(u)`` when the secure set of each commitment is one interval (checked, see
:func:`bounds.secure_span_1d`; ``a``, ``b`` exact from the kink points), and that interval
minus insecure gaps otherwise (:func:`bounds.secure_intervals_1d`).  No network is
embedded.  The master problem is the UC with valid cuts only — ``P_g <= cap u_g``, the
envelope ``P_g <= alpha + beta . u`` fitted above every commitment's ``b`` — so each master
is a relaxation of the embedded model and its bound is a valid lower bound.  Each round:

1. solve the master (MIP start: the best secure schedule so far);
2. for every online (t, g) (largest-unit: the largest unit) whose output leaves ``[a(u*), b(u*)]`` add a cut that is exact at
   the master's commitment ``u*`` and valid at every other commitment (a small LP); an
   output inside a gap gets a disjunction on one new binary that binds at ``u*`` only;
3. fix the commitment and re-solve the dispatch LP with every online output inside its
   secure interval: if that is feasible the schedule is secure by the forward pass — an
   incumbent.  Largest-unit, when that fails or costs more than the master: keep the
   commitment and let a small MILP choose each hour's largest unit again
   (:func:`largest_repair`; the master leaves ``REPAIR_SHARE`` of the limit for it).

It stops when the best incumbent is within ``mip_gap`` of the best master bound (a proof of
optimality for the embedded model, up to the 1e-6 relative rounding of ``a``, ``b``) or at the
time limit.  Finitely many commitments (and gaps) exist, so the cuts cannot cycle: a
commitment whose cut is in the master can only come back with its output inside the interval.
"""
from __future__ import annotations

import time
from typing import Any

import mip
import numpy as np

from fscuc.milp import bounds as bd
from fscuc.milp import embed as em
from fscuc.milp import hull
from fscuc.milp.master import proven, take_round
from fscuc.milp.uc import UCModel
from fscuc.types import TrainedModel

#: An output beyond its secure interval by less than this (MW) is the solver's tolerance;
#: the polish step puts it inside.
TOL_MW = 1e-4
#: a, b are moved inward by this relative amount for the polish LP (never leaves the set).
INWARD = 1e-6


def applicable(net: TrainedModel, n_units: int) -> str | None:
    """Why branch-and-check cannot be used for ``net`` (None: it can)."""
    if net.feature_set == "paper+context":
        return "the predictor reads load and wind (context features): copies are not 1-D"
    if net.feature_set == "headroom":
        return "the predictor reads every unit's headroom: copies are not 1-D"
    if n_units > 12:
        return f"{n_units} units: too many commitments to enumerate (at most 12)"
    return None


class CapTable:
    """Per (hour, unit): every commitment the hour allows with the unit online and the exact
    secure interval of the unit's output for each; plus the cuts added so far."""

    def __init__(self, uc: UCModel, net: TrainedModel, polys: list, mu: dict | None = None):
        """``mu``: t -> the selection binaries of the largest-unit criterion (None:
        every-online-unit, gated by the commitment)."""
        self.uc, self.net, self.polys, self.mu = uc, net, polys, mu
        G = uc.system.units.count
        self.G = G
        self.largest = mu is not None
        self.mu_none: dict = {}  # t -> the "nobody online" variable (largest-unit)
        need = net.bound + em.FEAS_EPS_HZ
        w1, b1 = net.layers[0].weight, net.layers[0].bias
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
            rows = bd.commitments(poly)
            self.hour_rows[t] = rows
            for g in range(G):
                on = rows[rows[:, g] > 0]
                if self.largest:  # g's output while it is the largest (others <= P_g + tie)
                    lo, hi = bd._largest_range(poly, on, g, em.TIE_BELOW)
                else:
                    lo, hi = bd._trip_range(poly, on, g)
                per_g[g].append((t, on, lo, hi))
        for g in range(G):  # one batched evaluation per unit (the slot weights are g's)
            parts = [p for p in per_g[g] if len(p[1])]
            if not parts:
                continue
            on_all = np.concatenate([p[1] for p in parts])
            z0 = on_all @ w1[:, :G].T + b1
            lo = np.concatenate([p[2] for p in parts])
            hi = np.concatenate([p[3] for p in parts])
            a, b, one = bd.secure_span_1d(net.layers, z0, w1[:, G + g], lo, hi, need)
            holed = np.nonzero(~one & np.isfinite(b))[0]
            self.holes += len(holed)
            spans = bd.secure_intervals_1d(net.layers, z0[holed], w1[:, G + g], lo[holed],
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
        self.cuts = 0
        self.hole_cuts: list[tuple] = []  # (z, t, g, gap middle): the disjunctions added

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
            from fscuc.system.features import largest_unit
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
                env = bd._finish_envelope(self.rows[key][:, others], self._b_up(key), others,
                                          G, g, self.polys[t])
                if env is not None:
                    emb.envelopes.append(em.Envelope(uc.p[t][g], gate, list(uc.u[t]),
                                                     *env[2], off_max=self._off_max(g)))
                    emb.envelopes[-1].add(m, env[0], env[1])
                    envs += 1
        return {"units_fixed_off": fixed, "caps": caps, "floors": floors, "envelopes": envs}

    def _a_dn(self, key):
        a = self.a[key]
        return np.where(np.isfinite(a), a * (1 - INWARD) - INWARD, a)

    def _b_up(self, key):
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
                elif p[t, g] > self._b_up((t, g))[i] + TOL_MW:
                    out.append((t, g, "above"))
                elif p[t, g] < self._a_dn((t, g))[i] - TOL_MW:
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
        fit = _fit_at(us, vals, ustar, target)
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


def _fit_at(us: np.ndarray, vals: np.ndarray, ustar: np.ndarray, target: float):
    """``alpha + beta . u >= vals`` on every row of ``us`` with equality at ``ustar``: the
    linear function closest to ``vals`` near ``ustar`` (slack weighted by 2^-hamming)."""
    from fscuc.milp import lp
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


def secure_polish(uc: UCModel, table: CapTable, sched: dict, sel: dict,
                  max_seconds: float = 1e5):
    """Fix the commitment of ``sched`` (and the largest unit ``sel``), keep every selected
    output inside its secure interval and re-solve the LP: (schedule, objective), or None if
    that LP has no solution."""
    bounds = table.secure_bounds(sched, sel)
    if bounds is None:
        return None
    m = uc.model
    u = sched["commitment"]
    fix = [(uc.u[t][g], float(np.rint(u[t, g]))) for t in range(uc.hours)
           for g in range(table.G)]
    if table.largest:
        em_none = table.mu_none
        for t, mu in table.mu.items():
            fix += [(v, 1.0 if g in sel[t] else 0.0) for g, v in enumerate(mu)]
            if t in em_none:
                fix.append((em_none[t], 0.0 if sel[t] else 1.0))
    saved = []
    try:
        for v, val in fix:
            saved.append((v, v.lb, v.ub))
            v.lb = v.ub = val
        for (t, g), (lo, hi) in bounds.items():
            p = uc.p[t][g]
            saved.append((p, p.lb, p.ub))
            p.lb, p.ub = max(p.lb, lo), min(p.ub, hi)
        from fscuc.milp.solve import _relax
        st = _relax(m, max_seconds)
        if st != mip.OptimizationStatus.OPTIMAL:
            return None
        return uc.schedule(), float(m.objective_value)
    finally:
        for v, lb, ub in saved:
            v.lb, v.ub = lb, ub


#: Largest-unit: the share of the limit a master leaves for the repair of its commitment.
REPAIR_SHARE = 0.1


def largest_repair(uc: UCModel, table: CapTable, sched: dict, optimize):
    """Largest-unit, when the polish with the master's largest units fails or costs more
    than the master: keep the commitment, let the MILP choose each hour's largest unit again (the mu tie rule stays in
    the model) with every online unit's exact secure interval gated by its mu, then polish
    that choice.  ``optimize(model)``: the backend call (its time limit).  (schedule,
    objective), or None."""
    m, G = uc.model, table.G
    u = sched["commitment"]
    pmax = np.asarray(uc.system.units.pmax_mw, float)
    saved, rows = [], []
    try:
        for t in range(uc.hours):
            for g in range(G):
                v = uc.u[t][g]
                saved.append((v, v.lb, v.ub))
                v.lb = v.ub = float(np.rint(u[t, g]))
        for t in range(uc.hours):
            for g in np.nonzero(u[t] > 0.5)[0]:
                mu, p = table.mu[t][g], uc.p[t][g]
                i = table.lookup(t, int(g), u[t])
                if i is None or not np.isfinite(table.b[(t, g)][i]):
                    saved.append((mu, mu.lb, mu.ub))
                    mu.ub = 0.0  # never the largest at this commitment
                    continue
                (lo, hi), = table.secure_bounds(sched, {t: [int(g)]}).values()
                if np.isfinite(hi):
                    rows.append(m.add_constr(p <= hi + (pmax[g] - hi) * (1 - mu)))
                if np.isfinite(lo):
                    rows.append(m.add_constr(p >= lo * mu))
        res = optimize(m)
        if res["objective"] is None:
            return None
        found = uc.schedule()
        mu_values = table.mu_values()
    finally:
        if rows:
            m.remove(rows)
        for v, lb, ub in reversed(saved):
            v.lb, v.ub = lb, ub
    return secure_polish(uc, table, found, table.selection(found, mu_values))


def run(uc: UCModel, emb: em.Embedding, table: CapTable, net: TrainedModel, cfg: dict,
        backend, progress, deadline: float, incumbent: tuple | None, secure,
        start_values) -> dict[str, Any]:
    """The rounds of the module doc until proven within ``mip_gap`` or ``deadline``.

    ``incumbent``: (schedule, objective) known secure (the heuristic start) or None;
    ``secure(sched)``: the forward-pass check; ``start_values(sched)``: a MIP start.  Returns the best incumbent, the best bound
    and the per-round log."""
    m = uc.model
    lb = -np.inf
    rounds: list[dict] = []
    first_run = None
    cumulative = getattr(backend, "cumulative_time_limit", False)
    status, nodes, message = "no_incumbent", 0, ""
    source = "start" if incumbent is not None else None
    seen: set = set()
    cut_at: set = set()  # (t, g, kind, commitment) already cut
    reserve = REPAIR_SHARE * cfg["time_limit_s"] if table.largest else 0.0
    while True:
        left = deadline - time.perf_counter()
        if left < 0.5 and rounds:
            break
        left = max(left, 0.5)
        if incumbent is not None:
            m.start = start_values(incumbent[0])
        if first_run is None:
            first_run = time.perf_counter()
        # largest-unit: a master stopped by the limit leaves time to repair its commitment
        master_left = max(0.5, left - reserve) if left > 2 * reserve else left
        limit = master_left + (time.perf_counter() - first_run if cumulative else 0.0)
        tr = time.perf_counter()
        res = backend.optimize(m, time_limit_s=limit, mip_gap=cfg["mip_gap"],
                               threads=cfg["threads"], progress=progress)
        nodes += int(res["nodes"] or 0)
        message = res.get("message", "")
        entry, lb, stop = take_round(res, rounds, lb)
        if stop is not None:
            status = "infeasible" if stop == "infeasible" else status
            break
        sched = uc.schedule()
        sel = table.selection(sched, table.mu_values() if table.largest else None)
        point = (np.rint(sched["commitment"]).astype(np.int8).tobytes(), repr(sorted(sel.items())))
        bad = table.violations(sched, sel)
        entry["violations"] = len(bad)
        fresh = 0  # violations not cut before (a cut is exact at its commitment)
        for t, g, kind in bad:
            key = (t, g, kind, np.rint(sched["commitment"][t]).astype(np.int8).tobytes())
            if key in cut_at:
                continue
            cut_at.add(key)
            fresh += bool(table.add_cut(t, g, sched["commitment"][t], kind))
        pol = secure_polish(uc, table, sched, sel)
        entry["polish"] = "infeasible" if pol is None else ("secure" if secure(pol[0]) else "insecure")
        worse = pol is None or not secure(pol[0]) or \
            pol[1] > res["objective"] + cfg["mip_gap"] * abs(res["objective"]) + 1e-6
        if table.largest and worse and deadline - time.perf_counter() > 0.2:
            tq = time.perf_counter()
            # capped: a repair that will not finish must not eat the rounds' time
            cap_s = min(deadline - time.perf_counter(), max(reserve, 2.0))
            rep = largest_repair(uc, table, sched, lambda mm: backend.optimize(
                mm, time_limit_s=max(0.2, cap_s) + (
                    time.perf_counter() - first_run if cumulative else 0.0),
                mip_gap=cfg["mip_gap"], threads=cfg["threads"]))
            entry["repair"] = "infeasible" if rep is None else (
                "secure" if secure(rep[0]) else "insecure")
            entry["repair_s"] = round(time.perf_counter() - tq, 3)
            if rep is not None and secure(rep[0]) and (pol is None or not secure(pol[0])
                                                      or rep[1] < pol[1]):
                pol = rep
        if pol is not None and secure(pol[0]):
            entry["repaired"] = pol[1]
            if incumbent is None or pol[1] < incumbent[1] - 1e-9:
                incumbent, source = pol, f"round {len(rounds)}"
        entry["wall_s"] = round(time.perf_counter() - tr, 3)
        if proven(incumbent, lb, cfg["mip_gap"]):
            status = "optimal"
            break
        if not bad and res["status"] != "optimal":
            break  # the time ran out inside a master: its bound is the best there is
        if point in seen and not fresh:  # every cut at this commitment is in: only solver
            entry["repeated"] = True  # tolerance lets it back, and its polish is counted
            break
        seen.add(point)
    if incumbent is not None and status != "optimal" and status != "infeasible":
        status = "feasible"
    return {"status": status, "incumbent": incumbent, "best_bound": lb if lb > -np.inf
            else None, "rounds": rounds, "nodes": nodes, "message": message,
            "source": source}


#: The every-online-unit start gets a tenth of the limit, and only from this limit on: with
#: 1 s sub-solves the bundled CBC aborted ("double free or corruption") in 2-8 of 12
#: repeated 6 s solves; without them, none did.  It also leaves short solves their time.
STRICTER_MIN_LIMIT_S = 100.0


def _stricter_start(system, day, net: TrainedModel, cfg: dict, backend, info: dict):
    """Largest-unit: the every-online-unit schedule (hull cuts make it fast) secures the
    largest unit's trip too, so it is a start — often far better than the heuristic one,
    whose masters' commitments rarely polish into secure schedules.  A tenth of the limit."""
    from fscuc.milp.solve import solve_uc
    ts = time.perf_counter()
    sub = solve_uc(system, day, net, {**cfg, "criterion": "every-online-unit",
                                      "time_limit_s": max(1.0, 0.1 * cfg["time_limit_s"]),
                                      "stricter_start": False}, backend)
    info["stricter_start_s"] = time.perf_counter() - ts
    info["stricter_start_status"] = sub.status
    if sub.objective is None or sub.commitment is None:
        return None
    info["stricter_start_objective"] = sub.objective
    sched = {"commitment": sub.commitment, "dispatch_mw": sub.dispatch_mw,
             "wind_used_mw": sub.wind_used_mw, "shed_mw": sub.shed_mw}
    return sched, float(sub.objective)


def solve(system, day, net: TrainedModel, cfg: dict, backend, progress, t0: float,
          info: dict, start: dict | None, shed_cap_mw: float | None):
    """One UC day by branch-and-check (``solve.solve_uc`` dispatches here)."""
    from fscuc.milp.master import build_master
    from fscuc.milp.solve import _fail, _relax, _separate, root_rounds, solution
    from fscuc.milp.start import predicted
    limit = cfg["time_limit_s"]
    ms = build_master(system, day, cfg, backend, shed_cap_mw)
    tb = time.perf_counter()
    criterion = cfg["criterion"]
    uc, polys, emb, mu = ms.uc, ms.polys, ms.emb, ms.mu
    table = CapTable(uc, net, polys, mu=mu)
    table.mu_none = emb.mu_none
    info["secure_sets_with_gaps"] = table.holes
    info.update(table.add_static_rows(emb))
    m = uc.model
    if mu is not None:  # the hour's largest output may trip securely (no mu: strong in LP)
        need_hz = net.bound + em.FEAS_EPS_HZ
        for t in range(uc.hours):
            env = bd.largest_envelope(net.layers, polys[t], False, need_hz, em.TIE_BELOW)
            if env is None:
                continue
            top = m.add_var(f"top_{t}", lb=0.0)
            for g in range(uc.system.units.count):
                m.add_constr(top >= uc.p[t][g])
            emb.envelopes.append(em.Envelope(top, None, list(uc.u[t]), *env[2]))
            emb.envelopes[-1].add(m, env[0], env[1])
    info["build_s"] = ms.build_s + time.perf_counter() - tb
    info["commitments"] = int(sum(len(r) for r in table.rows.values()))
    # as the tight formulation counts them: a copy per (hour, unit), here every one folded
    n_neurons = sum(net.hidden) * uc.hours * uc.system.units.count
    common = dict(neurons_total=n_neurons, neurons_folded=n_neurons)
    # Root rounds, bounded by a count, not by a time budget (a faster machine must not add
    # cuts and so change the schedule); the time cap is only a safety.
    budget = t0 + 0.5 * limit - time.perf_counter()
    sets = hull.hour_sets(table) if mu is None and cfg["hull_rounds"] > 0 else {}
    if sets:  # every-online-unit: the hours' hull cuts subsume the envelope separation
        m.threads = cfg["threads"]
        info.update(hull.separate(uc, sets, cfg["hull_rounds"], budget, root_rounds))
    elif emb.envelopes and cfg["cut_rounds"] > 0:
        info.update(_separate(m, emb, cfg, budget))
    root_lp = None
    if cfg["root_lp"]:
        tr = time.perf_counter()
        m.threads = cfg["threads"]
        if _relax(m, max(1.0, 0.1 * limit)) == mip.OptimizationStatus.OPTIMAL:
            root_lp = float(m.objective_value)
        info["root_lp_s"] = time.perf_counter() - tr
    need = net.bound

    def secure(sched):
        y = predicted(net, criterion, day, sched, system.units.pmax_mw)
        return bool((np.nan_to_num(y, nan=np.inf) >= need).all())

    def start_values(sched):
        values = uc.start_values(sched["commitment"], sched["dispatch_mw"],
                                 sched["wind_used_mw"], sched["shed_mw"])
        if mu is not None:
            sel = table.selection(sched)
            values += em.start_values(emb, net, {}, {t: (g[0] if g else None)
                                                     for t, g in sel.items()})
        return values + table.gap_start(sched)

    incumbent = None
    if start is not None:
        # the start with its dispatch re-optimised
        pol = secure_polish(uc, table, start, table.selection(start))
        incumbent = pol if pol is not None and secure(pol[0]) else None
        if incumbent is None and secure(start):
            incumbent = (start, float(info.get("start_objective") or np.inf))
    if mu is not None and cfg["stricter_start"] and limit >= STRICTER_MIN_LIMIT_S:
        stricter = _stricter_start(system, day, net, cfg, backend, info)
        if stricter is not None and secure(stricter[0]) and \
                (incumbent is None or stricter[1] < incumbent[1] - 1e-9):
            incumbent = stricter
            info["incumbent_from_stricter"] = True
    info["solver_offset_s"] = time.perf_counter() - t0
    out = run(uc, emb, table, net, cfg, backend, progress, t0 + limit, incumbent, secure,
              start_values)
    info["solver_s"] = sum(r["solve_s"] for r in out["rounds"])
    info["check_rounds"] = out["rounds"]
    info["check_cuts"] = table.cuts
    info["incumbent_from"] = out["source"]
    info["solution_from_start"] = out["source"] == "start"
    info["solver_message"] = out["message"]
    sizes = {"n_vars": m.num_cols, "n_binaries": m.num_int, "n_constraints": m.num_rows}
    if out["incumbent"] is None:
        status = out["status"]
        if status == "no_incumbent":
            status = "time_limit_no_incumbent"
        sol = _fail(status, out["message"] or f"branch-and-check ended {status}",
                    time.perf_counter() - t0, root_lp=root_lp, info=info, **common, **sizes)
        best = out["best_bound"]
        if root_lp is not None:
            best = root_lp if best is None else max(best, root_lp)
        sol.best_bound, sol.nodes = best, out["nodes"]
        return sol
    sched, objective = out["incumbent"]
    first = info.get("start_found_s") if start is not None else None
    sol = solution(out["status"], sched, objective, out["best_bound"], t0, first,
                   out["nodes"], out["message"], root_lp=root_lp, info=info, **common, **sizes)
    sol.predicted_nadir = predicted(net, criterion, day, sched, system.units.pmax_mw)
    pn = np.nan_to_num(sol.predicted_nadir, nan=np.inf)
    # No network is embedded: the schedule is accepted by the forward pass itself, so the
    # stored error is how far any secured trip's prediction falls short of the bound (0).
    sol.exactness_err = float(max(0.0, need - pn.min()))
    sol.info["insecure_hours"] = int(((pn.min(axis=1) if pn.ndim == 2 else pn) < need).sum())
    return sol

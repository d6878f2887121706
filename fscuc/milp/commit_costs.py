"""Per-hour secure commitment costs: a bound that sees which commitments a network secures.

The LP relaxation of the UC lets a fractional commitment buy predicted security with
fractions of units, so the bound of a multi-input network's solve stayed at case (a)'s
(quick day, headroom [16]: 4.3 % gap at 15 s and 4.3 % at 300 s, with the incumbent fixed).
Here, for each hour ``t`` and every commitment ``c`` the hour allows (enumerated: at most
:data:`MAX_UNITS` units), ``b_tc`` is the cheapest one-hour cost of ``c`` (no-load, energy,
lost load, curtailment) over dispatches whose trips the network calls secure and that keep
the DC line limits (the sides the UC's line screen keeps, with the wind per farm).  Ramps and
reserve are dropped, so ``b_tc`` is a lower bound on the hour's cost at ``c``.  A copy
of the UC without the network (on HiGHS: :func:`bound_solve`) gets continuous ``z_tc``::

    sum_c z_tc = 1,   u_t = sum_c z_tc c,   hour cost_t >= sum_c b_tc z_tc

At an integral ``u_t`` the only convex combination of distinct 0/1 vectors equal to it is
``z = e_u`` (they are extreme points of the cube), so the rows are exact there and the model
is a relaxation of the constrained UC; in the LP one ``z`` serves every unit of the hour at
once.  Its MILP bound is the solve's bound.

``b_tc``: the merit-order dispatch of ``c`` is the cheapest one; if the forward pass calls it
secure, ``b_tc`` is its cost.  Otherwise one small LP per candidate largest unit ``k``
(largest-unit: ``P_k >= P_j``; every-online-unit: one LP with every online unit's trip) with
the network relaxed where it is not concave: neurons on the dispatch with a negative output
weight are exact hypographs (``s >= z, s >= 0``), those with a positive weight their secant
over the box (an upper bound), so every secure dispatch stays feasible.  Only the costs the
LP rests on are settled (:func:`refine`): a column not settled keeps its merit-order cost,
still a bound; with an incumbent, a column whose reduced cost puts it above the incumbent is
fixed to 0 (no better schedule uses it; the optimum's columns always stay).

A free network's secants are loose: on the Fig. 5 day ([32] MSE, headroom) the bound stayed at
1,392,150, and the bound MILP's own commitment cost 2.69 M at its exact per-hour costs (three
hours that the secant called secure need shedding).  So for networks with positive-weight
neurons on the dispatch (``_Net.convex``), after the LP rounds the support is settled again
by MILPs (:func:`_hour_exact`, a binary per such neuron that changes sign over the box; 90 ms
each), until :data:`EXACT_SHARE` of the bound's time: the bound rose to 1,441,565 (999 MILPs,
90 s), 0.23 % under the incumbent.

Measured (quick day, headroom [16] MAE, largest-unit; every commitment's LPs): the LP bound
1,389,778 (case (a)) -> 1,423,612; as a MILP 1,440,262, proven in 50 s, against the incumbent
1,451,881 (0.80 %).  With the line sides (session 13; the evening peak's lines keep G10 high,
which the network's best prediction there depends on): LP 1,446,517, MILP 1,447,940 (0.27 %),
all in 19 s.  docs/milp.md has the rest.
"""
from __future__ import annotations

import itertools
import time
from concurrent.futures import ThreadPoolExecutor
from collections.abc import Callable
from dataclasses import dataclass, field

import mip
import numpy as np

from fscuc.milp import lp
from fscuc.milp.highs_stop import stop_at_bound
from fscuc.milp.master import proof_bound, proven
from fscuc.milp.uc import build_uc, hour_cost
from fscuc.system.features import features, largest_unit, row_inputs
from fscuc.types import TrainedModel

#: Enumerated commitments per hour: 2^12 = 4,096 at most.
MAX_UNITS = 12
#: Relative slack on the incumbent when fixing columns (float64 safety).
PRUNE_TOL = 1e-7
#: Seconds the solve must have left for the bound to run.  Quick day, headroom [16], the
#: base repair's incumbent 1,451,881 (session 14, bound run alone for a budget): 5 s proves
#: 1,370,875 (one LP round, the MILP found nothing: less than a master's 1,385,572), 8 s
#: 1,407,154 (3.08 %), 12 s 1,440,585 (0.78 %), 20 s 1,442,558 (0.64 %).
MIN_LEFT_S = 8.0
#: Per hour and round, the unsettled commitments cheaper than the support's new cost that
#: are settled along with it.
NEAR_PER_ROUND = 8
#: A free network's exact (MILP) settling of the support ends at this share of the bound's
#: time; the bound MILP gets the rest.
EXACT_SHARE = 0.75
#: The refinement stops when a round raised the LP bound by under this share of the MIP gap
#: (every-online-unit [8]: its last three exact rounds, 1.1 s each, added 0.04 of 1.44e6).
STALL_SHARE = 1e-3


@dataclass
class CostTable:
    """Per hour: the commitments ([C, G] 0/1), their cost lower bounds ``b`` [C], which of
    them are settled (the cheapest secure cost, not just the merit order's), the hour's
    (load, wind), and once on a model the ``z`` columns and cost rows."""

    rows: dict[int, np.ndarray]
    cost: dict[int, np.ndarray]
    exact: dict[int, np.ndarray]
    hour: dict[int, tuple[float, float]]
    info: dict
    z: dict[int, list] = field(default_factory=dict)
    cost_rows: dict[int, object] = field(default_factory=dict)
    live: dict[int, np.ndarray] = field(default_factory=dict)  # columns not fixed to 0
    grid: dict[int, "HourGrid"] = field(default_factory=dict)
    rewrites: int = 0
    #: settled exactly, not only with the secant of a free network's convex neurons
    tight: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass
class HourGrid:
    """One hour's wind per farm and the DC line-flow sides that can bind (screened as the
    UC's own rows are), as rows ``a_p . P + a_w . w + a_s shed <= rhs`` over all units."""

    farms_mw: np.ndarray  # [W] available
    a_p: np.ndarray  # [S, G]
    a_w: np.ndarray  # [S, W]
    a_s: np.ndarray  # [S]
    rhs: np.ndarray  # [S]

    def ok(self, p: np.ndarray, w: np.ndarray, shed: np.ndarray) -> np.ndarray:
        """Which dispatches [C, G] (wind [C, W], shed [C]) keep every side."""
        if not len(self.rhs):
            return np.ones(len(p), dtype=bool)
        flow = p @ self.a_p.T + w @ self.a_w.T + shed[:, None] * self.a_s[None, :]
        return (flow <= self.rhs[None, :] + 1e-6).all(axis=1)


def hour_grid(uc, t: int) -> HourGrid:
    """:class:`HourGrid` of hour ``t`` of ``uc`` (no sides without line limits)."""
    from fscuc.milp.line_screen import binding_sides
    from fscuc.milp.uc import flow_factors

    system, day, cfg = uc.system, uc.day, uc.settings
    un, G = system.units, system.units.count
    farms = np.asarray(uc.info["wind_avail_mw"][t], float).reshape(-1)
    W = len(farms)
    rating = np.asarray(system.network.branch_rating_mw, float)
    empty = HourGrid(farms, np.zeros((0, G)), np.zeros((0, W)), np.zeros(0), np.zeros(0))
    if not (cfg.line_limits and len(rating) and np.any(rating > 0)):
        return empty
    sf_g, sf_w, load_sf = flow_factors(system)
    lines = np.flatnonzero(rating > 0)
    load = float(day.load_mw[t])
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    f = uc.forced[t]
    up, dn = binding_sides(sf_g[lines], sf_w[lines], load_sf[lines], rating[lines], load,
                           np.where(f > 0, pmin, 0.0), np.where(f < 0, 0.0, pmax),
                           np.zeros(W) if cfg.curtailment else farms, farms,
                           load if cfg.shedding else 0.0)
    rows_p, rows_w, rows_s, rhs = [], [], [], []
    for i, ln in enumerate(lines):  # flow = sf_g P + sf_w w + ls shed - ls load
        for side, keep in ((1.0, up[i]), (-1.0, dn[i])):
            if keep:
                rows_p.append(side * sf_g[ln])
                rows_w.append(side * sf_w[ln])
                rows_s.append(side * load_sf[ln])
                rhs.append(rating[ln] + side * load_sf[ln] * load)
    if not rhs:
        return empty
    return HourGrid(farms, np.array(rows_p), np.array(rows_w), np.array(rows_s), np.array(rhs))


def applicable(net: TrainedModel | None, n_units: int) -> str | None:
    """Why the table cannot be built for ``net`` (None: it can)."""
    if net is None:
        return "no network"
    if n_units > MAX_UNITS:
        return f"{n_units} units: the commitments are enumerated up to {MAX_UNITS}"
    if len(net.layers) != 2:
        return "the LPs relax one hidden layer only"
    if net.output != "nadir_hz":
        return "a score model"
    return None


class _Net:
    """The network as an affine map of (P, W) at a fixed commitment and trip."""

    def __init__(self, net: TrainedModel, layout, n_units: int):
        self.w1 = np.asarray(net.layers[0].weight, float)
        self.b1 = np.asarray(net.layers[0].bias, float)
        self.w2 = np.asarray(net.layers[1].weight, float)[0]
        self.b2 = float(net.layers[1].bias[0])
        self.layout, self.G = layout, n_units
        # positive-weight neurons that read the dispatch: their secant makes the LP a
        # relaxation (a concave-dispatch network has none: its LPs are exact)
        cols = list(range(n_units, 2 * n_units))
        if layout.headroom_col is not None:
            cols += list(range(layout.headroom_col, layout.headroom_col + n_units))
        if layout.wind_col is not None:
            cols.append(layout.wind_col)
        self.convex = bool(((self.w2 > 0) & (np.abs(self.w1[:, cols]).sum(axis=1) > 0)).any())

    def affine(self, c: np.ndarray, on: np.ndarray, k: int, load: float):
        """(z0 [N], zP [N, n_on], zW [N]) with the pre-activations ``z0 + zP P_on + zW W``."""
        G, lay = self.G, self.layout
        f = self.w1.shape[1]
        base = np.zeros(f)
        base[:G] = c
        m = np.zeros((f, len(on)))
        wcol = np.zeros(f)
        m[G + k, int(np.flatnonzero(on == k)[0])] = 1.0
        if lay.headroom_col is not None:
            hc = lay.headroom_col
            base[hc:hc + G] = np.asarray(lay.pmax_mw, float) * c
            m[hc + on, np.arange(len(on))] = -1.0
        if lay.load_col is not None:
            base[lay.load_col] = load
        if lay.wind_col is not None:
            wcol[lay.wind_col] = 1.0
        return self.b1 + self.w1 @ base, self.w1 @ m, self.w1 @ wcol


def _merit_order(rows, pmin, pmax, mc, load, wind, curtail: bool, shedding: bool):
    """Cheapest dispatch of each commitment (no lines, ramps or network): (P [C, G], W [C],
    shed [C], feasible [C])."""
    p = rows * pmin
    rest = load - p.sum(axis=1)
    w = np.minimum(wind, np.maximum(rest, 0.0)) if curtail else np.full(len(rows), wind)
    rest = rest - w
    ok = rest >= -1e-6
    for g in np.argsort(mc, kind="stable"):
        add = np.clip(rest, 0.0, (pmax[g] - pmin[g]) * rows[:, g])
        p[:, g] += add
        rest = rest - add
    shed = np.maximum(rest, 0.0)
    if not shedding:
        ok &= shed <= 1e-6
    return p, w, shed, ok


def _trip_block(nw: _Net, c, on, k, load, wind, bound, pmin, pmax, cfg, exact: bool):
    """Trip k's prediction at commitment ``c`` as rows over (P_on, W): ``(a0, a [n_on], aw,
    hyp [(zP_row, zW, z0, w2)], conv [(zP_row, zW, z0, w2, lo, hi)])`` with
    ``y = a0 + a.P + aw W + sum_hyp w2 s + sum_conv w2 s``, or None if even the box's upper
    bound on it is below ``bound``."""
    z0, zp, zw = nw.affine(c, on, k, load)
    wlo, whi = (0.0 if cfg.curtailment else wind), wind
    lo = z0 + np.where(zp > 0, zp * pmin[on], zp * pmax[on]).sum(1) + np.minimum(zw * wlo, zw * whi)
    hi = z0 + np.where(zp > 0, zp * pmax[on], zp * pmin[on]).sum(1) + np.maximum(zw * wlo, zw * whi)
    a0, a, aw, hyp, conv = nw.b2, np.zeros(len(on)), 0.0, [], []
    for n, w2 in enumerate(nw.w2):
        if w2 == 0.0 or hi[n] <= 0.0:
            continue
        if lo[n] >= 0.0:  # active over the box: linear
            a0, a, aw = a0 + w2 * z0[n], a + w2 * zp[n], aw + w2 * zw[n]
        elif w2 < 0.0:  # exact hypograph
            hyp.append((zp[n], zw[n], z0[n], w2))
        elif exact:
            conv.append((zp[n], zw[n], z0[n], w2, lo[n], hi[n]))
        else:  # secant over the box: above relu, so a relaxation
            s = hi[n] / (hi[n] - lo[n])
            a0, a, aw = a0 + w2 * s * (z0[n] - lo[n]), a + w2 * s * zp[n], aw + w2 * s * zw[n]
    # the box's upper bound on the prediction: below the bound, no LP is needed
    y_hi = a0 + np.maximum(a * pmin[on], a * pmax[on]).sum() + max(aw * wlo, aw * whi) \
        + sum(w2 * max(lo[n], 0.0) for n, w2 in enumerate(nw.w2) if w2 < 0.0
              and lo[n] < 0.0 < hi[n]) + sum(q[3] * q[5] for q in conv)
    return None if y_hi < bound else (a0, a, aw, hyp, conv)


def _lp_cost(nw: _Net, c, on, ks, criterion, load, wind, bound, mc, pmin, pmax, cfg,
             grid: HourGrid | None = None, exact: bool = False):
    """The cheapest secure one-hour dispatch cost of commitment ``c`` with the trips ``ks``
    (largest-unit: one of them, ``ks = [k]``, is the largest), or inf.  With ``grid`` the
    wind is dispatched per farm and the line sides are kept (at the quick day's evening
    peak they cut the headroom network's best prediction from 49.435 to 49.205 Hz).
    ``exact``: a positive-weight neuron that changes sign over the box gets a binary
    (``s <= z - lo (1 - a)``, ``s <= hi a``: ``s <= relu(z)``, all that ``y >= bound``
    needs) instead of its secant: a small MILP, the exact cost."""
    n_on = len(on)
    blocks = []
    for k in ks:
        block = _trip_block(nw, c, on, k, load, wind, bound, pmin, pmax, cfg, exact)
        if block is None:
            return np.inf
        blocks.append(block)
    n_s = sum(len(b[3]) for b in blocks)
    n_c = sum(len(b[4]) for b in blocks)
    sides = grid is not None and len(grid.rhs) > 0
    n_f = len(grid.farms_mw) if sides else 0
    # P_on, W, shed, s (hypograph), wind per farm (with line sides), s and a (exact neurons)
    nv = n_on + 2 + n_s + n_f + 2 * n_c
    rows, rhs = [], []
    j, jc = n_on + 2, n_on + 2 + n_s + n_f
    for a0, a, aw, hyp, conv in blocks:
        r = np.zeros(nv)
        r[:n_on], r[n_on] = -a, -aw
        for i, (_, _, _, w2) in enumerate(hyp):
            r[j + i] = -w2
        for i, q in enumerate(conv):
            r[jc + i] = -q[3]
        rows.append(r)
        rhs.append(a0 - bound)  # a0 + a.P + aw W + sum w2 s >= bound
        for i, (zp_n, zw_n, z0_n, _) in enumerate(hyp):
            r = np.zeros(nv)
            r[:n_on], r[n_on], r[j + i] = zp_n, zw_n, -1.0
            rows.append(r)
            rhs.append(-z0_n)
        for i, (zp_n, zw_n, z0_n, _, lo_n, hi_n) in enumerate(conv):
            s_i, a_i = jc + i, jc + n_c + i
            r = np.zeros(nv)  # s - z - lo a <= -lo  (s <= z - lo (1 - a))
            r[:n_on], r[n_on], r[s_i], r[a_i] = -zp_n, -zw_n, 1.0, -lo_n
            rows.append(r)
            rhs.append(z0_n - lo_n)
            r = np.zeros(nv)  # s <= hi a
            r[s_i], r[a_i] = 1.0, -hi_n
            rows.append(r)
            rhs.append(0.0)
        j += len(hyp)
        jc += len(conv)
    jc = n_on + 2 + n_s + n_f
    if criterion == "largest-unit":
        ik = int(np.flatnonzero(on == ks[0])[0])
        for i in range(n_on):
            if i != ik:
                r = np.zeros(nv)
                r[i], r[ik] = 1.0, -1.0
                rows.append(r)
                rhs.append(0.0)
    fc = n_on + 2 + n_s
    if sides:  # flow = a_p P + a_w w + a_s shed <= rhs, W = sum of the farms' w
        for a_p, a_w, a_s, b in zip(grid.a_p, grid.a_w, grid.a_s, grid.rhs):
            r = np.zeros(nv)
            r[:n_on], r[n_on + 1], r[fc:fc + n_f] = a_p[on], a_s, a_w
            rows.append(r)
            rhs.append(b)
    cc = cfg.curtail_cost_per_mwh if cfg.curtailment else 0.0
    cvec = np.r_[mc[on], -cc, cfg.voll_per_mwh if cfg.shedding else 0.0, np.zeros(n_s),
                 np.zeros(n_f), np.zeros(2 * n_c)]
    aeq = np.zeros((1 + bool(sides), nv))
    aeq[0, :n_on + 2] = 1.0
    beq = [load]
    if sides:
        aeq[1, n_on], aeq[1, fc:fc + n_f] = 1.0, -1.0
        beq.append(0.0)
    farms = grid.farms_mw if sides else np.zeros(0)
    lb = np.r_[pmin[on], 0.0 if cfg.curtailment else wind, 0.0, np.zeros(n_s),
               np.zeros(n_f) if cfg.curtailment else farms, np.zeros(2 * n_c)]
    ub = np.r_[pmax[on], wind, load if cfg.shedding else 0.0, np.full(n_s, np.inf), farms,
               np.full(n_c, np.inf), np.ones(n_c)]
    if n_c:
        integer = np.zeros(nv, dtype=bool)
        integer[jc + n_c:] = True
        res = lp.milp(cvec, np.array(rows), np.array(rhs), aeq, beq, lb, ub, integer)
    else:
        res = lp.linprog(cvec, np.array(rows), np.array(rhs), aeq, beq, lb, ub)
    if res.status != 0:  # infeasible: no secure dispatch; any other failure: unknown
        return np.inf if res.infeasible else np.nan
    return float(res.fun) + cc * wind


def merit_table(uc, net: TrainedModel, criterion: str, bound_t: np.ndarray) -> CostTable:
    """Every hour's commitments with their merit-order costs, settled (exact) where the
    forward pass calls the merit-order dispatch secure."""
    t0 = time.perf_counter()
    system, day, cfg = uc.system, uc.day, uc.settings
    un = system.units
    G = un.count
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    mc, nl = np.asarray(un.cost_per_mwh, float), np.asarray(un.cost_noload_per_h, float)
    allc = np.array(list(itertools.product((0.0, 1.0), repeat=G)))  # all off: no trip
    cc = cfg.curtail_cost_per_mwh if cfg.curtailment else 0.0
    tab = CostTable({}, {}, {}, {}, {})
    for t in range(uc.hours):
        load, wind = float(day.load_mw[t]), float(np.sum(uc.info["wind_avail_mw"][t]))
        f = uc.forced[t]
        keep = (allc[:, f == 1] == 1).all(axis=1) & (allc[:, f == -1] == 0).all(axis=1)
        rows = allc[keep]
        p, w, shed, ok = _merit_order(rows, pmin, pmax, mc, load, wind, cfg.curtailment,
                                      cfg.shedding)
        rows, p, w, shed = rows[ok], p[ok], w[ok], shed[ok]
        ed = rows @ nl + p @ mc + (cfg.voll_per_mwh if cfg.shedding else 0.0) * shed \
            + cc * (wind - w)
        tab.rows[t], tab.cost[t], tab.hour[t] = rows, ed, (load, wind)
        grid = tab.grid[t] = hour_grid(uc, t)
        # the merit order is the cheapest dispatch; where it also keeps the lines (its wind
        # split by availability) it is the cheapest one with them, so its cost is settled
        share = grid.farms_mw / max(float(grid.farms_mw.sum()), 1e-9)
        tab.exact[t] = _secure(net, system, rows, p, load, wind, criterion, bound_t[t]) \
            & grid.ok(p, w[:, None] * share[None, :], shed)
        tab.tight[t] = tab.exact[t].copy()
    tab.info.update(commit_cost_columns=int(sum(len(r) for r in tab.rows.values())),
                    commit_cost_merit_secure=int(sum(e.sum() for e in tab.exact.values())),
                    commit_cost_lps=0,
                    commit_cost_table_s=round(time.perf_counter() - t0, 3))
    return tab


def add_rows(uc, table: CostTable) -> int:
    """The ``z`` columns and rows of the module doc on ``uc``'s model; returns the columns
    added."""
    m, G = uc.model, uc.system.units.count
    added = 0
    for t, rows in table.rows.items():
        if not len(rows):
            continue
        z = [m.add_var(f"zc_{t}_{i}", lb=0.0, ub=1.0) for i in range(len(rows))]
        table.z[t] = z
        table.live[t] = np.ones(len(z), dtype=bool)
        m.add_constr(mip.xsum(z) == 1.0, name=f"zc_one_{t}")
        for g in range(G):
            m.add_constr(uc.u[t][g] == mip.xsum(z[i] for i in np.flatnonzero(rows[:, g] > 0.5)),
                         name=f"zc_u_{t}_{g}")
        _cost_row(uc, table, t)
        added += len(z)
    return added


def _cost_row(uc, table: CostTable, t: int) -> None:
    """(Re)write hour t's ``cost_t >= sum_c b_tc z_tc``."""
    m = uc.model
    old = table.cost_rows.get(t)
    if old is not None:
        m.remove(old)
    cost = hour_cost(uc, t, uc.info["wind_avail_mw"])
    z, b, live = table.z[t], table.cost[t], table.live[t]
    for i in np.flatnonzero(live & ~np.isfinite(b)):  # no secure dispatch at this commitment
        z[i].ub = 0.0
    live &= np.isfinite(b)
    table.cost_rows[t] = m.add_constr(
        cost >= mip.xsum(float(b[i]) * z[i] for i in np.flatnonzero(live)),
        name=f"zc_cost_{t}_{table.rewrites}")
    table.rewrites += 1


def refine(uc, table: CostTable, net: TrainedModel, layout, criterion: str,
           bound_t: np.ndarray, incumbent_obj: float | None, relax, end_s: float,
           exact: bool = False) -> list:
    """Settle the costs the bound rests on: solve the LP (``relax(model, limit_s)`` -> python-mip
    status), run the LPs of every unsettled commitment in its support, rewrite those hours'
    rows, until the support is settled (then raising any other cost cannot move the LP
    optimum) or ``end_s``.  With an incumbent, columns whose reduced cost puts them above it
    are fixed to 0 (no better schedule uses them).  ``exact``: settle the support's costs
    that rest on a free network's secants by their MILPs (:func:`_hour_exact`) instead.
    Returns the LP bound of each round."""
    un = uc.system.units
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    mc, nl = np.asarray(un.cost_per_mwh, float), np.asarray(un.cost_noload_per_h, float)
    nw = _Net(net, layout, un.count)
    stats = {"lps": 0, "milps": 0}
    done = table.tight if exact else table.exact
    bounds, fixed = [], 0
    gap = float(uc.settings.mip_gap)
    t0 = time.perf_counter()
    while time.perf_counter() < end_s:
        st = relax(uc.model, max(0.5, end_s - time.perf_counter()))
        if st != mip.OptimizationStatus.OPTIMAL:
            break
        lp_obj = float(uc.model.objective_value)
        bounds.append(lp_obj)
        if len(bounds) > 1 and bounds[-1] - bounds[-2] <= STALL_SHARE * gap * abs(lp_obj):
            break  # the support's last costs moved the bound by nothing the gap can see
        todo: dict[int, list] = {}
        for t, z in table.z.items():
            live = np.flatnonzero(table.live[t])
            x = np.zeros(len(z))
            x[live] = [z[i].x for i in live]
            if incumbent_obj is not None:
                rc = np.array([z[i].rc for i in live])
                out = live[(lp_obj + rc > incumbent_obj * (1.0 + PRUNE_TOL) + 1e-6)
                           & (x[live] < 1e-9)]
                for i in out:
                    z[i].ub = 0.0
                table.live[t][out] = False
                fixed += len(out)
            sup = np.flatnonzero((x > 1e-9) & ~done[t])
            if len(sup):
                todo[t] = list(sup)
        if not todo:
            break
        for t, sup in todo.items():
            load, wind = table.hour[t]

            def settle(i):
                cost_fn = _hour_exact if exact else _hour_lp
                b = cost_fn(nw, table.rows[t][i], load, wind, criterion, bound_t[t], mc, nl,
                            pmin, pmax, uc.settings, stats, table.grid.get(t))
                if np.isnan(b):  # an LP failed: the merit-order cost stays, still a bound
                    stats["failed"] = stats.get("failed", 0) + 1
                else:
                    table.cost[t][i] = max(table.cost[t][i], b)
                table.exact[t][i] = True  # not tried again
                table.tight[t][i] = exact or not nw.convex
            for i in sup:
                if time.perf_counter() < end_s:
                    settle(i)
            # the commitments that could undercut what the support now costs: settled now,
            # not one LP round each (cheapest first)
            top = max((table.cost[t][i] for i in sup if np.isfinite(table.cost[t][i])),
                      default=-np.inf)
            near = np.flatnonzero(table.live[t] & ~done[t] & (table.cost[t] < top))
            for i in near[np.argsort(table.cost[t][near], kind="stable")][:NEAR_PER_ROUND]:
                if time.perf_counter() < end_s:
                    settle(i)
            _cost_row(uc, table, t)
    if exact:
        table.info.update(commit_cost_milps=stats["milps"],
                          commit_cost_exact_s=round(time.perf_counter() - t0, 3),
                          commit_cost_exact_bounds=[round(b, 2) for b in bounds])
        return bounds
    table.info.update(commit_cost_lps=table.info["commit_cost_lps"] + stats["lps"],
                      commit_cost_lp_failures=stats.get("failed", 0),
                      commit_cost_fixed=fixed, commit_cost_rounds=len(bounds),
                      commit_cost_refine_s=round(time.perf_counter() - t0, 3),
                      commit_cost_lp_bounds=[round(b, 2) for b in bounds])
    return bounds


def _hour_lp(nw, c, load, wind, criterion, bound, mc, nl, pmin, pmax, cfg, stats,
             grid: HourGrid | None = None, exact: bool = False) -> float:
    """``b`` of commitment ``c`` in an hour by its LPs (inf: no secure dispatch; nan: an LP
    failed, so the caller keeps the merit-order cost)."""
    on = np.flatnonzero(c > 0.5)
    if criterion == "largest-unit":
        best = np.inf
        for k in on:
            if pmax[k] < pmin[on].max() - 1e-9:
                continue  # k can never be the largest
            v = _lp_cost(nw, c, on, [k], criterion, load, wind, bound, mc, pmin, pmax, cfg,
                         grid, exact)
            stats["lps"] += 1
            if np.isnan(v):
                return np.nan  # the minimum over k is unknown
            best = min(best, v)
    else:
        best = _lp_cost(nw, c, on, list(on), criterion, load, wind, bound, mc, pmin,
                        pmax, cfg, grid, exact)
        stats["lps"] += 1
    if np.isnan(best):
        return np.nan
    return best + float(nl @ c) if np.isfinite(best) else np.inf


def _hour_exact(nw, c, load, wind, criterion, bound, mc, nl, pmin, pmax, cfg, stats,
                grid: HourGrid | None = None) -> float:
    """:func:`_hour_lp` with the free network's convex neurons exact (MILPs).  Largest-unit
    takes the candidates ``k`` in the order of their LP costs and stops once the next LP
    cost (a lower bound on its MILP's) is no less than the best MILP cost found."""
    on = np.flatnonzero(c > 0.5)
    args = (load, wind, bound, mc, pmin, pmax, cfg, grid)
    if criterion != "largest-unit":
        stats["milps"] += 1
        best = _lp_cost(nw, c, on, list(on), criterion, *args, True)
    else:
        relaxed = []
        for k in on:
            if pmax[k] < pmin[on].max() - 1e-9:
                continue  # k can never be the largest
            v = _lp_cost(nw, c, on, [k], criterion, *args)
            stats["lps"] += 1
            if np.isnan(v):
                return np.nan
            relaxed.append((v, int(k)))
        best = np.inf
        for v, k in sorted(relaxed):
            if v >= best or not np.isfinite(v):
                break
            e = _lp_cost(nw, c, on, [k], criterion, *args, True)
            stats["milps"] += 1
            if np.isnan(e):
                return np.nan
            best = min(best, e)
    if np.isnan(best):
        return np.nan
    return best + float(nl @ c) if np.isfinite(best) else np.inf


def _secure(net, system, rows, p, load, wind, criterion, bound) -> np.ndarray:
    """Which merit-order dispatches of the hour the forward pass calls secure."""
    n, G = rows.shape
    if not n:
        return np.zeros(0, dtype=bool)
    kw = row_inputs(net.feature_set, np.full(n, load), np.full((n, 1), wind))
    pm = np.asarray(system.units.pmax_mw, float)
    fs = net.feature_set
    if criterion == "largest-unit":  # nothing online: nothing to trip, b = ed is a bound
        x = features(rows, p, largest_unit(rows, p), feature_set=fs, pmax_mw=pm, **kw)
        return (net.forward(x) >= bound) | (rows.sum(axis=1) == 0)
    ok = np.ones(n, dtype=bool)
    for g in range(G):
        on = rows[:, g] > 0.5
        if not on.any():
            continue
        x = features(rows[on], p[on], np.full(int(on.sum()), g), feature_set=fs, pmax_mw=pm,
                     **{k: v[on] for k, v in kw.items()})
        ok[np.flatnonzero(on)] &= net.forward(x) >= bound
    return ok


def _no_heuristics(m) -> None:
    """HiGHS without its primal heuristics: only the bound is wanted.  Quick day, 20 s for the
    bound (session 14): with them its MILP stopped at 0.47-0.64 % after running 3-6 s past
    its limit; without, it proved its optimum (1,447,905, 0.27 % below the incumbent) in
    13.6 s.  python-mip has no public option setter; without it the defaults stay."""
    try:
        m.solver._set_double_option_value("mip_heuristic_effort", 0.0)
    except Exception:  # another python-mip: its defaults
        pass


@dataclass
class Bound:
    """What :func:`bound_solve` proved: a lower bound on the constrained UC (or on any
    schedule cheaper than the incumbent), and the bound MILP's own schedule, a candidate."""

    bound: float | None
    schedule: dict | None  # the bound MILP's schedule (UCModel.schedule), not checked
    info: dict
    #: ``(schedule, objective)`` found by ``settle`` in the no-good rounds, not checked
    candidates: list = field(default_factory=list)


#: ``settle(sched, cutoff, limit_s, settled) -> (lb, candidate)``: at the commitment of the
#: bound MILP's schedule ``sched``, a lower bound on every secure schedule cheaper than
#: ``cutoff`` (``cutoff`` itself when there is none; -inf when nothing was proven) and the
#: cheapest one found, ``(schedule, objective)`` or None.  ``settled``: ``cutoff`` is an
#: earlier round's exactly settled schedule (a heuristic first pass cannot lower it).
Settle = Callable[[dict, "float | None", float, bool], "tuple[float, tuple | None]"]
#: A no-good round needs this much time left (a bound MILP and one settled commitment took
#: 5-20 s each on every-online-unit [8], session 16).
NOGOOD_MIN_LEFT_S = 3.0


def _below(best: float, target: float, t0: float, end_s: float) -> float:
    """The bound a no-good MILP must reach before a schedule under the proof's bound
    ``target`` stops it: none in the first three quarters of the rounds' time from ``t0``
    to ``end_s`` (every-online-unit [8] free: such a schedule came after 2-3 s, a bound
    anywhere above the root's after 10-13 s), then a share of the way from ``best`` to
    ``target`` growing to all of it, so the bound still rises when the time runs out before
    the proof (concave-dispatch: 0.049 % with stops at once, 0.025-0.035 % at optima)."""
    span = end_s - t0
    used = 1.0 if span <= 0 else (time.perf_counter() - t0) / span
    share = min(1.0, 4.0 * used - 3.0)
    return -np.inf if share <= 0 else best + share * (target - best)


def cutoff_below(objective: float, mip_gap: float) -> float:
    """A settling MILP's cutoff: a schedule must beat ``objective`` by most of ``mip_gap``
    to matter (a hair inside it, so a cut-off proof proves the gap despite rounding)."""
    return objective - 0.99 * mip_gap * abs(objective)


def _proof_bound(incumbent_obj: float | None, mip_gap: float) -> float:
    """:func:`fscuc.milp.master.proof_bound`, +inf without an incumbent (a MILP then runs to
    its own end)."""
    return np.inf if incumbent_obj is None else proof_bound(incumbent_obj, mip_gap)


def _nogood_rounds(m, uc, settle: Settle, bound: float, incumbent_obj: float | None,
                   end_s: float, mip_gap: float, info: dict, parallel: bool = False
                   ) -> tuple[float, list]:
    """After the bound MILP proved ``bound`` at its commitment ``u``: settle ``u`` exactly,
    cut it off (a no-good row over every unit-hour) and solve again, until the bound proves
    the incumbent or ``end_s``.  Valid at every step: any schedule is at a settled
    commitment (its settled bound covers it) or at one the MILP still allows (its bound
    does), so ``min(settled, MILP)`` bounds them all.  The per-hour costs drop the ramp
    coupling of the secure dispatches; settling the commitments the bound rests on puts it
    back where it matters (every-online-unit [8]: 0.048 % -> proven in 3 rounds).

    Every commitment the MILP allows under the proof's bound must be settled, in any order,
    so each MILP stops at its first schedule under that bound (or once its bound is there:
    :func:`fscuc.milp.highs_stop.stop_at_bound`).  ``parallel``: a commitment is settled in
    a second thread while the MILP already runs with it cut off (the settle's solver must
    not be HiGHS, whose instances share one scheduler); a settle that holds the bound where
    it is, or finds a cheaper incumbent, stops or retargets that MILP."""
    settled, cands, rounds, t0 = np.inf, [], 0, time.perf_counter()
    # per round: settle s, its bound, MILP s and how it ended (a cutoff row on the objective
    # made HiGHS slower: 13 s without an answer against 9 s to the optimum, session 16)
    log = []
    inc, best = incumbent_obj, bound
    G = uc.system.units.count
    # the MILP's own gap would leave its bound up to mip_gap under its optimum, and so never
    # proves an incumbent within mip_gap (every-online-unit [8]: stuck at 0.013 %)
    m.max_mip_gap = 0.1 * mip_gap
    live = {"target": _proof_bound(inc, mip_gap), "quit": False}
    pool = ThreadPoolExecutor(1, thread_name_prefix="fscuc-settle") if parallel else None

    def job(sched, cutoff, limit_s, exact_cutoff, best_now):
        ts = time.perf_counter()
        lb, cand = settle(sched, cutoff, limit_s, exact_cutoff)
        if cand is not None:  # a cheaper incumbent lowers the proof's bound at once
            live["target"] = min(live["target"], _proof_bound(cand[1], mip_gap))
        live["quit"] = lb <= best_now  # the commitment holds the bound where it is
        return lb, cand, time.perf_counter() - ts

    def record(lb, cand, took):
        """A settle's result logged and taken: the incumbent and settled bound after it."""
        log.append([round(took, 2), float(lb)])
        return _take(cands, cand, inc), min(settled, lb)

    try:
        while m.num_solutions and end_s - time.perf_counter() > NOGOOD_MIN_LEFT_S:
            if inc is not None and proven((None, inc), best, mip_gap):
                break
            sched = uc.schedule()
            u = np.rint(sched["commitment"]).astype(np.int8)
            cutoff = None if inc is None else cutoff_below(inc, mip_gap)
            args = (sched, cutoff, 0.5 * (end_s - time.perf_counter()),
                    bool(cands) and inc == min(c[1] for c in cands), best)
            rounds += 1
            on = [(t, g) for t in range(uc.hours) for g in range(G) if u[t, g]]
            off = [(t, g) for t in range(uc.hours) for g in range(G) if not u[t, g]]
            m.add_constr(mip.xsum(1 - uc.u[t][g] for t, g in on)
                         + mip.xsum(uc.u[t][g] for t, g in off) >= 1, name=f"nogood_{rounds}")
            live["quit"] = False
            pending = pool.submit(job, *args) if pool is not None else None
            if pending is None:
                inc, settled = record(*job(*args))
                if settled <= best:
                    break
            ts = time.perf_counter()
            with stop_at_bound(m, lambda: live["target"],
                               below=lambda: _below(best, live["target"], t0, end_s),
                               quit=lambda: live["quit"]) as stop:
                st = m.optimize(max_seconds=max(0.5, end_s - time.perf_counter()))
            took_milp = round(time.perf_counter() - ts, 2)
            if pending is not None:
                inc, settled = record(*pending.result())
            log[-1] += [took_milp, stop["stopped"] or st.name.lower()]
            if settled <= best:
                break
            if st == mip.OptimizationStatus.INFEASIBLE:
                rest = np.inf
            elif np.isfinite(m.objective_bound):
                rest = float(m.objective_bound)
            else:
                break
            best = max(best, min(settled, rest))
            if st != mip.OptimizationStatus.OPTIMAL and stop["stopped"] != "below":
                break
    finally:
        if pool is not None:
            pool.shutdown(wait=True)
    info.update(commit_cost_nogood_rounds=rounds, commit_cost_nogood_log=log,
                commit_cost_nogood_s=round(time.perf_counter() - t0, 3),
                commit_cost_nogood_parallel=bool(parallel))
    return best, cands


def _take(cands: list, cand, inc: float | None) -> float | None:
    """The incumbent's objective after a settle that found ``cand`` (or None)."""
    if cand is None:
        return inc
    cands.append(cand)
    return cand[1] if inc is None else min(inc, cand[1])


def bound_solve(system, day, net: TrainedModel, cfg, bound_t: np.ndarray, layout,
                shed_cap_mw: float | None, incumbent_obj: float | None, end_s: float,
                refine_share: float = 0.5, settle: Settle | None = None,
                nogood_end_s: float | None = None, parallel_settle: bool = False) -> Bound:
    """The UC with the commitment-cost rows and no network, a relaxation of the constrained
    UC, solved as a MILP by HiGHS until ``end_s`` (its costs settled first, for
    ``refine_share`` of the time).  HiGHS whatever the study's backend: the refinement solves
    the LP ten-odd times, which CBC took 5x longer for (20.6 s against 4.0 s on the quick
    day), as :mod:`fscuc.milp.lp` does for its small LPs.  With ``settle``, the MILP's
    optimum is followed by no-good rounds (:func:`_nogood_rounds`, ``parallel_settle``
    passed on) until ``nogood_end_s`` (default ``end_s``)."""
    t0 = time.perf_counter()
    m = mip.Model(solver_name="HIGHS")
    m.verbose = 0
    m.threads = int(cfg.threads)
    uc = build_uc(m, system, day, cfg)
    if shed_cap_mw is not None and cfg.shedding:
        m.add_constr(mip.xsum(s for s in uc.shed if s is not None) <= float(shed_cap_mw))
    table = merit_table(uc, net, cfg.criterion, bound_t)
    add_rows(uc, table)
    table.info["commit_cost_build_s"] = round(time.perf_counter() - t0, 3)
    refine_end = t0 + refine_share * max(0.0, end_s - t0)

    def relax(model, limit_s):
        return model.optimize(relax=True, max_seconds=float(limit_s))

    lps = refine(uc, table, net, layout, cfg.criterion, bound_t, incumbent_obj, relax,
                 refine_end)
    if _Net(net, layout, system.units.count).convex:
        exact_end = t0 + EXACT_SHARE * max(0.0, end_s - t0)
        lps += refine(uc, table, net, layout, cfg.criterion, bound_t, incumbent_obj, relax,
                      exact_end, exact=True)
    info = dict(table.info)
    info["commit_cost_lp"] = lps[-1] if lps else None
    bound, schedule, cands = (lps[-1] if lps else None), None, []
    left = end_s - time.perf_counter()
    if left > 0.5:
        m.max_mip_gap = float(cfg.mip_gap)
        _no_heuristics(m)
        # its optimum, not any schedule under the proof's bound: the rounds that follow it
        # settle its commitment first (starting them at its first such schedule took six
        # rounds and ended on a worse incumbent, every-online-unit [8])
        with stop_at_bound(m, _proof_bound(incumbent_obj, float(cfg.mip_gap))):
            st = m.optimize(max_seconds=left)
        info["commit_cost_milp_status"] = st.name.lower()
        if st in (mip.OptimizationStatus.OPTIMAL, mip.OptimizationStatus.FEASIBLE,
                  mip.OptimizationStatus.NO_SOLUTION_FOUND) \
                and np.isfinite(m.objective_bound):
            bound = max(bound or -np.inf, float(m.objective_bound))
        if m.num_solutions:
            schedule = uc.schedule()
        if settle is not None and st == mip.OptimizationStatus.OPTIMAL and bound is not None:
            bound, cands = _nogood_rounds(m, uc, settle, bound, incumbent_obj,
                                          end_s if nogood_end_s is None else nogood_end_s,
                                          float(cfg.mip_gap), info,
                                          parallel=parallel_settle)
    info["commit_cost_bound"] = bound
    info["commit_cost_total_s"] = round(time.perf_counter() - t0, 3)
    return Bound(bound, schedule, info, cands)

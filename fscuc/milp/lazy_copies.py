"""Commitment copies (``check-lazy``): the exact network at one commitment, reading a
shadow dispatch tied to the real one only there (see :mod:`fscuc.milp.lazy`), and the near-tie
gates of ``[uc] tie_mw``."""
from __future__ import annotations

from dataclasses import dataclass, field

import mip
import numpy as np

from fscuc.milp import bounds as bd
from fscuc.milp import embed as em
from fscuc.milp.trips import TIE_EPS_MW
from fscuc.milp.uc import UCModel
from fscuc.system.features import FeatureLayout
from fscuc.types import TrainedModel


@dataclass
class CopyTable:
    """The commitment copies added so far, by ``(hour, tripped unit, commitment bytes)``."""

    uc: UCModel
    net: TrainedModel
    layout: FeatureLayout
    polys: list
    mu: dict | None
    copies: set = field(default_factory=set)
    binaries: int = 0
    folded: int = 0
    neurons: int = 0
    #: the repair model's per-hour shortfall variables (Hz): copies there are soft
    slack: dict | None = None

    #: [T] each hour's bound (``net.bound + backoff_hz[t]``); None: ``net.bound`` everywhere
    bound_t: np.ndarray | None = None

    def need(self, t: int) -> float:
        """What hour t's rows ask of the prediction: its bound plus the feasibility margin."""
        bound = self.net.bound if self.bound_t is None else float(self.bound_t[t])
        return bound + em.FEAS_EPS_HZ

    def add(self, t: int, g: int, u_t: np.ndarray, net: TrainedModel | None = None) -> bool:
        """Add the copy for trip g at hour t with commitment ``u_t``; False if present.  A
        commitment that can never be secure gets a no-good row on ``d`` instead.  ``net``:
        this copy's network instead of the table's (the repair's linearisation of a free
        network at the copy's point, :mod:`fscuc.milp.dc_polish`)."""
        net = self.net if net is None else net
        key = (t, g, commitment_key(u_t))
        if key in self.copies:
            return False
        uc, m = self.uc, self.uc.model
        un = uc.system.units
        G = un.count
        on = np.rint(u_t).astype(bool)
        poly = self.polys[t]
        for k in range(G):
            poly = poly.with_status(k, bool(on[k]))
        d = mip.xsum((1 - uc.u[t][k]) if on[k] else uc.u[t][k] for k in range(G))
        if self.mu is not None and t in self.mu and on.any():  # nobody online: mu_none
            d = d + (1 - self.mu[t][g])
        pre = self.bounds(poly, g if on.any() else None, net)
        soft = self.slack[t] if self.slack is not None else 0.0
        if pre is None or pre[-1][1][0] < self.need(t):  # never secure at this commitment
            if self.slack is None:
                m.add_constr(d >= 1, name=f"nogood_{t}_{g}_{len(self.copies)}")
            elif pre is not None:  # the repair (u fixed, d = 0): the hour falls this short
                m.add_constr(soft >= self.need(t) - float(pre[-1][1][0]))
            self.copies.add(key)
            return True
        shadow = self._shadow(t, on, poly, d)
        x: list = [float(v) for v in on] + [0.0] * G
        x[G + g] = shadow["p"][g]
        # an offline unit's headroom is 0 (its shadow output is the constant 0)
        x += em.extra_columns(self.layout, [float(v) for v in on], shadow["p"],
                              uc.day.load_mw[t], shadow["wind"])
        name = f"lz{t}_{g}_{len(self.copies)}"
        y, neurons, folded = em.add_network(m, net, x, pre, fold=True, const_m=None,
                                            name=name)
        big = max(0.0, self.need(t) - float(pre[-1][0][0]))
        m.add_constr(y + soft >= self.need(t) - big * d, name=f"{name}_freq")
        self.neurons += sum(net.hidden)
        self.folded += folded
        self.binaries += sum(1 for layer in neurons for kind, _, _ in layer if kind == "relu")
        self.copies.add(key)
        return True

    def bounds(self, poly, g: int | None, net: TrainedModel | None = None):
        """Every layer's bounds over ``poly`` with g tripped (None: nobody online, every
        slot 0); None if the region is empty."""
        net = self.net if net is None else net
        G = self.uc.system.units.count
        un = self.uc.system.units
        lo, hi = bd.feature_box(poly, self.layout)
        lo[G:2 * G], hi[G:2 * G] = 0.0, 0.0
        if g is not None:
            lo[G + g], hi[G + g] = float(un.pmin_mw[g]), float(un.pmax_mw[g])
        return bd.region_bounds(net.layers, poly, self.layout,
                                bd.interval_forward(net.layers, lo, hi), trip=g)

    def never_secure(self) -> dict:
        """Presolve from the bounds: per hour, trips that are never secure get their gate
        fixed to 0 (mu_g, or u_g for every-online-unit); returns ``{hour: best upper bound}``
        for hours where no commitment can be secure."""
        uc, G = self.uc, self.uc.system.units.count
        hopeless = {}
        for t, poly in enumerate(self.polys):
            best = -np.inf
            for g in range(G):
                pre = self.bounds(poly.with_status(g, True), g)
                hi = -np.inf if pre is None else float(pre[-1][1][0])
                best = max(best, hi)
                if hi < self.need(t) and pre is not None:  # g may not trip (be online)
                    gate = self.mu[t][g] if self.mu is not None else uc.u[t][g]
                    gate.ub = 0.0
            off = poly.all_off()
            if self.mu is not None and off.feasible():  # nobody online: zero slots
                pre = self.bounds(off, None)
                if pre is not None:
                    best = max(best, float(pre[-1][1][0]))
            # (every-online-unit counts an hour no unit can trip securely as hopeless even
            # if all of its load could be shed, as the tight formulation does)
            if best < self.need(t):
                hopeless[t] = best
        return hopeless

    def _shadow(self, t: int, on: np.ndarray, poly, d) -> dict:
        """Shadow dispatch (and wind) in the hour's polytope for commitment ``on``, tied to
        the real one when ``d = 0``."""
        uc, m = self.uc, self.uc.model
        un = uc.system.units
        p = []
        for k in range(un.count):
            if not on[k]:
                p.append(0.0)
                continue
            v = m.add_var(lb=float(un.pmin_mw[k]), ub=float(un.pmax_mw[k]))
            big = float(un.pmax_mw[k])
            m.add_constr(v - uc.p[t][k] <= big * d)
            m.add_constr(uc.p[t][k] - v <= big * d)
            p.append(v)
        wind = m.add_var(lb=poly.wind_lo_mw, ub=poly.wind_hi_mw)
        shed = m.add_var(lb=0.0, ub=poly.shed_max_mw)
        m.add_constr(mip.xsum(v for v in p if not isinstance(v, float)) + wind + shed
                     == poly.load_mw)
        if self.layout.wind_col is not None:  # the network reads the injected wind
            big = max(poly.wind_hi_mw, 1.0)
            m.add_constr(wind - uc.wind_expr(t) <= big * d)
            m.add_constr(uc.wind_expr(t) - wind <= big * d)
        return {"p": p, "wind": wind}


def commitment_key(u_t: np.ndarray) -> bytes:
    return np.rint(np.asarray(u_t)).astype(np.int8).tobytes()


def near_tie_gates(uc: UCModel, mu: dict, tie_mw: float, hours=None) -> dict:
    """Binaries nu_tg = 1 when unit g is within ``tie_mw`` of hour t's largest output (the
    mu-selected one, ``top_t``), which its copies are then gated by instead of mu:
    ``P_g - (top - tie - eps) <= Pmax_g nu_g``, ``nu_g <= u_g``, ``top = P of the mu unit``.
    mu_g = 1 gives nu_g = 1, so the eq. (3) largest unit stays secured."""
    m, un = uc.model, uc.system.units
    pmax = np.asarray(un.pmax_mw, float)
    gates = {}
    for t in (range(uc.hours) if hours is None else hours):
        top = m.add_var(f"top_{t}", lb=0.0)
        m.add_constr(top <= mip.xsum(float(pmax[g]) * mu[t][g] for g in range(un.count)))
        nu = []
        for g in range(un.count):
            m.add_constr(top >= uc.p[t][g])
            m.add_constr(top <= uc.p[t][g] + float(pmax.max()) * (1 - mu[t][g]))
            v = m.add_var(f"nu_{t}_{g}", var_type=mip.BINARY, ub=uc.u[t][g].ub)
            m.add_constr(v <= uc.u[t][g])
            # (an offline unit is relaxed: its P is 0, and an hour may have nobody online)
            m.add_constr(uc.p[t][g] - top + (tie_mw + TIE_EPS_MW) * uc.u[t][g]
                         <= float(pmax[g]) * v)
            nu.append(v)
        gates[t] = nu
    return gates

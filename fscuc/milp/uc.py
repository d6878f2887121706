"""The unit-commitment MILP of eq. (1) and the constraints the paper omits.

Decision variables per hour t and unit g: commitment ``u`` (binary), output ``p`` (MW),
start-up ``v`` and shut-down ``w`` (continuous in [0, 1]; integral whenever ``u`` is, by the
transition equation), injected wind per farm and, optionally, shed load.  Every constraint
family can be switched off from the ``[uc]`` settings (see :mod:`fscuc.milp.settings`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mip
import numpy as np

from fscuc.milp.line_screen import binding_sides
from fscuc.milp.pins import apply_pins
from fscuc.milp.settings import UCSettings
from fscuc.types import Day, Network, System


@dataclass
class UCModel:
    """A built UC model: the python-mip model and its variables as [T][G] lists."""

    model: mip.Model
    system: System
    day: Day
    settings: UCSettings
    u: list[list[mip.Var]]
    p: list[list[mip.Var]]
    v: list[list[mip.Var]]
    w: list[list[mip.Var]]
    wind: list[list[mip.Var]]
    shed: list[mip.Var | None]
    forced: np.ndarray  # int8 [T, G]: +1 must be on, -1 must be off, 0 free (initial state)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def hours(self) -> int:
        return len(self.u)

    def wind_expr(self, t: int) -> mip.LinExpr:
        """Total injected wind in hour t (a variable if curtailment is allowed)."""
        return mip.xsum(self.wind[t])

    def schedule(self) -> dict[str, np.ndarray]:
        """Read the schedule of the model's current solution."""
        val = lambda row: [x.x for x in row]  # noqa: E731
        u = np.rint(np.array([val(r) for r in self.u], dtype=np.float64)).astype(np.int8)
        p = np.array([val(r) for r in self.p], dtype=np.float64) * u
        wind = np.array([val(r) for r in self.wind], dtype=np.float64).reshape(self.hours, -1)
        shed = np.array([0.0 if s is None else s.x for s in self.shed], dtype=np.float64)
        return {"commitment": u, "dispatch_mw": p, "wind_used_mw": wind, "shed_mw": shed}

    def start_values(self, commitment: np.ndarray, dispatch_mw: np.ndarray,
                     wind_mw: np.ndarray, shed_mw: np.ndarray) -> list[tuple[mip.Var, float]]:
        """A complete assignment of the UC variables for a given schedule (a MIP start)."""
        u = np.asarray(commitment, dtype=np.float64)
        u_prev = np.vstack([self._u0(u), u[:-1]])
        v = np.maximum(u - u_prev, 0.0)
        w = np.maximum(u_prev - u, 0.0)
        out: list[tuple[mip.Var, float]] = []
        for t in range(self.hours):
            for g in range(u.shape[1]):
                out += [(self.u[t][g], u[t, g]), (self.p[t][g], float(dispatch_mw[t, g])),
                        (self.v[t][g], v[t, g]), (self.w[t][g], w[t, g])]
            out += [(x, float(val)) for x, val in zip(self.wind[t], wind_mw[t])]
            if self.shed[t] is not None:
                out.append((self.shed[t], float(shed_mw[t])))
        return out

    def _u0(self, u: np.ndarray) -> np.ndarray:
        if self.settings.initial_state:
            return np.asarray(self.system.units.init_on, dtype=np.float64)[None, :]
        return u[:1]  # no transition into the first hour (eq. 1 counts starts from t = 2)


def ptdf(network: Network) -> np.ndarray:
    """DC power-transfer distribution factors [branch, bus], slack at the first bus."""
    bus_index = {int(b): i for i, b in enumerate(network.bus)}
    nb, nl = len(network.bus), len(network.branch_from)
    a = np.zeros((nl, nb))
    a[np.arange(nl), [bus_index[int(b)] for b in network.branch_from]] = 1.0
    a[np.arange(nl), [bus_index[int(b)] for b in network.branch_to]] = -1.0
    y = 1.0 / np.asarray(network.branch_x_pu, dtype=np.float64)
    bbus = a.T @ (y[:, None] * a)
    theta = np.zeros((nb, nb))
    theta[1:, 1:] = np.linalg.pinv(bbus[1:, 1:])
    return (y[:, None] * a) @ theta


def flow_factors(system: System) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each branch's flow per MW injected by each unit [branch, G], each wind farm
    [branch, W] and per MW of system load spread by the buses' shares [branch]."""
    net = system.network
    sf = ptdf(net)
    bus_index = {int(b): i for i, b in enumerate(net.bus)}
    gb = np.array([bus_index[int(b)] for b in system.units.bus], dtype=int)
    wb = np.array([bus_index[int(b)] for b in system.wind.bus], dtype=int)
    return sf[:, gb], sf[:, wb], sf @ np.asarray(net.load_share, dtype=np.float64)


def forced_status(system: System, hours: int, use_initial: bool) -> np.ndarray:
    """+1/-1 where the initial state forces a unit on/off (remaining min up/down time)."""
    un = system.units
    forced = np.zeros((hours, un.count), dtype=np.int8)
    if not use_initial:
        return forced
    for g in range(un.count):
        if un.init_on[g]:
            left = int(max(0, un.min_up_h[g] - un.init_hours[g]))
            forced[:left, g] = 1
        else:
            left = int(max(0, un.min_down_h[g] - un.init_hours[g]))
            forced[:left, g] = -1
    return forced


def build_uc(model: mip.Model, system: System, day: Day, settings) -> UCModel:
    """Add the UC of eq. (1) to ``model`` (empty) and return its variables.

    ``settings``: the ``[uc]`` table (:class:`fscuc.milp.settings.UCSettings`, or a dict it
    is validated from).  Rows are added in a fixed order (the solvers' paths depend on it).
    """
    cfg = UCSettings.of(settings)
    wf = system.wind
    T, W = day.hours, len(wf.name)
    avail = np.minimum(np.asarray(day.wind_mw, dtype=np.float64).reshape(T, W),
                       np.asarray(wf.capacity_mw, dtype=np.float64)[None, :])
    forced = forced_status(system, T, cfg.initial_state)
    uc = _add_variables(model, system, day, cfg, forced, avail)
    _add_balance(uc)
    _add_transitions(uc)
    if cfg.min_up_down:
        _add_min_up_down(uc)
    if cfg.ramps:
        _add_ramps(uc)
    if cfg.reserve_frac > 0 or cfg.reserve_largest_unit:
        _add_reserve(uc)
    n_lines = _add_lines(uc) if cfg.line_limits else 0
    _set_cost(uc, avail)
    apply_pins(uc)  # after every row: a pin is bounds only
    uc.info.update({"line_constraints": n_lines, "wind_avail_mw": avail})
    return uc


def _add_variables(model, system, day, cfg, forced, avail) -> UCModel:
    """u (binary, fixed where the initial state forces it), p, v, w, wind and shed."""
    un = system.units
    T, G, W = day.hours, un.count, avail.shape[1]
    load = np.asarray(day.load_mw, dtype=np.float64)
    pmax = np.asarray(un.pmax_mw, float)
    u = [[model.add_var(f"u_{t}_{g}", var_type=mip.BINARY,
                        lb=1.0 if forced[t, g] > 0 else 0.0,
                        ub=0.0 if forced[t, g] < 0 else 1.0) for g in range(G)] for t in range(T)]
    p = [[model.add_var(f"p_{t}_{g}", lb=0.0, ub=float(pmax[g])) for g in range(G)]
         for t in range(T)]
    v = [[model.add_var(f"v_{t}_{g}", lb=0.0, ub=1.0) for g in range(G)] for t in range(T)]
    w = [[model.add_var(f"w_{t}_{g}", lb=0.0, ub=1.0) for g in range(G)] for t in range(T)]
    curtail = cfg.curtailment
    wind = [[model.add_var(f"wind_{t}_{k}", lb=0.0 if curtail else float(avail[t, k]),
                           ub=float(avail[t, k])) for k in range(W)] for t in range(T)]
    shed: list[mip.Var | None] = [
        model.add_var(f"shed_{t}", lb=0.0, ub=float(load[t])) if cfg.shedding else None
        for t in range(T)]
    return UCModel(model, system, day, cfg, u, p, v, w, wind, shed, forced)


def _add_balance(uc: UCModel) -> None:
    """Power balance (thermal + injected wind + shed load = load) and Pmin u <= p <= Pmax u."""
    model, un = uc.model, uc.system.units
    load = np.asarray(uc.day.load_mw, dtype=np.float64)
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    u, p, shed = uc.u, uc.p, uc.shed
    for t in range(uc.hours):
        model.add_constr(mip.xsum(p[t]) + mip.xsum(uc.wind[t])
                         + (shed[t] if shed[t] is not None else 0.0) == float(load[t]),
                         name=f"balance_{t}")
        for g in range(un.count):
            model.add_constr(p[t][g] >= float(pmin[g]) * u[t][g], name=f"pmin_{t}_{g}")
            model.add_constr(p[t][g] <= float(pmax[g]) * u[t][g], name=f"pmax_{t}_{g}")


def _add_transitions(uc: UCModel) -> None:
    """Start-up / shut-down logic: u_t - u_{t-1} = v_t - w_t."""
    model, u, v, w = uc.model, uc.u, uc.v, uc.w
    init_on = np.asarray(uc.system.units.init_on, dtype=np.float64)
    for t in range(uc.hours):
        for g in range(uc.system.units.count):
            if t == 0:
                if uc.settings.initial_state:
                    model.add_constr(u[0][g] - float(init_on[g]) == v[0][g] - w[0][g])
                else:
                    v[0][g].ub = 0.0
                    w[0][g].ub = 0.0
            else:
                model.add_constr(u[t][g] - u[t - 1][g] == v[t][g] - w[t][g])


def _add_min_up_down(uc: UCModel) -> None:
    model, un, u, v, w = uc.model, uc.system.units, uc.u, uc.v, uc.w
    for g in range(un.count):
        up, down = int(un.min_up_h[g]), int(un.min_down_h[g])
        for t in range(uc.hours):
            if up > 1:
                model.add_constr(mip.xsum(v[k][g] for k in range(max(0, t - up + 1), t + 1))
                                 <= u[t][g])
            if down > 1:
                model.add_constr(mip.xsum(w[k][g] for k in range(max(0, t - down + 1), t + 1))
                                 <= 1 - u[t][g])


def _add_ramps(uc: UCModel) -> None:
    """Ramp limits, with start-up and shut-down ramps (at least Pmin)."""
    model, un, u, p, v, w = uc.model, uc.system.units, uc.u, uc.p, uc.v, uc.w
    initial = uc.settings.initial_state
    init_on = np.asarray(un.init_on, dtype=np.float64)
    init_p = np.asarray(un.init_p_mw, dtype=np.float64) * init_on
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    for g in range(un.count):
        ru = float(un.ramp_mw_per_h[g])
        if not (0 < ru < pmax[g]):
            continue  # the ramp cannot bind
        su = max(float(un.startup_ramp_mw[g]), float(pmin[g]))
        sd = max(float(un.shutdown_ramp_mw[g]), float(pmin[g]))
        for t in range(uc.hours):
            if t == 0 and not initial:
                continue
            p_prev = p[t - 1][g] if t else float(init_p[g])
            u_prev = u[t - 1][g] if t else float(init_on[g])
            model.add_constr(p[t][g] - p_prev <= ru * u_prev + su * v[t][g])
            model.add_constr(p_prev - p[t][g] <= ru * u[t][g] + sd * w[t][g])


def _add_reserve(uc: UCModel) -> None:
    """Spinning reserve: a share of the load and/or the hour's largest output (n-1)."""
    model, un, u, p, cfg = uc.model, uc.system.units, uc.u, uc.p, uc.settings
    load = np.asarray(uc.day.load_mw, dtype=np.float64)
    pmax = np.asarray(un.pmax_mw, float)
    G = un.count
    for t in range(uc.hours):
        head = mip.xsum(float(pmax[g]) * u[t][g] - p[t][g] for g in range(G))
        if cfg.reserve_frac > 0:
            model.add_constr(head >= cfg.reserve_frac * float(load[t]), name=f"reserve_{t}")
        if cfg.reserve_largest_unit:
            for g in range(G):  # cover the loss of any online unit's output
                model.add_constr(head - (float(pmax[g]) * u[t][g] - p[t][g]) >= p[t][g])


def _add_lines(uc: UCModel) -> int:
    """DC line-flow limits through the PTDF, only the sides some dispatch of the hour's
    relaxation can violate (:mod:`fscuc.milp.line_screen`); returns the number of rows
    added."""
    model, un, wf, net = uc.model, uc.system.units, uc.system.wind, uc.system.network
    p, wind, shed = uc.p, uc.wind, uc.shed
    G, W = un.count, len(wf.name)
    load = np.asarray(uc.day.load_mw, dtype=np.float64)
    rating = np.asarray(net.branch_rating_mw, dtype=np.float64)
    if not (len(rating) and np.any(rating > 0)):
        return 0
    n_lines = 0
    sf_g, sf_w, load_sf = flow_factors(uc.system)
    lines = np.flatnonzero(rating > 0)
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    sf_gl, sf_wl, load_sfl, rating_l = sf_g[lines], sf_w[lines], load_sf[lines], rating[lines]
    sides = []
    for t in range(uc.hours):
        p_lo = np.where(uc.forced[t] > 0, pmin, 0.0)
        p_hi = np.where(uc.forced[t] < 0, 0.0, pmax)
        w_lo = np.array([wind[t][k].lb for k in range(W)], dtype=float)
        w_hi = np.array([wind[t][k].ub for k in range(W)], dtype=float)
        shed_hi = float(load[t]) if shed[t] is not None else 0.0
        sides.append(binding_sides(sf_gl, sf_wl, load_sfl, rating_l, float(load[t]), p_lo,
                                   p_hi, w_lo, w_hi, shed_hi))
    for i, ln in enumerate(lines):
        cg, cw = sf_g[ln], sf_w[ln]
        for t in range(uc.hours):
            up, dn = sides[t][0][i], sides[t][1][i]
            if not (up or dn):
                continue
            terms = [float(cg[g]) * p[t][g] for g in range(G) if abs(cg[g]) > 1e-9]
            terms += [float(cw[k]) * wind[t][k] for k in range(W) if abs(cw[k]) > 1e-9]
            flow = mip.xsum(terms) - float(load_sf[ln]) * float(load[t])
            if shed[t] is not None and abs(load_sf[ln]) > 1e-9:
                flow = flow + float(load_sf[ln]) * shed[t]
            if up:
                model.add_constr(flow <= float(rating[ln]), name=f"line_{ln}_{t}_up")
                n_lines += 1
            if dn:
                model.add_constr(flow >= -float(rating[ln]), name=f"line_{ln}_{t}_dn")
                n_lines += 1
    return n_lines


def hour_cost(uc: UCModel, t: int, avail: np.ndarray) -> mip.LinExpr:
    """Hour t's part of eq. (1) without start-ups: no-load, energy, lost load and
    curtailment (``avail``: [T, W] the wind each farm can inject)."""
    un, cfg = uc.system.units, uc.settings
    cost = mip.xsum(float(un.cost_noload_per_h[g]) * uc.u[t][g]
                    + float(un.cost_per_mwh[g]) * uc.p[t][g] for g in range(un.count))
    if uc.shed[t] is not None:
        cost = cost + cfg.voll_per_mwh * uc.shed[t]
    if cfg.curtailment and cfg.curtail_cost_per_mwh > 0:
        cost = cost + cfg.curtail_cost_per_mwh * mip.xsum(
            float(avail[t, k]) - w for k, w in enumerate(uc.wind[t]))
    return cost


def _set_cost(uc: UCModel, avail: np.ndarray) -> None:
    """Eq. (1): every hour's cost plus the start-ups."""
    un = uc.system.units
    cost = mip.xsum(hour_cost(uc, t, avail) for t in range(uc.hours)) + mip.xsum(
        float(un.cost_startup[g]) * uc.v[t][g] for t in range(uc.hours) for g in range(un.count))
    uc.model.objective = mip.minimize(cost)

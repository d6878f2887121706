"""Simulator-guided redispatch of an insecure hour: the cheapest nearby dispatch that the
simulator itself finds secure.

A learned constraint's error where the optimiser goes decides the last violations (issue 17):
the network calls a point secure that is not, and a back-off that asks it for more pushes
the UC toward points it calls more secure, which can be worse still (quick day, hour 18:
back-off 0.028 -> 0.329 Hz, then shedding).  Here the simulator, not the network, says what
moves the nadir: sequential linear programming on the simulated nadir (after the
trust-region SLP of Fletcher & de la Maza, 1989), one hour at a time.

- The hour keeps its commitment and its (zero) shed load, and its wind per farm — curtailed
  in proportion where the study allows curtailment; the LP is the UC's own rows for that
  hour (balance, limits, DC lines, reserve) and its ramps to the schedule's outputs in the
  neighbouring hours, so the schedule with this hour replaced is still a schedule (the
  commitment, so min up/down, is unchanged).
- Each iteration simulates the point and one balanced 5 MW move of every online unit (and
  of the wind) against a reference unit — or against the wind when every unit sits at a
  limit — in one batch: the directional derivatives of every secured trip's nadir.
  The LP minimises the hour's cost subject to each linearised nadir >= the target, within a
  trust region (a step that does not raise the worst nadir halves it).  Largest-unit: the
  tripped unit (and its near ties) stays the largest, so the trips the LP secures are the
  ones the criterion asks for.
- The point found is simulated by the verifying simulators too (the loop's check
  simulators, e.g. ANDES); where one of them finds it short, the target is raised by that
  shortfall and the search goes on.
- No dispatch of the commitment secures the hour (its units at their minimum at night,
  say): optionally (``switch_on``, ``[closed_loop] pin_units``) one more unit is started,
  the cheapest first; the wind may then be curtailed to make room, when the study allows
  curtailment.

A search, not a proof: an hour it cannot secure is reported, and left to the back-off.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import mip
import numpy as np

from fscuc.closedloop import secured_trips
from fscuc.loop import concat_points, worst_of
from fscuc.types import Day, Labels, OperatingPoints, System

Simulate = Callable[[OperatingPoints], Labels]

#: Finite-difference move (MW) of each unit against the reference unit.
FD_MW = 5.0
#: First trust-region radius (MW per unit), its floor (the search stops below it) and cap.
STEP_MW, MIN_STEP_MW, MAX_STEP_MW = 80.0, 2.0, 400.0
#: The LP asks each linearised nadir for this much above the target (Hz): the
#: linearisation's error, so the simulated point usually lands above the target.
LIN_MARGIN_HZ = 0.003
#: Iterations (one simulation batch each) per hour at most.
MAX_ITER = 40
#: Largest-unit: every other online unit stays this far below the tripped one (MW) beyond
#: the near-tie band, so no other unit becomes a trip the LP did not secure.
ORDER_GAP_MW = 0.01


@dataclasses.dataclass(frozen=True)
class HourFix:
    """The outcome for one hour: ``secure`` with the point found, or why not."""

    hour: int
    status: str  # "secure" | "not found" | "sheds" | "no room" | "unschedulable" (runner)
    start_nadir_hz: float  # the schedule's worst secured trip (the search's simulator)
    nadir_hz: float  # the point's worst secured trip over every verifying simulator
    cost_delta: float  # the hour's cost change, $ (negative: cheaper)
    iterations: int
    simulations: int
    commitment: tuple[int, ...] = ()
    dispatch_mw: tuple[float, ...] = ()
    wind_mw: tuple[float, ...] = ()

    @property
    def pin(self) -> dict:
        """The ``[uc] pinned`` entry of a secure fix."""
        return {"hour": self.hour, "commitment": list(self.commitment),
                "dispatch_mw": list(self.dispatch_mw), "wind_mw": list(self.wind_mw),
                "shed_mw": 0.0}


def _trips(u: np.ndarray, p: np.ndarray, criterion: str, tie_mw: float) -> list[int]:
    """The units whose trips the criterion secures at one point (validation's rule)."""
    _, units = secured_trips(u[None, :], p[None, :], criterion,
                             tie_mw if criterion == "largest-unit" else None)
    return [int(g) for g in units]


def _points(u, rows: list[np.ndarray], w, load, trips: list[int]) -> OperatingPoints:
    """Every row of ``rows`` (dispatches of one hour) with each trip of ``trips``."""
    n = len(rows) * len(trips)
    return OperatingPoints(np.repeat(u[None, :], n, 0).astype(np.int8),
                           np.repeat(np.array(rows, dtype=float), len(trips), 0),
                           np.repeat(w[None, :], n, 0), np.full(n, float(load)),
                           np.tile(np.asarray(trips, np.int64), len(rows)),
                           np.repeat(np.arange(len(rows), dtype=np.int64), len(trips)))


def _worst(sims: Sequence[Simulate], pts: OperatingPoints) -> tuple[np.ndarray, int]:
    """Trip by trip the worst of ``sims`` (NaN where one did not converge), and the count
    of points simulated."""
    labs = [sim(pts) for sim in sims]
    nad, ok = worst_of([lab.nadir_hz for lab in labs], [lab.converged for lab in labs])
    return np.where(ok, nad, np.nan), len(pts) * len(sims)


class _HourLP:
    """The hour's LP: the UC's rows of that hour alone (:func:`fscuc.milp.uc.build_uc` on a
    one-hour day: balance, limits, DC lines, reserve) with its commitment, wind and shed
    fixed, and its ramps to the schedule's outputs in the hours before and after (the
    rows of ``uc._add_ramps`` with those outputs as constants)."""

    def __init__(self, system: System, day: Day, sched: dict, t: int, settings, backend,
                 u_t: np.ndarray, ramp_to=None):
        from fscuc.milp.uc import build_uc

        T, un = day.hours, system.units
        one = Day(load_mw=np.asarray(day.load_mw)[t:t + 1],
                  wind_mw=np.asarray(day.wind_mw)[t:t + 1], name=f"{day.name}-h{t}")
        cfg = settings.replace(min_up_down=False, ramps=False, initial_state=False, pinned=[],
                               backoff_hz=[], bound_floor=None)
        self.m = backend.new_model(f"fscuc-redispatch-{t}")
        uc = build_uc(self.m, system, one, cfg)
        u = np.rint(np.asarray(sched["commitment"])).astype(float)
        p = np.asarray(sched["dispatch_mw"], dtype=float) * u
        u[t] = u_t  # the commitment searched (the schedule's, or one more unit online)
        wind = np.asarray(sched["wind_used_mw"], dtype=float).reshape(T, -1)
        shed = np.asarray(sched["shed_mw"], dtype=float).reshape(T, -1).sum(axis=1)
        for g in range(un.count):
            uc.u[0][g].lb = uc.u[0][g].ub = u[t, g]
        # the hour's wind: the schedule's per farm, curtailed in proportion when the study
        # allows curtailment (a low-load hour may need the room for one more unit)
        self.wind_t = np.minimum(wind[t], [var.ub for var in uc.wind[0]])
        self.scale = self.m.add_var("wind_scale", lb=0.0 if settings.curtailment else 1.0,
                                    ub=1.0)
        for f, var in enumerate(uc.wind[0]):
            var.lb, var.ub = 0.0, float(self.wind_t[f])
            self.m.add_constr(var == float(self.wind_t[f]) * self.scale)
        if uc.shed[0] is not None:
            uc.shed[0].lb = uc.shed[0].ub = float(shed[t])
        self.x = x = uc.p[0]
        if settings.ramps:
            init_on = np.asarray(un.init_on, dtype=float)
            init_p = np.asarray(un.init_p_mw, dtype=float) * init_on
            pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
            for g in range(un.count):
                ru = float(un.ramp_mw_per_h[g])
                if not (0 < ru < pmax[g]) or not u[t, g]:
                    continue
                su = max(float(un.startup_ramp_mw[g]), float(pmin[g]))
                sd = max(float(un.shutdown_ramp_mw[g]), float(pmin[g]))
                if (t > 0 and (ramp_to is None or t - 1 in ramp_to)) or \
                        (t == 0 and settings.initial_state):
                    pp, up = (p[t - 1, g], u[t - 1, g]) if t else (init_p[g], init_on[g])
                    v, w = max(u[t, g] - up, 0.0), max(up - u[t, g], 0.0)
                    self.m.add_constr(x[g] - pp <= ru * up + su * v)
                    self.m.add_constr(pp - x[g] <= ru * u[t, g] + sd * w)
                if t + 1 < T and (ramp_to is None or t + 1 in ramp_to):
                    pn, u_next = p[t + 1, g], u[t + 1, g]
                    v, w = max(u_next - u[t, g], 0.0), max(u[t, g] - u_next, 0.0)
                    self.m.add_constr(pn - x[g] <= ru * u[t, g] + su * v)
                    self.m.add_constr(x[g] - pn <= ru * u_next + sd * w)
        self.rows: list = []
        self.backend = backend
        self.pmin, self.pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
        self.on = u[t] > 0.5

    def solve(self, p0: np.ndarray, w0: float, step: float, cuts: list, order: list
              ) -> tuple[np.ndarray, np.ndarray] | None:
        """The cheapest ``(dispatch, wind per farm)`` within ``step`` MW of ``p0`` (each
        unit) and of ``w0`` (the total wind) meeting every linear cut ``(rhs, coef,
        coef_w)``: ``coef @ (x - p0) + coef_w (W - w0) >= rhs``, and ``x[j] <= x[k] - gap``
        for each ``(j, k, gap)`` of ``order``; None if there is none."""
        if self.rows:
            self.m.remove(self.rows)
        x, rows = self.x, []
        total = float(self.wind_t.sum())
        wind = self.scale * total
        for g, var in enumerate(x):
            if self.on[g]:  # (offline units are held at 0 by the UC's own rows)
                rows.append(self.m.add_constr(var <= float(p0[g]) + step))
                rows.append(self.m.add_constr(var >= float(p0[g]) - step))
        if total > 0 and self.scale.lb < 1.0:
            rows.append(self.m.add_constr(wind <= w0 + step))
            rows.append(self.m.add_constr(wind >= w0 - step))
        for rhs, coef, coef_w in cuts:
            on = np.flatnonzero(coef)
            rows.append(self.m.add_constr(
                mip.xsum(float(coef[g]) * x[g] for g in on) + float(coef_w) * wind
                >= rhs + float(coef[on] @ p0[on]) + float(coef_w) * w0))
        for j, k, gap in order:
            rows.append(self.m.add_constr(x[j] <= x[k] - gap))
        self.rows = rows
        res = self.backend.optimize(self.m, time_limit_s=30.0, mip_gap=1e-9, threads=1)
        if res["objective"] is None:
            return None
        got = np.array([v.x for v in x], dtype=float)
        scale = min(1.0, max(0.0, float(self.scale.x)))
        # the LP's round-off (-3e-14 MW) removed
        return (np.where(self.on, np.clip(got, self.pmin, self.pmax), 0.0),
                self.wind_t * scale)


def redispatch_hour(system: System, day: Day, sched: dict, t: int, *, simulate: Simulate,
                    verify: Sequence[Simulate] = (), target_hz: float, criterion: str,
                    tie_mw: float, settings, backend, switch_on: int = 0,
                    ramp_to=None, prefer: Sequence[int] = (),
                    choose: Callable[[list[HourFix]], HourFix] | None = None,
                    with_on: Sequence[int] = ()) -> HourFix:
    """The cheapest dispatch near hour ``t`` of ``sched`` whose every secured trip
    ``simulate`` — and each of ``verify`` — finds at or above ``target_hz``: with the hour's
    commitment, else with one more unit online: the offline units of ``prefer`` (started
    for other hours already, say), then up to ``switch_on`` more, the cheapest to run for
    the hour first (the solve that pins it keeps that unit's minimum up time around the
    hour).  ``choose``: picks among every secure start-up found (e.g. by the day's cost of
    its pin); without it the first is taken.  ``with_on``: units the hour must run with
    (started for an earlier hour, within their minimum up time): the search starts from the
    hour's cheapest dispatch with them online.  ``settings``: the case's
    :class:`~fscuc.milp.settings.UCSettings` (lines, reserve, ramps, initial state).
    ``ramp_to``: the neighbouring hours whose outputs bind the hour's ramps (None: both;
    a closed loop passes its pinned hours: the solve re-dispatches the others, and
    :func:`ramps_hold` / :func:`schedulable` say whether it can)."""
    from fscuc.milp.uc import forced_status

    un, T = system.units, day.hours
    u = np.rint(np.asarray(sched["commitment"])[t]).astype(np.int8)
    p0 = np.asarray(sched["dispatch_mw"], dtype=float)[t] * u
    w = np.asarray(sched["wind_used_mw"], dtype=float).reshape(T, -1)[t]
    search = _Search(system, day, sched, t, simulate, verify, criterion, tie_mw, settings,
                     backend, p0, w, ramp_to)
    shed = np.asarray(sched["shed_mw"], dtype=float).reshape(T, -1).sum(axis=1)[t]
    if shed > 1e-6:
        start = search.worst_at(u, p0, w)
        return search.fix("sheds", start, start, u, p0, w, 0)
    start = first_nadir = search.worst_at(u, p0, w)  # the schedule's, as reported
    p1, w1 = p0, w
    if any(not u[g] for g in with_on):
        u[list(with_on)] = 1
        got = search.cheapest(u)
        if got is None:  # cannot run with them at all: a start-up the day cannot keep
            return search.fix("no room", start, start, u, p0, w, 0)
        p1, w1 = got
        first_nadir = search.worst_at(u, p1, w1)
    status, nadir, p, wp, it = search.run(u, p1, w1, first_nadir, target_hz) if u.any() \
        else ("no room", start, p1, w1, 0)
    if status == "secure" or not switch_on:
        return search.fix(status, start, nadir, u, p, wp, it)
    forced = forced_status(system, T, settings.initial_state)[t]
    # cheapest to run at its minimum output for the hour, start-up included
    price = (np.asarray(un.cost_noload_per_h, float) + np.asarray(un.cost_per_mwh, float)
             * np.asarray(un.pmin_mw, float) + np.asarray(un.cost_startup, float))
    free = [int(g) for g in np.argsort(price, kind="stable") if not u[g] and forced[g] >= 0]
    first = [int(g) for g in prefer if int(g) in free]
    found = []
    for g in dict.fromkeys(first + [g for g in free if g not in first][:switch_on]):
        u2 = u.copy()
        u2[g] = 1
        got = search.cheapest(u2)
        if got is None:
            continue
        p2, w2 = got
        status, nadir, p, wp, it2 = search.run(u2, p2, w2, search.worst_at(u2, p2, w2),
                                               target_hz)
        it += it2
        if status == "secure":
            found.append(search.fix(status, start, nadir, u2, p, wp, it))
            if choose is None:
                break
    if found:
        return found[0] if choose is None else choose(found)
    return search.fix("not found", start, start, u, p0, w, it)


class _Search:
    """The trust-region SLP of one hour (see the module docstring)."""

    def __init__(self, system, day, sched, t, simulate, verify, criterion, tie_mw, settings,
                 backend, p0, w0, ramp_to=None):
        un = system.units
        self.system, self.day, self.sched, self.t = system, day, sched, t
        self.simulate, self.verify = simulate, list(verify)
        self.criterion, self.tie_mw = criterion, tie_mw
        self.settings, self.backend, self.p0, self.w0 = settings, backend, p0, w0
        self.sched_wind_cap = np.asarray(w0, dtype=float)  # the LP never raises a farm's
        self.load = float(np.asarray(day.load_mw)[t])
        self.pmin, self.pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
        self.sims = 0
        self._lps: dict = {}
        self.ramp_to = ramp_to

    def lp(self, u: np.ndarray) -> "_HourLP":
        key = tuple(int(x) for x in u)
        if key not in self._lps:
            self._lps[key] = _HourLP(self.system, self.day, self.sched, self.t,
                                     self.settings, self.backend, u, self.ramp_to)
        return self._lps[key]

    def worst_at(self, u, p, w, with_verify=False) -> float:
        """The worst secured trip's nadir at ``(u, p, w)`` (-inf if one did not converge)."""
        trips = _trips(u, p, self.criterion, self.tie_mw)
        nad, n = _worst([self.simulate, *self.verify] if with_verify else [self.simulate],
                        _points(u, [p], w, self.load, trips))
        self.sims += n
        return float(np.min(nad)) if np.isfinite(nad).all() else -np.inf

    def cheapest(self, u):
        """The hour's cheapest ``(dispatch, wind)`` at commitment ``u`` (no nadir row)."""
        big = MAX_STEP_MW * 1e3
        return self.lp(u).solve(np.zeros(len(u)), float(self.w0.sum()), big, [], [])

    def fix(self, status, start, nadir, u, p, w, it) -> HourFix:
        un = self.system.units
        secure = status == "secure"
        cost = 0.0
        if secure:
            u0 = np.rint(np.asarray(self.sched["commitment"])[self.t]).astype(float)
            prev = np.rint(np.asarray(self.sched["commitment"])[self.t - 1]).astype(float) \
                if self.t else np.asarray(un.init_on, dtype=float)
            du = np.asarray(u, float) - u0
            cost = float(np.asarray(un.cost_per_mwh, float) @ (p - self.p0)
                         + np.asarray(un.cost_noload_per_h, float) @ du
                         + np.asarray(un.cost_startup, float) @ (du * (1 - prev))
                         + self.settings.curtail_cost_per_mwh * float(np.sum(self.w0 - w)))
        return HourFix(self.t, status, start, nadir, cost, it, self.sims,
                       tuple(int(x) for x in u) if secure else (),
                       tuple(float(x) for x in p) if secure else (),
                       tuple(float(x) for x in w) if secure else ())

    def _moves(self, u, p, w):
        """The finite-difference points ``[(unit or -1 for the wind, d, p, w)]``: every
        online unit moved against a reference unit (the one with the most room both ways)
        and, curtailment allowed, the wind scaled down against it; or, when no unit has
        room both ways (every unit at its minimum, a low-load hour), every unit against the
        wind.  None: nothing can move."""
        pmin, pmax = self.pmin, self.pmax
        on = np.flatnonzero(u)
        room = np.minimum(p - pmin, pmax - p)
        ref = int(on[np.argmax(room[on])])
        total = float(w.sum())
        cap = float(self.sched_wind_cap.sum())
        fd = min(FD_MW, float(room[ref]))
        moves = []
        if fd >= 0.5:
            for g in on:
                if g == ref:
                    continue
                d = fd if p[g] + fd <= pmax[g] else -fd
                q = p.copy()
                q[g] += d
                q[ref] -= d
                moves.append((int(g), d, q, w))
            if self.settings.curtailment and total > fd:  # d nadir / d(wind), ref balancing
                q = p.copy()
                q[ref] += fd
                moves.append((-1, -fd, q, w * (1.0 - fd / total)))
            return moves
        if not self.settings.curtailment or total <= FD_MW:
            return None
        for g in on:  # the wind balances: a unit up is that much wind curtailed
            if p[g] + FD_MW <= pmax[g]:
                d = FD_MW
            elif p[g] - FD_MW >= pmin[g] and total + FD_MW <= cap:
                d = -FD_MW
            else:
                continue
            q = p.copy()
            q[g] += d
            moves.append((int(g), d, q, w * (1.0 - d / total)))
        return moves or None

    def run(self, u, p, w, start: float, target_hz: float, margin_hz: float = LIN_MARGIN_HZ):
        """SLP from ``(p, w)`` at commitment ``u``: ``(status, nadir, p, w, iterations)``;
        each linearised nadir asked for ``margin_hz`` above the goal."""
        lp = self.lp(u)
        on = np.flatnonzero(u)
        goal, best, step = target_hz, start, STEP_MW
        for it in range(1, MAX_ITER + 1):
            trips = _trips(u, p, self.criterion, self.tie_mw)
            moves = self._moves(u, p, w)
            if moves is None:
                return "no room", start, p, w, it
            rows = [p] + [q for _, _, q, _ in moves]
            pts = [_points(u, [q], qw, self.load, trips) for q, qw in
                   zip(rows, [w] + [qw for *_, qw in moves])]
            nad, n = _worst([self.simulate], concat_points(pts))
            self.sims += n
            nad = nad.reshape(len(rows), len(trips))
            if not np.isfinite(nad).all():
                return "not found", start, p, w, it  # a trip the simulator cannot settle
            cuts = []
            for i in range(len(trips)):
                coef, coef_w = np.zeros(len(p)), 0.0
                for j, (g, d, _, _) in enumerate(moves):  # along e_g - e_ref (or the wind)
                    slope = (nad[j + 1, i] - nad[0, i]) / d
                    if g < 0:
                        coef_w = slope
                    else:
                        coef[g] = slope
                # balanced moves: x_ref - p_ref = -(the others' + the wind's), coef[ref] = 0
                cuts.append((goal + margin_hz - nad[0, i], coef, coef_w))
            order = []
            if self.criterion == "largest-unit":
                order = [(int(j), k, self.tie_mw + ORDER_GAP_MW) for j in on
                         if j not in trips for k in trips]
            got = lp.solve(p, float(w.sum()), step, cuts, order)
            if got is None:
                if step >= MAX_STEP_MW:
                    return "not found", start, p, w, it
                step = min(MAX_STEP_MW, step * 1.5)
                continue
            x, xw = got
            val = self.worst_at(u, x, xw)
            if val >= goal:
                checked = self.worst_at(u, x, xw, with_verify=True) if self.verify else val
                if checked >= target_hz:
                    return "secure", checked, x, xw, it
                goal += target_hz - checked  # a verifying simulator found it short
                p, w, best = x, xw, val
            elif val > best:
                p, w, best = x, xw, val
            else:
                step *= 0.5
                if step < MIN_STEP_MW:
                    return "not found", start, p, w, it
        return "not found", start, p, w, MAX_ITER


def standalone_search(system: System, day: Day, t: int, *, simulate: Simulate,
                      criterion: str, tie_mw: float, settings, backend) -> "_Search":
    """The SLP of hour ``t`` alone: no neighbouring hour binds it (``settings`` without
    ramps), the day's wind of that hour per farm, any commitment (``cheapest(u)``,
    ``run(u, p, w, nadir, target)``) — for :mod:`fscuc.security_cost`."""
    T, G = day.hours, system.units.count
    avail = np.minimum(np.asarray(day.wind_mw, dtype=float).reshape(T, -1),
                       np.asarray(system.wind.capacity_mw, dtype=float)[None, :])
    sched = {"commitment": np.zeros((T, G), np.int8), "dispatch_mw": np.zeros((T, G)),
             "wind_used_mw": avail, "shed_mw": np.zeros(T)}
    return _Search(system, day, sched, t, simulate, [], criterion, tie_mw, settings, backend,
                   np.zeros(G), avail[t].copy(), ramp_to=())


def ramps_hold(system: System, sched: dict, t: int, fix: HourFix, settings) -> bool:
    """Whether ``sched`` with hour ``t`` replaced by ``fix`` keeps the ramp limits to both
    neighbouring hours (the rows of ``uc._add_ramps``, start-up and shut-down ramps
    included) and the commitment (so min up/down) is the schedule's."""
    un = system.units
    u = np.rint(np.asarray(sched["commitment"])).astype(float)
    if tuple(int(x) for x in u[t]) != fix.commitment:
        return False
    if not settings.ramps:
        return True
    p = np.asarray(sched["dispatch_mw"], dtype=float) * u
    p = p.copy()
    p[t] = fix.dispatch_mw
    pmin, pmax = np.asarray(un.pmin_mw, float), np.asarray(un.pmax_mw, float)
    ru = np.asarray(un.ramp_mw_per_h, float)
    binds = (ru > 0) & (ru < pmax)
    su = np.maximum(np.asarray(un.startup_ramp_mw, float), pmin)
    sd = np.maximum(np.asarray(un.shutdown_ramp_mw, float), pmin)
    for a in (t, t + 1):  # the steps into hour t and out of it
        if a == 0 or a >= len(u):
            continue
        v, w = np.maximum(u[a] - u[a - 1], 0), np.maximum(u[a - 1] - u[a], 0)
        up = p[a] - p[a - 1] <= ru * u[a - 1] + su * v + 1e-6
        down = p[a - 1] - p[a] <= ru * u[a] + sd * w + 1e-6
        if not (up & down | ~binds).all():
            return False
    return True


def schedulable(system: System, day: Day, settings, backend, pins: Sequence[dict],
                limit_s: float = 20.0) -> bool:
    """Whether the UC without a frequency constraint has a schedule with every hour of
    ``pins`` fixed (min up/down, ramps and the initial state across them): a pin that starts
    a unit asks the hours around it to keep that unit on.  A time-out counts as no."""
    return pinned_cost(system, day, settings, backend, pins, limit_s, mip_gap=1.0) is not None


def pinned_cost(system: System, day: Day, settings, backend, pins: Sequence[dict],
                limit_s: float = 20.0, mip_gap: float = 1e-3) -> float | None:
    """The day's cost by the UC without a frequency constraint with every hour of ``pins``
    fixed (None: no schedule found): what a start-up a pin asks for costs over the day —
    its minimum up time, start-up and the energy it displaces, not the one hour's."""
    from fscuc.milp.uc import build_uc

    cfg = settings.replace(pinned=list(pins), backoff_hz=[], bound_floor=None)
    m = backend.new_model("fscuc-pins-schedulable")
    build_uc(m, system, day, cfg)
    res = backend.optimize(m, time_limit_s=limit_s, mip_gap=mip_gap, threads=settings.threads)
    return res["objective"]

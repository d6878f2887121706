"""The closed loop: operating points from a schedule and its neighbourhood, to learn from.

A learned frequency constraint is wrong exactly where the optimiser goes: the UC pushes every
hour onto the predictor's boundary, into corners (units at Pmax, little headroom) the dataset
samples thinly.  Region-of-interest sampling (Zhang et al., IEEE Trans. Power Syst. 2022)
answers by simulating where the UC went and around it, adding those points with their true
labels, retraining and re-solving.  This module makes a round's points; the runner simulates,
stores, retrains and re-solves (one stored item per step and round).

A round's points, from the previous round's schedule:

1. every trip the schedule's criterion secures in every hour (largest-unit: with the near-tie
   rule's trips too, see :func:`fscuc.closedloop.secured_trips`);
2. ``neighbours`` perturbed copies of each hour *of interest* (a simulated nadir below
   ``limit + band_hz``, or a trip the simulator did not converge on): the same commitment
   redispatched (a random feasible dispatch of the same synchronous output, mixed with the
   scheduled one), or — a ``commitment_share`` of them — one unit switched on or off with the
   others redispatched to keep the balance; each neighbour trips what the criterion secures.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from fscuc.closedloop import schedule_points, secured_trips
from fscuc.config import Derived, Key, Many, Ref, Section, Table
from fscuc.margins import MARGIN, check_margin_params
from fscuc.types import Day, Labels, OperatingPoints, System


def _round_margin(table: Mapping[str, Any]) -> dict[str, Any] | None:
    return check_margin_params(table) if table else None


LOOP = Section("closed_loop", "The closed loop of every learned case (a case's `closed_loop = "
               "{…}` overrides single keys): re-simulate its schedule, add points where the "
               "UC went, retrain, re-solve (`fscuc/loop.py`).", (
    Key("rounds", "int", 0, "rounds at most (0: no closed loop)", range=(0, 50)),
    Key("neighbours", "int", 8, "perturbed copies of each hour of interest (a nadir below "
        "`limit + band_hz`)", range=(0, 1000)),
    Key("band_hz", "num", 0.2, "an hour is of interest when its nadir is below the limit plus "
        "this (Hz)", range=(0.0, 5.0)),
    Key("commitment_share", "num", 0.25, "share of the neighbours with one unit switched on or "
        "off (the others redispatched)", range=(0.0, 1.0)),
    Key("weight", "int", 1, "the added points count this many times in training",
        range=(1, 100)),
    # calibrated in sample on the points added so far (the model's own over-prediction where
    # the optimiser went): the previous models' out-of-sample errors gave 0.09-5 Hz margins
    # that left the MILP without a secure schedule (session-7 note)
    Key("margin", Table(MARGIN, _round_margin), None, "a margin for every round's model "
        "instead of the predictor's own, calibrated on the closed-loop points added so far",
        optional=True),
    # iterative back-off (Roald & Andersson, IEEE TPWRS 2018): the learned constraint stays,
    # each hour the re-simulation finds insecure has its bound raised by the shortfall
    Key("backoff", "bool", False, "raise each violating hour's bound by its simulated "
        "shortfall plus `backoff_step_hz` for the next round's solve (`[uc] backoff_hz`), "
        "accumulated over the rounds"),
    Key("backoff_step_hz", "num", 0.01, "added to a violating (or unchecked) hour's "
        "shortfall (Hz)", range=(0.0, 1.0)),
    # a loop simulated by a faster, less exact simulator than the one the schedule must pass
    # (swing for ANDES: +0.013 Hz bias on the quick study's schedule hours, session 10)
    Key("target_margin_hz", "num", 0.0, "the loop's check and back-off count a trip as "
        "violated below the limit plus this (Hz); the validations keep the limit",
        range=(0.0, 1.0)),
    # the network's error where the UC goes decides the last violations; a back-off asks the
    # network for more and can push the hour somewhere worse (quick day, hour 18 shed 453 MW)
    Key("pin", "bool", False, "redispatch each violating hour by simulation (its commitment "
        "kept; the loop's simulator guides, every check simulator verifies; "
        "`fscuc/redispatch.py`) and pin the secure point found in this and every later "
        "round's solve; an hour it cannot secure is left to the back-off"),
    # quick day, 2 rounds to 0 / 0 violation hours (swing / ANDES): commitment kept
    # +4.46 %, with up to 3 units tried +6.07 % (each start-up is paid in its hour)
    Key("pin_units", "int", 0, "with `pin`: offline units the search may start in an hour "
        "no dispatch of its commitment secures (units this round's fixes started first, then "
        "this many, the cheapest for the hour first; of the secure ones the one whose pin "
        "costs the day least, by the UC without a frequency constraint; 0: the commitment "
        "is kept)", range=(0, 100)),
    Key("retrain", "bool", True, "retrain the predictor on the added points each round "
        "(false: keep the case's model, with `backoff` the bounds alone move)"),
    Key("simulator", Ref("simulator"), Derived("the dataset's simulator",
                                               lambda v: v["simulator"]),
        "labels the added points (read only when there are rounds)"),
    # a schedule the loop calls secure by swing alone had 3 ANDES violation hours (49.182 Hz
    # at the worst) in the quick study (session 15): the loop labels with the fast simulator
    # the model was trained on and stops only when the full-order one agrees
    Key("check_simulators", Many(Ref("simulator")), None,
        "re-simulate every round's schedule besides the loop's `simulator` (e.g. "
        "`[\"andes\"]`; default: the `[validation] simulators`): a trip violates when any of "
        "them finds it below the target or did not converge, the back-off takes the largest "
        "shortfall and a pinned hour must satisfy every one; the added points keep the loop "
        "simulator's labels (`[\"swing\"]`, the loop's own: no other check)",
        optional=True),
))
KEYS = LOOP.names
#: Keys the study loader resolves (component references, defaults from other sections).
RESOLVED = ("simulator", "check_simulators")

#: Point kinds stored in ``loop_points.kind``.
KINDS = ("schedule", "redispatch", "commitment")


def check_loop_params(params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Normalise a ``[closed_loop]`` table (``simulator`` is resolved by the study loader)."""
    return LOOP.read(params, only=[k for k in KEYS if k not in RESOLVED])


def _shift(p: np.ndarray, on: np.ndarray, pmin: np.ndarray, pmax: np.ndarray, delta: float
           ) -> tuple[np.ndarray, float]:
    """``p`` with ``delta`` MW added over the online units in proportion to their room
    (headroom to add, footroom to take), overflow passed on; and what could not be placed."""
    p = p.copy()
    left = float(delta)
    for _ in range(len(p) + 1):
        if abs(left) <= 1e-9:
            break
        room = np.where(on, (pmax - p) if left > 0 else (p - pmin), 0.0)
        room = np.maximum(room, 0.0)
        total = room.sum()
        if total <= 1e-9:
            break
        step = np.minimum(room, room / total * abs(left))
        p = p + np.sign(left) * step
        left -= np.sign(left) * step.sum()
    return p, left


def _redispatch(p: np.ndarray, on: np.ndarray, pmin: np.ndarray, pmax: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
    """A random feasible dispatch of the same units and output, mixed with ``p``."""
    from fscuc.system.sampler import random_fill

    pmin_on = np.where(on, pmin, 0.0)
    w = rng.uniform(size=len(p)) ** 2  # uneven splits: some units near a limit
    head = np.where(on, pmax - pmin, 0.0)
    q = pmin_on + random_fill(head[None], np.array([p[on].sum() - pmin_on.sum()]), w[None])[0]
    alpha = rng.uniform(0.1, 1.0)
    return np.where(on, (1.0 - alpha) * p + alpha * q, 0.0)


def _switch(u: np.ndarray, p: np.ndarray, pmin: np.ndarray, pmax: np.ndarray,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
    """One unit switched on (at a random output) or off, the others redispatched to keep the
    synchronous output; None when no switch keeps the point feasible."""
    on = u > 0
    total = p[on].sum()
    options = []
    for g in range(len(u)):
        if on[g]:
            rest = on.copy()
            rest[g] = False
            if rest.any() and pmax[rest].sum() >= total - 1e-6 and pmin[rest].sum() <= total:
                options.append(g)
        elif pmin[on].sum() + pmin[g] <= total:
            options.append(g)
    if not options:
        return None
    g = int(rng.choice(options))
    u2, p2 = u.copy(), p.copy()
    if on[g]:
        u2[g], p2[g] = 0, 0.0
        p2, left = _shift(p2, u2 > 0, pmin, pmax, p[g])
    else:
        u2[g] = 1
        room = min(pmax[g], total - pmin[on].sum()) - pmin[g]
        p2[g] = pmin[g] + rng.uniform(0.0, 1.0) * max(room, 0.0)
        p2, left = _shift(p2, on, pmin, pmax, -p2[g])
        p2[g] -= left  # what the others could not give back, the new unit does not produce
        left = 0.0
    if abs(left) > 1e-6 or p2[g] < (pmin[g] - 1e-9 if u2[g] else -1e-9):
        return None
    return u2, np.where(u2 > 0, np.clip(p2, pmin, pmax), 0.0)


def next_backoff(prev_hz: np.ndarray, hour: np.ndarray, nadir_hz: np.ndarray,
                 converged: np.ndarray, limit_hz: float, step_hz: float,
                 predicted_hz: np.ndarray | None = None, bound_hz: float | None = None
                 ) -> np.ndarray:
    """Round k+1's per-hour back-off from round k's and its re-simulated schedule's trips
    (``hour``, nadir, converged, and the schedule's model's ``predicted_hz`` with its
    ``bound_hz``).  A violating trip asks for a prediction above the one that misled the
    solve by its shortfall plus ``step_hz`` (the error taken as locally constant): the hour's
    back-off becomes at least ``predicted - bound + (limit - nadir) + step``, and at least
    its own plus the shortfall plus the step; an hour with an unconverged trip gains
    ``step_hz``.  Never decreases, so the loop cannot go back to a schedule it saw violate."""
    out = np.array(prev_hz, dtype=np.float64, copy=True)
    nad = np.asarray(nadir_hz, dtype=np.float64)
    ok = np.asarray(converged, dtype=bool) & np.isfinite(nad)
    hour = np.asarray(hour, dtype=np.int64)
    short = np.where(ok, limit_hz - nad, -np.inf)
    for t in np.unique(hour):
        mine = hour == t
        bad = mine & ok & (short > 0)
        if bad.any():
            need = out[t] + short[bad].max() + step_hz
            if predicted_hz is not None and bound_hz is not None:
                pred = np.asarray(predicted_hz, dtype=np.float64)[bad]
                need = max(need, float(np.max(pred - bound_hz + short[bad])) + step_hz)
            out[t] = need
        elif not ok[mine].all():
            out[t] += step_hz
    return out


def worst_of(nadirs: list[np.ndarray], converged: list[np.ndarray]
             ) -> tuple[np.ndarray, np.ndarray]:
    """Trip by trip over several simulators' results on the same points: the lowest nadir of
    those that converged (NaN if none did), and converged only when every one did (a trip
    one simulator cannot settle is not called secure by the others)."""
    ok = [np.asarray(c, dtype=bool) & np.isfinite(n) for n, c in zip(nadirs, converged)]
    nad = np.vstack([np.where(o, n, np.inf) for n, o in zip(nadirs, ok)]).min(axis=0)
    return np.where(np.isfinite(nad), nad, np.nan), np.logical_and.reduce(ok)


def worst_labels(parts: list[Labels]) -> Labels:
    """:func:`worst_of` on Labels; fields other than the nadir and ``converged`` are the
    first simulator's."""
    if len(parts) == 1:
        return parts[0]
    nad, conv = worst_of([p.nadir_hz for p in parts], [p.converged for p in parts])
    return dataclasses.replace(parts[0], nadir_hz=nad, converged=conv)


def hours_of_interest(hour: np.ndarray, labels: Labels, limit_hz: float, band_hz: float,
                      n_hours: int) -> np.ndarray:
    """Hours with a simulated nadir below ``limit + band_hz`` or an unconverged trip."""
    ok = np.asarray(labels.converged, dtype=bool) & np.isfinite(labels.nadir_hz)
    near = ~ok | (np.where(ok, labels.nadir_hz, -np.inf) < limit_hz + band_hz)
    return np.flatnonzero(np.bincount(hour[near], minlength=n_hours) > 0)


def neighbour_points(system: System, base: OperatingPoints, hours: np.ndarray, n: int,
                     commitment_share: float, criterion: str, tie_mw: float,
                     rng: np.random.Generator) -> tuple[OperatingPoints, np.ndarray, np.ndarray]:
    """``n`` perturbed copies of each of ``hours`` (rows of ``base``: one per hour), each with
    the trips the criterion secures.  Returns ``(points, hour, kind)``; ``kind`` indexes
    :data:`KINDS`."""
    units = system.units
    us, ps, ws, hs, ks = [], [], [], [], []
    for t in hours:
        u, p = base.commitment[t], base.dispatch_mw[t]
        for _ in range(n):
            kind = 2 if rng.uniform() < commitment_share else 1
            moved = _switch(u, p, units.pmin_mw, units.pmax_mw, rng) if kind == 2 else None
            if moved is None:
                kind = 1
                moved = u, _redispatch(p, u > 0, units.pmin_mw, units.pmax_mw, rng)
            us.append(moved[0])
            ps.append(moved[1])
            ws.append(base.wind_mw[t])
            hs.append(t)
            ks.append(kind)
    g, n_w = units.count, len(system.wind.name)
    if not us:
        return (OperatingPoints(np.zeros((0, g), np.int8), np.zeros((0, g)),
                                np.zeros((0, n_w)), np.zeros(0), np.zeros(0, np.int64),
                                np.zeros(0, np.int64)),
                np.zeros(0, np.int64), np.zeros(0, np.int64))
    u, p, w = np.asarray(us, dtype=np.int8), np.asarray(ps), np.asarray(ws)
    # the load is what the units and the scheduled wind supply (shedding kept as scheduled)
    load = p.sum(axis=1) + w.sum(axis=1)
    rows, trips = secured_trips(u, p, criterion, tie_mw if criterion == "largest-unit" else None)
    pts = OperatingPoints(u[rows], p[rows], w[rows], load[rows], trips, rows)
    return pts, np.asarray(hs)[rows], np.asarray(ks)[rows]


def schedule_base(system: System, day: Day, sched: tuple, criterion: str, tie_mw: float
                  ) -> tuple[np.ndarray, OperatingPoints, OperatingPoints]:
    """The schedule's trips ``(hour, points)`` and its one point per hour (for neighbours)."""
    hour, points = schedule_points(system, day, *sched, criterion=criterion, tie_mw=tie_mw)
    per_hour_rows = np.array([np.flatnonzero(hour == t)[0] for t in range(day.hours)])
    base = OperatingPoints(points.commitment[per_hour_rows], points.dispatch_mw[per_hour_rows],
                           points.wind_mw[per_hour_rows], points.load_mw[per_hour_rows],
                           points.tripped[per_hour_rows], None)
    return hour, points, base


def concat_points(parts: list[OperatingPoints]) -> OperatingPoints:
    return OperatingPoints(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                             ("commitment", "dispatch_mw", "wind_mw", "load_mw", "tripped")),
                           np.concatenate([np.asarray(p.group if p.group is not None else
                                                      np.arange(len(p))) for p in parts]))


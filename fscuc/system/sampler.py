"""Pre-contingency operating points for the dataset, and the checks simulators rely on.

``sample_operating_points`` draws, per sample (all vectorised, seeded):

1. the system load, uniform in ``load_mw`` (default 3-7 GW, the paper's range), and the
   available wind per farm, uniform in ``[0, wind_max_mw]``;
2. the synchronous share: wind is curtailed so synchronous units carry at least
   ``min_sync_share`` of the load (an SNSP-style limit, default 0.3);
3. a commitment: units are added in merit order (a ``merit_share`` of the samples) or in a
   random order until the committed capacity covers the net load with a reserve drawn from
   ``reserve_share`` (default [0, 0.5]); ``headroom_rule = "n-1"`` keeps adding units until the
   capacity without the largest committed unit still covers the net load (so the lost power can
   be picked up at all), ``"mixed"`` does so for a random half of the samples; each remaining unit is then added with probability ``extra_unit_prob``
   (default 0.3) so over-committed, secure points are covered too;
4. a balancing dispatch within [Pmin, Pmax] (wind is curtailed if the committed minima exceed
   the net load): merit-order filling (the same ``merit_share``, drawn independently of the
   commitment order) or a random split of the headroom;
5. ``tripped`` = :func:`fscuc.system.features.largest_unit` (eq. 3).

With the defaults on ``ieee39-wind`` and the ``swing`` simulator about half of the samples fall
below 49.2 Hz (50-55 % on 400 samples, seeds 0 and 1), so both classes are well represented.

Merit-order points are what a cost-optimal UC chooses; random ones cover the rest of the
space the UC may explore once a frequency constraint pushes it away from merit order.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fscuc.config import Key, Section
from fscuc.errors import FscucError, ParamError, number
from fscuc.system.features import largest_unit
from fscuc.types import OperatingPoints, System

HEADROOM_RULES = ("n-1", "reserve", "mixed")
CONTINGENCY_MODES = ("largest", "every-online-unit")

#: Balance tolerance for check_points: |sum(dispatch) + sum(wind) - load| (MW).
BALANCE_TOL_MW = 1e-3


def _wind_max(value: Any) -> float | list[float]:
    if isinstance(value, list):
        return [number({"wind_max_mw": v}, "wind_max_mw", lo=0.0) for v in value]
    return number({"wind_max_mw": value}, "wind_max_mw", lo=0.0)


SAMPLER = Section("dataset.sampler", "How the dataset's operating points are drawn (the "
                  "steps in `fscuc/system/sampler.py`).", (
    Key("load_mw", "interval", [3000.0, 7000.0], "system load, drawn uniformly in this range "
        "(MW; the paper's 3-7 GW)", range=(0.0, None)),
    Key("wind_max_mw", "any", None, "available wind per farm is uniform in [0, this] (MW); "
        "absent: each farm's capacity", optional=True, check=_wind_max,
        values="a number or one per farm, each >= 0"),
    Key("min_sync_share", "num", 0.3, "wind is curtailed so synchronous units carry at least "
        "this share of the load", range=(0.0, 1.0)),
    Key("reserve_share", "interval", [0.0, 0.5], "committed capacity covers the net load with "
        "a reserve drawn from this range (share of the net load)", range=(0.0, 5.0)),
    Key("merit_share", "num", 0.5, "share of the samples committed (and, independently, "
        "dispatched) in merit order; the others in random order", range=(0.0, 1.0)),
    Key("headroom_rule", HEADROOM_RULES, "n-1", "`n-1`: commit until the capacity without the "
        "largest committed unit still covers the net load; `reserve`: the reserve only; "
        "`mixed`: `n-1` for a random half"),
    Key("extra_unit_prob", "num", 0.3, "each remaining unit is then committed with this "
        "probability (over-committed, secure points)", range=(0.0, 1.0)),
))


def check_sampler_params(params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Normalise a ``[dataset.sampler]`` table (defaults filled in) or raise ``ParamError``."""
    return SAMPLER.read(params)


def merit_order(system: System) -> np.ndarray:
    """Unit indices by average cost at full output, cheapest first (ties by index)."""
    u = system.units
    avg = (u.cost_noload_per_h + u.cost_per_mwh * u.pmax_mw) / u.pmax_mw
    return np.argsort(avg, kind="stable")


def sample_operating_points(system: System, n: int, seed: int,
                            params: Mapping[str, Any] | None = None) -> OperatingPoints:
    """Draw ``n`` balanced operating points (deterministic for a given seed and params)."""
    p = check_sampler_params(params)
    units, wind = system.units, system.wind
    g, n_w = units.count, len(wind.name)
    rng = np.random.default_rng(seed)
    pmin, pmax = units.pmin_mw, units.pmax_mw
    cap_w = wind.capacity_mw
    wmax = cap_w if p["wind_max_mw"] is None else np.broadcast_to(
        np.asarray(p["wind_max_mw"], dtype=np.float64), cap_w.shape)
    if len(wmax) != n_w:
        raise ParamError("wind_max_mw", f"expected {n_w} values (one per farm)")
    wmax = np.minimum(wmax, cap_w)

    load = rng.uniform(*p["load_mw"], size=n)
    wind_avail = rng.uniform(0.0, 1.0, size=(n, n_w)) * wmax[None, :]
    reserve = rng.uniform(*p["reserve_share"], size=n)
    merit_commit = rng.uniform(size=n) < p["merit_share"]
    merit_dispatch = rng.uniform(size=n) < p["merit_share"]
    extra_draw = rng.uniform(size=(n, g)) < p["extra_unit_prob"]
    rand_order = np.argsort(rng.uniform(size=(n, g)), axis=1)
    split_w = rng.uniform(size=(n, g))

    # Synchronous units carry at least min_sync_share of the load; never more than they can.
    net = np.maximum(load - wind_avail.sum(axis=1), p["min_sync_share"] * load)
    net = np.minimum(net, pmax.sum())

    # Commitment in an order (merit or random): the shortest prefix meeting the reserve rule.
    order = np.where(merit_commit[:, None], merit_order(system)[None, :], rand_order)
    cum = np.cumsum(pmax[order], axis=1)
    need = np.minimum((1.0 + reserve) * net, pmax.sum())
    k = np.minimum((cum < need[:, None] - 1e-9).sum(axis=1) + 1, g)  # prefix length
    rows = np.arange(n)
    u = np.zeros((n, g), dtype=np.int8)
    ranks = np.empty_like(order)
    ranks[rows[:, None], order] = np.arange(g)[None, :]
    u[:] = ranks < k[:, None]
    if p["headroom_rule"] != "reserve":
        # "mixed": a random half of the samples keeps the reserve rule only, so points with
        # less headroom than the largest output (what a UC without a reserve rule chooses)
        # are covered too; drawn last, so the other rules' streams are unchanged.
        n1 = np.ones(n, dtype=bool) if p["headroom_rule"] == "n-1" else \
            rng.uniform(size=n) < 0.5
        for _ in range(g):  # add the next unit in order while the N-1 capacity falls short
            cap_on = (u * pmax).sum(axis=1)
            short = (cap_on - (u * pmax).max(axis=1) < net - 1e-9) & (k < g) & n1
            if not short.any():
                break
            k = k + short
            u[:] = ranks < k[:, None]
    u[:] = u | (extra_draw & (ranks >= k[:, None]))

    # Never commit more minimum output than the load can absorb: drop the last-added units.
    for _ in range(g):
        over = ((u * pmin).sum(axis=1) > load) & (u.sum(axis=1) > 1)
        if not over.any():
            break
        last = np.argmax(np.where(u > 0, ranks, -1), axis=1)
        u[rows[over], last[over]] = 0

    # Synchronous output: the net target, within the committed range (curtailing wind).
    lo_on, hi_on = (u * pmin).sum(axis=1), (u * pmax).sum(axis=1)
    sync = np.clip(net, lo_on, np.minimum(hi_on, load))
    avail_total = wind_avail.sum(axis=1)
    wind_used = load - sync
    scale = np.divide(wind_used, avail_total, out=np.zeros(n), where=avail_total > 0)
    wind_mw = wind_avail * np.minimum(scale, 1.0)[:, None]
    # Load not reachable by wind + units (only if every unit is at Pmax) is absorbed by sync.
    sync = load - wind_mw.sum(axis=1)
    sync = np.clip(sync, lo_on, hi_on)

    dispatch = _dispatch(u, pmin, pmax, sync, merit_dispatch, merit_order(system), split_w)
    load_out = dispatch.sum(axis=1) + wind_mw.sum(axis=1)  # exact balance by construction
    tripped = largest_unit(u, dispatch)
    return OperatingPoints(commitment=u, dispatch_mw=dispatch, wind_mw=wind_mw,
                           load_mw=load_out, tripped=tripped)


def _dispatch(u: np.ndarray, pmin: np.ndarray, pmax: np.ndarray, total: np.ndarray,
              merit: np.ndarray, merit_idx: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Split ``total`` over online units within [Pmin, Pmax]: merit-order fill or random."""
    base = u * pmin[None, :]
    head = u * (pmax - pmin)[None, :]
    rest = np.maximum(total - base.sum(axis=1), 0.0)
    out = base.copy()
    # Merit order: fill headroom cheapest first.
    h_sorted = head[:, merit_idx]
    before = np.cumsum(h_sorted, axis=1) - h_sorted
    fill = np.clip(rest[:, None] - before, 0.0, h_sorted)
    merit_add = np.zeros_like(head)
    merit_add[:, merit_idx] = fill
    out += np.where(merit[:, None], merit_add, random_fill(head, rest, weights))
    return out * u


def random_fill(head: np.ndarray, amount: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``amount`` (MW per row) split over each row's ``head``room in proportion to
    ``weights · head``, what overflows a unit's headroom passed on to the others."""
    g = head.shape[1]
    rand_add = np.zeros_like(head)
    left = np.array(amount, dtype=np.float64)
    w = weights * head
    for _ in range(g + 1):
        room = head - rand_add
        wr = np.where(room > 1e-12, w, 0.0)
        s = wr.sum(axis=1)
        share = np.divide(wr, s[:, None], out=np.zeros_like(wr), where=s[:, None] > 0)
        add = np.minimum(share * left[:, None], room)
        rand_add += add
        left = left - add.sum(axis=1)
        if np.all(left <= 1e-9):
            break
    return rand_add


def expand_contingencies(points: OperatingPoints, mode: str) -> OperatingPoints:
    """``largest``: the points as they are; ``every-online-unit``: one sample per online unit
    of each point (``group`` = index of the source point, ``tripped`` = that unit)."""
    if mode not in CONTINGENCY_MODES:
        raise ParamError("contingencies", f"{mode!r} is not allowed; allowed: "
                                          f"{', '.join(CONTINGENCY_MODES)}")
    if mode == "largest":
        return points
    src, unit = np.nonzero(np.asarray(points.commitment) > 0)  # row-major: grouped by point
    return OperatingPoints(
        commitment=points.commitment[src], dispatch_mw=points.dispatch_mw[src],
        wind_mw=points.wind_mw[src], load_mw=points.load_mw[src],
        tripped=unit.astype(np.int64), group=src.astype(np.int64))


def check_points(system: System, points: OperatingPoints, tol_mw: float = BALANCE_TOL_MW
                 ) -> None:
    """Raise FscucError (one line) if any point is not a valid pre-contingency state.

    ``tripped[i] = -1`` means no event (allowed: the response must be flat).
    """
    g, n_w = system.units.count, len(system.wind.name)
    u, p = np.asarray(points.commitment), np.asarray(points.dispatch_mw)
    w, load, trip = np.asarray(points.wind_mw), np.asarray(points.load_mw), \
        np.asarray(points.tripped)
    n = load.shape[0] if load.ndim == 1 else -1
    if n < 0:
        raise FscucError(f"operating points: load_mw must be 1-D, got shape {load.shape}")
    for name, arr, shape in (("commitment", u, (n, g)), ("dispatch_mw", p, (n, g)),
                             ("wind_mw", w, (n, n_w)), ("tripped", trip, (n,))):
        if arr.shape != shape:
            raise FscucError(f"operating points: {name} has shape {arr.shape}, expected {shape}")
    for name, arr in (("dispatch_mw", p), ("wind_mw", w), ("load_mw", load)):
        if not np.all(np.isfinite(arr)):
            i = int(np.argwhere(~np.isfinite(arr).reshape(n, -1).all(axis=1))[0, 0])
            raise FscucError(f"operating point {i}: {name} is not finite")
    if not np.all((u == 0) | (u == 1)):
        raise FscucError("operating points: commitment must be 0 or 1")
    if n == 0:
        return
    on = u > 0
    none = ~on.any(axis=1)
    if none.any():
        raise FscucError(f"operating point {int(np.argmax(none))}: no unit is online")
    eps = 1e-6
    un = system.units
    bad = on & ((p < un.pmin_mw[None] - eps) | (p > un.pmax_mw[None] + eps))
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise FscucError(f"operating point {i}: {un.name[j]} dispatch {p[i, j]:.3f} MW is outside "
                         f"[{un.pmin_mw[j]:g}, {un.pmax_mw[j]:g}] MW")
    bad = ~on & (np.abs(p) > eps)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise FscucError(f"operating point {i}: {un.name[j]} is offline but dispatched "
                         f"{p[i, j]:.3f} MW")
    bad = (w < -eps) | (w > system.wind.capacity_mw[None] + eps)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise FscucError(f"operating point {i}: wind {system.wind.name[j]} {w[i, j]:.3f} MW is "
                         f"outside [0, {system.wind.capacity_mw[j]:g}] MW")
    mismatch = p.sum(axis=1) + w.sum(axis=1) - load
    if np.any(np.abs(mismatch) > tol_mw):
        i = int(np.argmax(np.abs(mismatch)))
        raise FscucError(f"operating point {i}: generation - load = {mismatch[i]:.4f} MW "
                         f"(tolerance {tol_mw:g} MW)")
    if np.any((trip < -1) | (trip >= g)):
        i = int(np.argmax((trip < -1) | (trip >= g)))
        raise FscucError(f"operating point {i}: tripped index {trip[i]} is not a unit (0..{g - 1})"
                         " or -1")
    off = (trip >= 0) & ~on[np.arange(n), np.maximum(trip, 0)]
    if off.any():
        i = int(np.argmax(off))
        raise FscucError(f"operating point {i}: tripped unit {un.name[trip[i]]} is offline")

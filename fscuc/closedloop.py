"""Closed-loop validation: turn a committed schedule back into operating points to simulate."""
from __future__ import annotations

import numpy as np

from fscuc.system.features import largest_unit
from fscuc.system.sampler import expand_contingencies
from fscuc.types import Day, OperatingPoints, System

#: Default ``[validation] tie_mw``: an online unit within this of the hour's largest output is
#: a credible largest unit (a dispatch 0.01 MW below the largest trips just as hard), so the
#: validation trips it too.
TIE_MW = 1.0


def near_tie_trips(commitment: np.ndarray, dispatch_mw: np.ndarray, tie_mw: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(row, unit)`` of every online unit within ``tie_mw`` of its row's largest output, the
    eq. (3) largest unit first in each row (rows in order)."""
    u = np.asarray(commitment) > 0.5
    p = np.where(u, np.asarray(dispatch_mw, dtype=np.float64), -np.inf)
    top = p.max(axis=1, keepdims=True)
    first = largest_unit(u, np.where(u, p, 0.0))
    rows, units = [], []
    for t in range(u.shape[0]):
        if not u[t].any():
            continue
        near = [int(first[t])] + [g for g in np.flatnonzero(p[t] >= top[t, 0] - tie_mw)
                                  if g != first[t]]
        rows += [t] * len(near)
        units += near
    return np.asarray(rows, dtype=np.int64), np.asarray(units, dtype=np.int64)


def secured_trips(commitment: np.ndarray, dispatch_mw: np.ndarray, criterion: str,
                  tie_mw: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(row, unit)`` of every trip a criterion secures: every online unit, or the eq. (3)
    largest unit of each row with someone online (and, with ``tie_mw``, every online unit
    within it of the largest, see :func:`near_tie_trips`)."""
    u = np.asarray(commitment) > 0.5
    if criterion == "every-online-unit":
        rows, units = np.nonzero(u)
        return rows.astype(np.int64), units.astype(np.int64)
    if tie_mw is not None:
        return near_tie_trips(u, dispatch_mw, tie_mw)
    rows = np.flatnonzero(u.any(axis=1))
    return rows.astype(np.int64), largest_unit(u, np.asarray(dispatch_mw, float))[rows]


def farm_wind(day: Day, wind_used_mw: np.ndarray) -> np.ndarray:
    """Per-farm injected wind [T, W]: the stored dispatch when it is per farm, else (stores
    before per-farm wind was kept) the hour's total split in proportion to availability."""
    w = np.asarray(wind_used_mw, dtype=np.float64)
    avail = np.asarray(day.wind_mw, dtype=np.float64)
    if w.ndim == 2 and w.shape == avail.shape:
        return w
    total = avail.sum(axis=1)
    scale = np.divide(w.reshape(-1), total, out=np.zeros_like(total), where=total > 0)
    return avail * scale[:, None]


def schedule_points(system: System, day: Day, commitment: np.ndarray, dispatch_mw: np.ndarray,
                    shed_mw: np.ndarray, wind_used_mw: np.ndarray, *,
                    criterion: str = "largest-unit", tie_mw: float = TIE_MW
                    ) -> tuple[np.ndarray, OperatingPoints]:
    """The schedule's hourly operating points and the trips to simulate.

    ``largest-unit`` trips each hour's largest unit by the eq. (3) tie rule and every other
    online unit within ``tie_mw`` of it (near ties: the optimiser can leave two units a
    kilowatt apart and let the tie rule pick the one the predictor scores higher);
    ``every-online-unit`` trips each online unit in turn.  ``wind_used_mw``: per farm [T, W]
    (exactly the dispatched point) or per hour [T] (older stores: split by availability).
    Returns ``(hour, points)``.
    """
    u = (np.asarray(commitment) > 0.5).astype(np.int8)
    # Clip solver noise (1e-9 MW outside a limit) so the point passes the simulator's checks.
    units = system.units
    p = np.where(u > 0, np.clip(np.asarray(dispatch_mw, dtype=float), units.pmin_mw,
                                units.pmax_mw), 0.0)
    wind = farm_wind(day, wind_used_mw)
    load = day.load_mw - shed_mw
    hours = np.arange(day.hours, dtype=np.int64)
    if criterion == "every-online-unit":
        points = OperatingPoints(u, p, wind, load, largest_unit(u, p), hours)
        points = expand_contingencies(points, "every-online-unit")
    else:
        rows, trips = secured_trips(u, p, criterion, tie_mw)
        points = OperatingPoints(u[rows], p[rows], wind[rows], load[rows], trips, rows)
    return points.group.astype(np.int64), points

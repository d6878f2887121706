"""Closed-loop validation: turn a committed schedule back into operating points to simulate."""
from __future__ import annotations

import numpy as np

from fscuc.system.features import largest_unit
from fscuc.system.sampler import expand_contingencies
from fscuc.types import Day, OperatingPoints, System


def schedule_points(system: System, day: Day, commitment: np.ndarray, dispatch_mw: np.ndarray,
                    shed_mw: np.ndarray, wind_used_mw: np.ndarray, *,
                    criterion: str = "largest-unit") -> tuple[np.ndarray, OperatingPoints]:
    """The schedule's hourly operating points and the trips to simulate.

    ``largest-unit`` trips each hour's largest unit by the eq. (3) tie rule;
    ``every-online-unit`` trips each online unit in turn.  Returns ``(hour, points)``.
    Wind curtailment is spread over the farms in proportion to their available output.
    """
    u = (np.asarray(commitment) > 0.5).astype(np.int8)
    # Clip solver noise (1e-9 MW outside a limit) so the point passes the simulator's checks.
    units = system.units
    p = np.where(u > 0, np.clip(np.asarray(dispatch_mw, dtype=float), units.pmin_mw,
                                units.pmax_mw), 0.0)
    avail = day.wind_mw
    total = avail.sum(axis=1)
    scale = np.divide(wind_used_mw, total, out=np.zeros_like(total), where=total > 0)
    wind = avail * scale[:, None]
    load = day.load_mw - shed_mw
    points = OperatingPoints(u, p, wind, load, largest_unit(u, p),
                             np.arange(day.hours, dtype=np.int64))
    if criterion == "every-online-unit":
        points = expand_contingencies(points, "every-online-unit")
    hour = points.group.astype(np.int64)
    return hour, points

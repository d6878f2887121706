"""The UC horizon: hourly load and available wind per farm, from a study's ``[uc.day]`` table.

Built-in shapes (both SYNTHETIC, typical shapes written for this tool, not measured data):

* ``LOAD_SHAPE``: a typical weekday profile of a winter-peaking system -- night trough at
  04:00, morning ramp, midday plateau, evening peak at 19:00.  It is rescaled so its minimum
  and maximum are ``load_min_mw`` and ``load_max_mw`` (default 3000 and 7000 MW, the paper's
  "total active load ... between 3 GW and 7 GW").
* Wind: per farm ``cf * capacity * (1 + 0.6 cos(2 pi (h - peak_f) / 24))`` clipped to
  ``[0, capacity]`` -- a diurnal shape, stronger at night, whose peak hour differs by farm
  (``WIND_PEAK_HOUR``, cycled for more than four farms) so the farms are not in lockstep.  The
  mean over the day is ``wind_capacity_factor * capacity`` (default 0.35) unless clipped.

Explicit data replace either shape: ``load_mw = [..T values..]``; ``wind_mw`` as one list of T
values per farm (``[[farm 1 ..], [farm 2 ..], ..]``) or one row of W values per hour.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fscuc.errors import ParamError, check_keys, number
from fscuc.types import Day, System

#: Synthetic normalised daily load shape, hour 1 (00:00-01:00) .. hour 24.
LOAD_SHAPE = np.array([
    0.62, 0.58, 0.56, 0.55, 0.56, 0.60, 0.70, 0.80, 0.87, 0.90, 0.92, 0.93,
    0.92, 0.91, 0.90, 0.90, 0.93, 0.98, 1.00, 0.98, 0.93, 0.85, 0.76, 0.68,
])
#: Hour of the daily wind maximum for farms 1, 2, 3, 4 (synthetic; cycled beyond four).
WIND_PEAK_HOUR = (2.0, 5.0, 23.0, 8.0)
WIND_SWING = 0.6

DAY_KEYS = ("name", "hours", "load_min_mw", "load_max_mw", "load_mw", "wind_capacity_factor",
            "wind_mw")


def check_day_params(params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Normalise a ``[uc.day]`` table (defaults filled in) or raise ``ParamError``."""
    params = dict(params or {})
    check_keys(params, DAY_KEYS)
    out: dict[str, Any] = {"name": params.get("name", "day")}
    if not isinstance(out["name"], str):
        raise ParamError("name", f"expected a string, got {out['name']!r}")
    explicit_load = params.get("load_mw")
    if explicit_load is not None:
        load = _float_list(explicit_load, "load_mw")
        if len(load) == 0 or any(v < 0 for v in load):
            raise ParamError("load_mw", "expected a non-empty list of loads >= 0 (MW)")
        hours = len(load)
        if "hours" in params and number(params, "hours", integer=True) != hours:
            raise ParamError("hours", f"is {params['hours']} but load_mw has {hours} values")
        out["load_mw"] = load
    else:
        hours = number(params, "hours", 24, lo=1, hi=24, integer=True)
        lo = number(params, "load_min_mw", 3000.0, lo=0.0)
        hi = number(params, "load_max_mw", 7000.0, lo=0.0)
        if lo > hi:
            raise ParamError("load_min_mw", f"{lo} > load_max_mw {hi}")
        out.update(load_min_mw=lo, load_max_mw=hi, load_mw=None)
    out["hours"] = hours
    out["wind_capacity_factor"] = number(params, "wind_capacity_factor", 0.35, lo=0.0, hi=1.0)
    wind = params.get("wind_mw")
    if wind is not None:
        if not isinstance(wind, list) or not all(isinstance(r, list) for r in wind):
            raise ParamError("wind_mw", "expected a list of lists (one list of hourly MW per farm)")
        rows = [_float_list(r, "wind_mw") for r in wind]
        if len({len(r) for r in rows}) != 1:
            raise ParamError("wind_mw", "all lists must have the same length")
        if any(v < 0 for r in rows for v in r):
            raise ParamError("wind_mw", "wind must be >= 0 MW")
        out["wind_mw"] = rows
    else:
        out["wind_mw"] = None
    return out


def _float_list(value: Any, key: str) -> list[float]:
    if not isinstance(value, list):
        raise ParamError(key, f"expected a list of numbers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise ParamError(key, f"expected numbers, got {v!r}")
    return [float(v) for v in value]


def make_day(system: System, params: Mapping[str, Any] | None = None) -> Day:
    """The UC horizon for ``system`` from a ``[uc.day]`` table (deterministic)."""
    p = check_day_params(params)
    hours = p["hours"]
    if p["load_mw"] is not None:
        load = np.asarray(p["load_mw"], dtype=np.float64)
    else:
        shape = LOAD_SHAPE[:hours]
        span = LOAD_SHAPE.max() - LOAD_SHAPE.min()
        load = p["load_min_mw"] + (shape - LOAD_SHAPE.min()) / span * (
            p["load_max_mw"] - p["load_min_mw"])
    cap = system.wind.capacity_mw
    n_w = len(cap)
    if p["wind_mw"] is not None:
        w = np.asarray(p["wind_mw"], dtype=np.float64)
        if w.shape == (n_w, hours):
            w = w.T
        elif w.shape != (hours, n_w):
            raise ParamError("wind_mw", f"expected {n_w} lists of {hours} values (one per farm) "
                                        f"or {hours} rows of {n_w}; got shape {list(w.shape)}")
        if np.any(w > cap[None, :] + 1e-9):
            raise ParamError("wind_mw", f"exceeds farm capacity {cap.tolist()} MW")
    else:
        h = np.arange(1, hours + 1, dtype=np.float64)[:, None]
        peak = np.array([WIND_PEAK_HOUR[i % len(WIND_PEAK_HOUR)] for i in range(n_w)])[None, :]
        w = p["wind_capacity_factor"] * cap[None, :] * (
            1.0 + WIND_SWING * np.cos(2.0 * np.pi * (h - peak) / 24.0))
        w = np.clip(w, 0.0, cap[None, :])
    return Day(load_mw=load, wind_mw=np.ascontiguousarray(w), name=p["name"])

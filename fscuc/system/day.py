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

from fscuc.config import Key, Section
from fscuc.errors import ParamError, number
from fscuc.types import Day, System

#: Synthetic normalised daily load shape, hour 1 (00:00-01:00) .. hour 24.
LOAD_SHAPE = np.array([
    0.62, 0.58, 0.56, 0.55, 0.56, 0.60, 0.70, 0.80, 0.87, 0.90, 0.92, 0.93,
    0.92, 0.91, 0.90, 0.90, 0.93, 0.98, 1.00, 0.98, 0.93, 0.85, 0.76, 0.68,
])
#: Hour of the daily wind maximum for farms 1, 2, 3, 4 (synthetic; cycled beyond four).
WIND_PEAK_HOUR = (2.0, 5.0, 23.0, 8.0)
WIND_SWING = 0.6



def _float_list(value: Any, key: str) -> list[float]:
    if not isinstance(value, list):
        raise ParamError(key, f"expected a list of numbers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise ParamError(key, f"expected numbers, got {v!r}")
    return [float(v) for v in value]


def _load(value: Any) -> list[float]:
    load = _float_list(value, "load_mw")
    if len(load) == 0 or any(v < 0 for v in load):
        raise ParamError("load_mw", "expected a non-empty list of loads >= 0 (MW)")
    return load


def _wind(value: Any) -> list[list[float]]:
    if not isinstance(value, list) or not all(isinstance(r, list) for r in value):
        raise ParamError("wind_mw", "expected a list of lists (one list of hourly MW per farm)")
    rows = [_float_list(r, "wind_mw") for r in value]
    if len({len(r) for r in rows}) != 1:
        raise ParamError("wind_mw", "all lists must have the same length")
    if any(v < 0 for r in rows for v in r):
        raise ParamError("wind_mw", "wind must be >= 0 MW")
    return rows


DAY = Section("uc.day", "The UC horizon: the built-in synthetic load and wind shapes "
              "(`fscuc/system/day.py`), or explicit hourly data.", (
    Key("name", "str", "day", "the day's label"),
    Key("load_mw", "any", None, "explicit hourly load (MW), replacing the built-in shape: its "
        "length is the horizon", optional=True, check=_load,
        values="a non-empty list of numbers >= 0"),
    Key("hours", "int", 24, "hours of the built-in shape (with `load_mw`: must equal its "
        "length)", range=(1, 24)),
    Key("load_min_mw", "num", 3000.0, "the built-in load shape's minimum (MW)",
        range=(0.0, None)),
    Key("load_max_mw", "num", 7000.0, "the built-in load shape's maximum (MW)",
        range=(0.0, None)),
    Key("wind_capacity_factor", "num", 0.35, "mean of the built-in diurnal wind shape, as a "
        "share of each farm's capacity", range=(0.0, 1.0)),
    Key("wind_mw", "any", None, "explicit available wind (MW): one list of hourly values per "
        "farm, or one row of farm values per hour", optional=True, check=_wind,
        values="a list of equal-length lists of numbers >= 0"),
))
#: Keys of the built-in load shape, not read when ``load_mw`` is given.
SHAPE_KEYS = ("hours", "load_min_mw", "load_max_mw")


def check_day_params(params: Mapping[str, Any] | None) -> dict[str, Any]:
    """Normalise a ``[uc.day]`` table (defaults filled in) or raise ``ParamError``."""
    params = dict(params or {})
    explicit = params.get("load_mw") is not None
    out = DAY.read(params, only=[k for k in DAY.names if not (explicit and k in SHAPE_KEYS)])
    if explicit:
        out["hours"] = hours = len(out["load_mw"])
        if "hours" in params and number(params, "hours", integer=True) != hours:
            raise ParamError("hours", f"is {params['hours']} but load_mw has {hours} values")
    elif out["load_min_mw"] > out["load_max_mw"]:
        raise ParamError("load_min_mw", f"{out['load_min_mw']} > load_max_mw "
                                        f"{out['load_max_mw']}")
    return out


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

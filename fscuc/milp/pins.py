"""Pinned hours: an hour whose commitment and dispatch are fixed to a simulator-verified point.

A closed loop that redispatches an insecure hour by simulation (:mod:`fscuc.redispatch`)
pins that hour in the next solve: its commitment, every unit's output, every farm's wind and
the shed load are fixed (``[uc] pinned``), and the learned constraint there is replaced by
the simulation that verified the point.  In the MILP a pin is variable bounds set where the
UC is built (:func:`apply_pins`, so every model of every path honours it) and the hour's
bound lowered to the network's own prediction at the pinned point (:func:`pinned_bounds`):
the point then meets the hour's learned constraint and nothing else is left to choose.
Anything computed without the bounds (a relaxation) stays a valid bound.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from fscuc.errors import ParamError

#: The pinned point's smallest prediction minus this is the hour's bound: above the MILP's
#: feasibility tolerances (1e-6 Hz) so the fixed point is never cut off by rounding.
PIN_SLACK = 1e-4
#: How far a solution may sit from its pins before the solve reports an error (MW).
PIN_TOL_MW = 1e-4

VALUES = ("a list of tables {hour = h, commitment = [0/1 per unit], dispatch_mw = [MW per "
          "unit], wind_mw = [MW per farm], shed_mw = MW}, one per hour at most")
_FIELDS = ("hour", "commitment", "dispatch_mw", "wind_mw", "shed_mw")


@dataclasses.dataclass(frozen=True)
class Pin:
    """One pinned hour (lengths are checked against the system when the UC is built)."""

    hour: int
    commitment: tuple[int, ...]
    dispatch_mw: tuple[float, ...]
    wind_mw: tuple[float, ...]
    shed_mw: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"hour": self.hour, "commitment": list(self.commitment),
                "dispatch_mw": list(self.dispatch_mw), "wind_mw": list(self.wind_mw),
                "shed_mw": self.shed_mw}


def _numbers(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
        for x in v)


def check_pins(value: Any) -> list[dict[str, Any]]:
    """``[uc] pinned`` checked and normalised (sorted by hour); raises ParamError."""
    if not isinstance(value, (list, tuple)):
        raise ParamError("pinned", f"expected {VALUES}, got {value!r}")
    out, seen = [], set()
    for i, pin in enumerate(value):
        key = f"pinned[{i + 1}]"
        if not isinstance(pin, Mapping):
            raise ParamError(key, f"expected a table {{hour = …, …}}, got {pin!r}")
        unknown = sorted(set(pin) - set(_FIELDS))
        if unknown:
            raise ParamError(f"{key}.{unknown[0]}", f"unknown key; allowed: {', '.join(_FIELDS)}")
        hour = pin.get("hour")
        if not isinstance(hour, int) or isinstance(hour, bool) or hour < 0:
            raise ParamError(f"{key}.hour", f"expected an hour >= 0, got {hour!r}")
        if hour in seen:
            raise ParamError(f"{key}.hour", f"hour {hour} is pinned twice")
        seen.add(hour)
        u = pin.get("commitment")
        if not isinstance(u, (list, tuple)) or not u or any(x not in (0, 1) or
                                                            isinstance(x, bool) for x in u):
            raise ParamError(f"{key}.commitment", f"expected a list of 0/1, got {u!r}")
        for name in ("dispatch_mw", "wind_mw"):
            v = pin.get(name)
            if not _numbers(v) or any(x < 0 for x in v):
                raise ParamError(f"{key}.{name}", f"expected a list of numbers >= 0, got {v!r}")
        if len(pin["dispatch_mw"]) != len(u):
            raise ParamError(f"{key}.dispatch_mw", f"{len(pin['dispatch_mw'])} values for "
                                                   f"{len(u)} units (commitment)")
        shed = pin.get("shed_mw", 0.0)
        if not _numbers([shed]) or shed < 0:
            raise ParamError(f"{key}.shed_mw", f"expected a number >= 0, got {shed!r}")
        out.append({"hour": hour, "commitment": [int(x) for x in u],
                    "dispatch_mw": [float(x) for x in pin["dispatch_mw"]],
                    "wind_mw": [float(x) for x in pin["wind_mw"]], "shed_mw": float(shed)})
    return sorted(out, key=lambda p: p["hour"])


def pins_of(values: Sequence[Mapping[str, Any]]) -> tuple[Pin, ...]:
    return tuple(Pin(int(p["hour"]), tuple(int(x) for x in p["commitment"]),
                     tuple(float(x) for x in p["dispatch_mw"]),
                     tuple(float(x) for x in p["wind_mw"]), float(p.get("shed_mw", 0.0)))
                 for p in values)


def fit_problem(pins: Sequence[Pin], system, day) -> str | None:
    """Why the pins do not fit the system and day (lengths, hours, unit limits), or None."""
    un, W = system.units, len(system.wind.name)
    for i, pin in enumerate(pins):
        at = f"pinned[{i + 1}]"
        if pin.hour >= day.hours:
            return f"{at}.hour: {pin.hour} is beyond the day's {day.hours} hours"
        if len(pin.commitment) != un.count:
            return f"{at}.commitment: {len(pin.commitment)} values for {un.count} units"
        if len(pin.wind_mw) != W:
            return f"{at}.wind_mw: {len(pin.wind_mw)} values for {W} wind farms"
        for g, (u, p) in enumerate(zip(pin.commitment, pin.dispatch_mw)):
            lo, hi = (un.pmin_mw[g], un.pmax_mw[g]) if u else (0.0, 0.0)
            if not lo - PIN_TOL_MW <= p <= hi + PIN_TOL_MW:
                return (f"{at}.dispatch_mw: {un.name[g]} at {p:.3f} MW is outside "
                        f"[{lo:g}, {hi:g}] MW")
    return None


def apply_pins(uc) -> None:
    """Fix every pinned hour's variables in a built UC (``uc.settings.pinned``)."""
    pins = uc.settings.pinned
    if not pins:
        return
    why = fit_problem(pins, uc.system, uc.day)
    if why:
        raise ParamError("pinned", why)
    for pin in pins:
        t = pin.hour
        want = np.where(np.asarray(pin.commitment) > 0, 1, -1)
        clash = np.flatnonzero((uc.forced[t] != 0) & (uc.forced[t] != want))
        if len(clash):
            g = int(clash[0])
            raise ParamError("pinned", f"hour {t}: {uc.system.units.name[g]} is "
                                       f"{'on' if want[g] < 0 else 'off'} by the initial state "
                                       f"(min up/down), the pin has it "
                                       f"{'off' if want[g] < 0 else 'on'}")
        # forced, as the initial state's: heuristics that switch units on leave these alone
        uc.forced[t] = want
        for g, (u, p) in enumerate(zip(pin.commitment, pin.dispatch_mw)):
            uc.u[t][g].lb = uc.u[t][g].ub = float(u)
            uc.p[t][g].lb = uc.p[t][g].ub = float(p) if u else 0.0
        for k, w in enumerate(pin.wind_mw):
            var = uc.wind[t][k]
            if w > var.ub + PIN_TOL_MW:
                raise ParamError("pinned", f"hour {t}: wind farm {k + 1} at {w:.3f} MW is "
                                           f"above its {var.ub:.3f} MW available")
            var.lb = var.ub = min(float(w), var.ub)
        shed = uc.shed[t]
        if shed is not None:
            shed.lb = shed.ub = pin.shed_mw
        elif pin.shed_mw > PIN_TOL_MW:
            raise ParamError("pinned", f"hour {t} sheds {pin.shed_mw:g} MW; shedding = false")


def pinned_bounds(net, system, day, pins: Sequence[Pin], bound_t: np.ndarray) -> np.ndarray:
    """``bound_t`` with every pinned hour's entry lowered to the network's smallest
    prediction over the pinned point's trips (every online unit, or unit 0's empty slot)
    minus :data:`PIN_SLACK`: the fixed point meets the hour's constraint, which then
    constrains nothing."""
    if not pins:
        return bound_t
    from fscuc.milp.trips import trip_outputs

    out = np.array(bound_t, dtype=np.float64, copy=True)
    sched = {"commitment": np.zeros((day.hours, system.units.count), np.int8),
             "dispatch_mw": np.zeros((day.hours, system.units.count)),
             "wind_used_mw": np.zeros((day.hours, len(system.wind.name)))}
    pairs = []
    for pin in pins:
        sched["commitment"][pin.hour] = pin.commitment
        sched["dispatch_mw"][pin.hour] = pin.dispatch_mw
        sched["wind_used_mw"][pin.hour] = pin.wind_mw
        on = [g for g, u in enumerate(pin.commitment) if u]
        pairs += [(pin.hour, g) for g in (on or [0])]
    y = trip_outputs(net, system, day, sched, pairs)
    for (t, _), v in zip(pairs, y):
        out[t] = min(out[t], float(v) - PIN_SLACK)
    return out


def off_pins(sched: Mapping[str, np.ndarray], pins: Sequence[Pin]) -> str | None:
    """Where a solution leaves its pins (more than :data:`PIN_TOL_MW`), or None."""
    for pin in pins:
        t = pin.hour
        u = np.rint(np.asarray(sched["commitment"])[t]).astype(int)
        p = np.asarray(sched["dispatch_mw"])[t]
        if (u != np.asarray(pin.commitment)).any() or \
                np.abs(p - np.asarray(pin.dispatch_mw)).max() > PIN_TOL_MW:
            return f"hour {t} left its pin (max |dP| {np.abs(p - pin.dispatch_mw).max():.4g} MW)"
    return None

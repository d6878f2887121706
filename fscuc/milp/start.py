"""A heuristic MIP start, so the solver always has an incumbent to improve.

1. Solve the UC without the frequency constraint (case a) with a share of the time budget.
2. While some hour is predicted insecure (``forward(features) < bound`` for the criterion),
   cap every output in those hours at 90 % of the offending output and require one more
   online unit there, then re-solve.  Caps and commitments both raise the predicted nadir for
   the physically sensible networks; nothing here relies on it — the MILP is the judge.
3. Return the last schedule that is predicted secure in every hour, or None.
"""
from __future__ import annotations

import time
from typing import Any

import mip
import numpy as np

from fscuc.milp.uc import build_uc
from fscuc.system.features import features
from fscuc.types import Day, System, TrainedModel


def predicted(net: TrainedModel, criterion: str, day: Day, sched: dict[str, np.ndarray]
              ) -> np.ndarray:
    """Predicted network output per hour [T] (largest-unit) or per hour and unit [T, G]
    (every-online-unit; NaN where the unit is offline)."""
    u, p = sched["commitment"], sched["dispatch_mw"]
    T, G = u.shape
    ctx = {}
    if net.feature_set == "paper+context":
        ctx = {"load_mw": np.asarray(day.load_mw, float), "wind_mw": sched["wind_used_mw"]}
    if criterion == "largest-unit":
        return net.forward(features(u, p, feature_set=net.feature_set, **ctx))
    out = np.full((T, G), np.nan)
    for g in range(G):
        y = net.forward(features(u, p, np.full(T, g), feature_set=net.feature_set, **ctx))
        out[:, g] = np.where(u[:, g] > 0, y, np.nan)
    return out


def insecure_hours(net: TrainedModel, criterion: str, day: Day, sched: dict) -> np.ndarray:
    y = predicted(net, criterion, day, sched)
    if y.ndim == 1:
        return y < net.bound
    return np.nan_to_num(y, nan=np.inf).min(axis=1) < net.bound


def heuristic_start(system: System, day: Day, net: TrainedModel, settings: dict[str, Any],
                    backend: Any, budget_s: float, max_rounds: int = 8) -> dict[str, Any]:
    """Return ``{"schedule": dict | None, "base": dict | None, "wall_s", "rounds", "log"}``.

    ``base`` is the case (a) schedule (no frequency constraint), useful on its own.
    """
    t0 = time.perf_counter()
    criterion = settings["criterion"]
    m = backend.new_model("fscuc-start")
    uc = build_uc(m, system, day, settings)
    out: dict[str, Any] = {"schedule": None, "base": None, "rounds": 0, "log": []}
    T, G = day.hours, system.units.count
    caps = np.full(T, np.inf)
    cap_cons: dict[int, list] = {}
    n_on = np.zeros(T, dtype=int)
    per_round = budget_s / (max_rounds + 1)
    for rnd in range(max_rounds + 1):
        left = budget_s - (time.perf_counter() - t0)
        if left <= 0.2:
            break
        res = backend.optimize(m, time_limit_s=max(0.5, min(left, 2 * per_round if rnd == 0
                                                            else per_round)),
                               mip_gap=1e-3, threads=settings["threads"])
        if res["objective"] is None:
            out["log"].append(f"round {rnd}: {res['status']}")
            break
        sched = uc.schedule()
        if rnd == 0:
            out["base"] = sched
        bad = insecure_hours(net, criterion, day, sched)
        out["rounds"] = rnd
        out["log"].append(f"round {rnd}: objective {res['objective']:.6g}, "
                          f"{int(bad.sum())} insecure hours")
        if not bad.any():
            out["schedule"] = sched
            out["objective"] = res["objective"]
            break
        u, p = sched["commitment"], sched["dispatch_mw"]
        for t in np.flatnonzero(bad):
            caps[t] = 0.9 * float(p[t].max())
            # Caps only fall and counts only rise, so earlier rounds' constraints stay valid
            # and are simply kept (removing rows is fragile in some python-mip backends).
            cons = []
            for g in range(G):  # a unit whose minimum exceeds the cap may still run at Pmin
                cap_g = max(float(caps[t]), float(system.units.pmin_mw[g]))
                cons.append(m.add_constr(uc.p[t][g] <= cap_g))
            can_run = int((uc.forced[t] >= 0).sum())
            n_on[t] = min(int(u[t].sum()) + 1, can_run)
            cons.append(m.add_constr(mip.xsum(uc.u[t]) >= int(n_on[t])))
            cap_cons[t] = cons
    out["wall_s"] = time.perf_counter() - t0
    return out

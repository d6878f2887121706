"""Can each hour of a study's day be secured at all?  Physics first, before any predictor.

For every hour, on the study's system and day: every unit online, the UC's network (DC line
limits) and no load shedding, but none of the inter-temporal constraints (min up/down, ramps,
initial state) — a relaxation, so an hour that is insecure here is insecure in any schedule
the UC can choose without shedding.  Dispatches searched: the one minimising the largest
output, plus ``--samples`` LP vertices of random objectives; every online unit's trip of each
is simulated by the study's dataset simulator.  Then, with shedding allowed, the outputs are
capped in steps to find how much load must be shed before the largest unit's trip is secure.

Prints per hour: the best largest-unit trip nadir found without shedding, the best
every-online-unit (worst trip) nadir, and the least shedding found that secures the largest
trip.  A search, not a proof: "insecure" means no dispatch found was secure.

    python benchmarks/bench_securable.py studies/quick.toml            # about 1 min
    python benchmarks/bench_securable.py studies/quick.toml --hours 17 18 19 --samples 100
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import mip
import numpy as np

from fscuc.milp.uc import build_uc
from fscuc.plugins import load_registry
from fscuc.study import load_study
from fscuc.system.day import make_day
from fscuc.types import Day, OperatingPoints

#: one hour, every unit online: no inter-temporal constraint, no initial state
RELAXED = {"min_up_down": False, "ramps": False, "initial_state": False}
CAPS_MW = tuple(range(900, 495, -10))  # MW, high to low


def hour_model(backend, system, day: Day, t: int, shedding: bool):
    one = Day(load_mw=day.load_mw[t:t + 1], wind_mw=day.wind_mw[t:t + 1], name=f"h{t}")
    m = backend.new_model(f"securable-{t}")
    uc = build_uc(m, system, one, {**RELAXED, "shedding": shedding})
    for var in uc.u[0]:
        var.lb = 1.0
    return m, uc


def trips(sim, system, load_mw: float, sched: dict) -> np.ndarray:
    """Nadir of every unit's trip from hour 0 of ``sched`` (all units online)."""
    u, p = sched["commitment"][0], sched["dispatch_mw"][0]
    g = len(u)
    w = np.asarray(sched["wind_used_mw"][0], dtype=float).reshape(1, -1)
    pts = OperatingPoints(np.repeat(u[None], g, 0).astype(np.int8), np.repeat(p[None], g, 0),
                          np.repeat(w, g, 0), np.full(g, load_mw), np.arange(g))
    return sim.simulate(system, pts, {}).nadir_hz


def search(backend, sim, system, day, t, samples, rng):
    """Best (largest-unit nadir, worst-trip nadir, largest MW) over the searched dispatches."""
    best_lu, best_eou, best_mw = -np.inf, -np.inf, None
    for i in range(samples + 1):
        m, uc = hour_model(backend, system, day, t, shedding=False)
        if i == 0:  # minimise the largest output
            z = m.add_var(lb=0.0)
            for var in uc.p[0]:
                m.add_constr(var <= z)
            m.objective = z
        else:
            w = rng.normal(size=len(uc.p[0]))
            m.objective = mip.xsum(float(w[g]) * var for g, var in enumerate(uc.p[0]))
        res = backend.optimize(m, time_limit_s=30, mip_gap=1e-6, threads=1)
        if res["objective"] is None:
            return None
        sched = uc.schedule()
        nad = trips(sim, system, float(day.load_mw[t]), sched)
        p = sched["dispatch_mw"][0]
        k = int(np.argmax(p))
        if nad[k] > best_lu:
            best_lu, best_mw = float(nad[k]), float(p[k])
        best_eou = max(best_eou, float(nad.min()))
    return best_lu, best_eou, best_mw


def least_shed(backend, sim, system, day, t, limit_hz, caps_mw=CAPS_MW):
    """The least shedding (MW) among the capped dispatches whose largest trip is secure
    (caps from high to low: the first secure one sheds least)."""
    for cap in caps_mw:
        m, uc = hour_model(backend, system, day, t, shedding=True)
        for var in uc.p[0]:
            m.add_constr(var <= cap)
        m.objective = uc.shed[0] * 1e6 + m.objective * 1e-3  # shed least, then cheapest
        res = backend.optimize(m, time_limit_s=30, mip_gap=1e-6, threads=1)
        if res["objective"] is None:
            continue
        sched = uc.schedule()
        shed = float(sched["shed_mw"][0])
        nad = trips(sim, system, float(day.load_mw[t]) - shed, sched)
        if nad[int(np.argmax(sched["dispatch_mw"][0]))] >= limit_hz:
            return shed, cap
    return None, None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--hours", type=int, nargs="*")
    ap.add_argument("--samples", type=int, default=20, help="random LP vertices per hour")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    reg = load_registry()
    st = load_study(a.study, reg)
    system, day = st.system, make_day(st.system, st.day)
    backend = reg.get("backend", "cbc")
    sim = reg.get("simulator", st.simulator.name)
    rng = np.random.default_rng(a.seed)
    hours = a.hours if a.hours else range(day.hours)
    print(f"study {a.study} (simulator {st.simulator.name}, limit {st.limit_hz} Hz): every unit "
          f"online, line limits, no min up/down or ramps; {a.samples} random dispatches + the "
          f"min-max one per hour")
    print("| hour | load MW | wind MW | best largest-unit nadir Hz (its MW) | best worst-trip "
          "nadir Hz | secure without shedding | least shed found MW (cap MW) |")
    print("|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for t in hours:
        found = search(backend, sim, system, day, t, a.samples, rng)
        if found is None:
            print(f"| {t} | {day.load_mw[t]:.0f} | - | infeasible without shedding | - | no | - |")
            continue
        lu, eou, mw = found
        shed, cap = (0.0, None) if lu >= st.limit_hz \
            else least_shed(backend, sim, system, day, t, st.limit_hz)
        ok = shed is not None and shed <= 1e-6  # a capped dispatch may be secure unshed
        shed_txt = "none found" if shed is None else f"{shed:.0f}" + (f" (cap {cap})" if cap else "")
        print(f"| {t} | {day.load_mw[t]:.0f} | {day.wind_mw[t].sum():.0f} | {lu:.3f} ({mw:.0f}) "
              f"| {eou:.3f} | {'yes' if ok else 'no'} | {shed_txt} |")
    print(f"{time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()

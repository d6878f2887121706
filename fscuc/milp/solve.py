"""Entry points the runner calls: settings validation, one UC solve, model export.

``solve_uc`` never raises for a solver fault: a time limit without incumbent, infeasibility,
numerical trouble or an exception inside the solver all come back as ``Solution.status``.
"""
from __future__ import annotations

import contextlib
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import mip
import numpy as np

from fscuc.errors import FscucError, ParamError
from fscuc.milp import embed as em
from fscuc.milp.start import heuristic_start, predicted
from fscuc.milp.uc import UCModel, build_uc
from fscuc.protocols import Progress, no_progress
from fscuc.system.features import features, largest_unit, row_inputs
from fscuc.types import Day, Solution, System, TrainedModel

from fscuc.milp.settings import CRITERIA, FORMULATIONS, UC, check_uc_settings  # noqa: F401


@contextlib.contextmanager
def quiet():
    """Silence C-level stdout (CBC prints LP logs even with ``verbose = 0``)."""
    try:
        sys.stdout.flush()
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def _relax(m: mip.Model, max_seconds: float) -> mip.OptimizationStatus:
    with quiet():
        return m.optimize(relax=True, max_seconds=max_seconds)


def no_secure_message(bad: dict, bound: float) -> str:
    """The infeasibility proven before solving: per hour, the largest prediction any
    commitment can reach is below the bound."""
    return "; ".join(f"hour {t}: no commitment is predicted secure (the largest possible "
                     f"prediction, {hi:.6f}, is below the bound {bound:.6f} + "
                     f"{em.FEAS_EPS_HZ:g})" for t, hi in sorted(bad.items()))


def _fail(status: str, message: str, wall: float, **kw) -> Solution:
    return Solution(status=status, objective=None, best_bound=None, gap=None, wall_s=wall,
                    first_incumbent_s=None, nodes=None, root_lp=kw.pop("root_lp", None),
                    n_vars=kw.pop("n_vars", 0), n_binaries=kw.pop("n_binaries", 0),
                    n_constraints=kw.pop("n_constraints", 0), message=message, **kw)


def build(system: System, day: Day, model: TrainedModel | None, settings: dict, backend,
          shed_cap_mw: float | None = None, cut_deadline: float | None = None
          ) -> tuple[UCModel, em.Embedding | None, dict]:
    """Build the UC (and the embedded predictor) on a fresh model of ``backend``.

    ``shed_cap_mw``: a proven cap on the day's total shed load (see :func:`shed_cap`); it
    becomes a row and narrows every copy's input region (shedding lets any commitment serve
    any load, which is what keeps neurons unstable)."""
    cfg = check_uc_settings(settings)
    m = backend.new_model(f"fscuc-uc-{day.name}")
    t0 = time.perf_counter()
    uc = build_uc(m, system, day, cfg)
    if shed_cap_mw is not None and cfg["shedding"]:
        uc.info["shed_cap_mw"] = float(shed_cap_mw)
        m.add_constr(mip.xsum(s for s in uc.shed if s is not None) <= float(shed_cap_mw),
                     name="shed_cap")
    emb = None
    if model is not None:
        emb = em.embed(uc, model, cfg["criterion"], cfg["formulation"],
                       cfg["bound_tightening"] and cfg["formulation"] == "tight",
                       cut_deadline=cut_deadline, bounds=cfg["bounds"])
    return uc, emb, {"build_s": time.perf_counter() - t0}


def shed_cap(system: System, day: Day, cfg: dict, backend, upper_bound: float,
             tries: int = 4) -> float | None:
    """A total shed S such that every schedule shedding >= S MWh costs more than
    ``upper_bound`` (an incumbent's cost): the LP relaxation of the UC without the frequency
    constraint (a relaxation of the constrained one), with ``sum shed >= S``, exceeds it.
    So ``sum shed <= S`` removes only schedules worse than the incumbent."""
    if not cfg["shedding"]:
        return None
    m = backend.new_model("fscuc-shed-cap")
    m.threads = cfg["threads"]  # HiGHS: one thread count per process (see the backend)
    uc = build_uc(m, system, day, cfg)
    sheds = [s for s in uc.shed if s is not None]
    if not sheds:
        return None
    total = mip.xsum(sheds)
    base = _relax(m, 30.0)
    if base != mip.OptimizationStatus.OPTIMAL:
        return None
    lp0 = float(m.objective_value)
    # VOLL minus the dearest energy price is what one shed MWh costs at least in the LP.
    pi = float(np.max(system.units.cost_per_mwh + system.units.cost_noload_per_h
                      / system.units.pmax_mw + system.units.cost_startup / system.units.pmax_mw))
    per_mw = max(cfg["voll_per_mwh"] - pi, 1.0)
    cap = max(1.0, 1.5 * (upper_bound - lp0) / per_mw)
    for _ in range(tries):  # cap only grows: each new row implies the last (none removed)
        m.add_constr(total >= cap)
        st = _relax(m, 30.0)
        if st == mip.OptimizationStatus.INFEASIBLE:
            return cap
        if st == mip.OptimizationStatus.OPTIMAL and float(m.objective_value) > upper_bound:
            return cap
        cap *= 4.0
    return None


def export_model(system: System, day: Day, model: TrainedModel | None, settings: dict,
                 backend, path: str | Path) -> Path:
    """Write the full MILP as MPS or LP (by the file suffix) through python-mip."""
    path = Path(path)
    if path.suffix.lower() not in (".mps", ".lp"):
        raise ParamError("path", f"{path.name!r}: the suffix must be .mps or .lp")
    uc, _, _ = build(system, day, model, settings, backend)
    uc.model.write(str(path))
    if not path.exists():  # CBC writes MPS gzipped, with its own suffix added
        import gzip
        import shutil

        for cand in (Path(f"{path}.mps.gz"), Path(f"{path}.gz"), Path(f"{path}.lp.gz")):
            if cand.exists():
                with gzip.open(cand, "rb") as src, open(path, "wb") as dst:
                    shutil.copyfileobj(src, dst)
                cand.unlink()
                break
    if not path.exists():
        raise FscucError(f"{path}: the {backend.name} backend wrote no file")
    return path


def _features_by_key(uc: UCModel, emb: em.Embedding, net: TrainedModel, sched: dict) -> dict:
    u, p = sched["commitment"], sched["dispatch_mw"]
    T, G = u.shape
    ctx = row_inputs(net.feature_set, uc.day.load_mw, sched["wind_used_mw"])
    pmax = uc.system.units.pmax_mw
    out = {}
    x = features(u, p, feature_set=net.feature_set, pmax_mw=pmax, **ctx)
    for t in range(T):
        out[(t,)] = x[t]
    if emb.copies and len(emb.copies[0].key) == 2:
        pmin = np.asarray(uc.system.units.pmin_mw, float)
        gated = any(c.trip is not None for c in emb.copies)
        for g in range(G):
            xg = features(u, p, np.full(T, g), feature_set=net.feature_set, pmax_mw=pmax,
                          **ctx)
            if gated:
                xg = em.copy_input(xg, g, G, float(pmin[g]), em.layout_of(net, uc.system))
            for t in range(T):
                out[(t, g)] = xg[t]
    return out


def _exactness(uc: UCModel, emb: em.Embedding, net: TrainedModel, sched: dict,
               y_mip: dict) -> float:
    """max |MILP output - forward(features(schedule))| over the copies that constrain the
    schedule (a gated copy that is inactive evaluates a stand-in input and is skipped)."""
    u, p = sched["commitment"], sched["dispatch_mw"]
    T, G = u.shape
    ctx = row_inputs(net.feature_set, uc.day.load_mw, sched["wind_used_mw"])
    pmax = uc.system.units.pmax_mw
    lu = features(u, p, feature_set=net.feature_set, pmax_mw=pmax, **ctx)  # eq. (3) tie rule
    one_sided = bool(em.hypograph_neurons(net))
    errs = []
    for c in emb.copies:
        t = c.key[0]
        if c.gate is not None and c.gate.x < 0.5:
            continue
        if len(c.key) == 1 or emb.mu:
            x = lu[t]  # largest unit: the copy must evaluate features() itself
        else:
            x = features(u[t:t + 1], p[t:t + 1], np.array([c.key[1]]),
                         feature_set=net.feature_set, pmax_mw=pmax,
                         **{k: v[t:t + 1] for k, v in ctx.items()})[0]
        diff = y_mip[c.key] - float(net.forward(x))
        # hypograph neurons let y sit below the forward pass: only overstating is an error
        errs.append(max(diff, 0.0) if one_sided else abs(diff))
    return float(max(errs)) if errs else 0.0


def _start(uc: UCModel, emb: em.Embedding | None, net: TrainedModel | None, sched: dict):
    values = uc.start_values(sched["commitment"], sched["dispatch_mw"], sched["wind_used_mw"],
                             sched["shed_mw"])
    if emb is not None:
        x = _features_by_key(uc, emb, net, sched)
        lu = largest_unit(sched["commitment"], sched["dispatch_mw"])
        mu = {t: (int(lu[t]) if sched["commitment"][t].any() else None) for t in emb.mu}
        values += em.start_values(emb, net, x, mu)
    return values


def _binaries(uc: UCModel, emb: em.Embedding | None) -> list[mip.Var]:
    out = [v for row in uc.u for v in row]
    if emb is not None:
        out += [v for mu in emb.mu.values() for v in mu]
        out += [a for c in emb.copies for layer in c.layers for kind, _, a in layer
                if kind == "relu"]
        out += [n[2] for hour in emb.shared.values() for n in hour.values() if n[0] == "relu"]
    return out


def solve_uc(system: System, day: Day, model: TrainedModel | None, settings: dict, backend,
             progress: Progress = no_progress) -> Solution:
    """Build and solve one UC day; ``model`` None means no frequency constraint (case a)."""
    t0 = time.perf_counter()
    try:
        cfg = check_uc_settings(settings)
    except ParamError:
        raise
    try:
        return _solve(system, day, model, cfg, backend, progress, t0)
    except Exception as exc:  # a fault in building or solving is a status, not a crash
        return _fail("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}",
                     time.perf_counter() - t0)


def _start_and_cap(system, day, net, cfg, backend, t0, info):
    """The heuristic MIP start and, from its cost, the proven shed cap (both optional: a
    fault in them is kept in ``info`` and the solve goes on), and the start's case (a)
    schedule (``base``: where the lazy repair begins).  Returns ``(start, cap, base)``."""
    start, cap, base = None, None, None
    if cfg["mip_start"] and net is not None:
        ts = time.perf_counter() - t0
        try:  # the start and the shed cap only help: a fault in them must not end the solve
            # every-online-unit check only needs the start for the shed cap and as a fallback
            # incumbent (its masters polish into secure schedules): a short budget leaves
            # the time to them.  Largest-unit masters often do not polish (docs/milp.md):
            # the start keeps its full share.
            short = cfg["formulation"] == "check" and cfg["criterion"] == "every-online-unit"
            frac = cfg["start_time_frac"] * (0.4 if short else 1.0)
            hs = heuristic_start(system, day, net, cfg, backend, frac * cfg["time_limit_s"])
        except Exception as exc:
            hs = {"log": [], "wall_s": time.perf_counter() - t0 - ts, "schedule": None}
            info["start_error"] = f"{type(exc).__name__}: {exc}"
        info["start_log"] = hs["log"]
        info["start_s"] = hs["wall_s"]
        start, base = hs["schedule"], hs.get("base")
        if start is not None:
            info["start_objective"] = hs.get("objective")
            info["start_found_s"] = ts + hs.get("first_s", hs["wall_s"])  # first secure one
            if cfg["formulation"] in ("tight", "check") and cfg["bound_tightening"]:
                tc = time.perf_counter()
                try:
                    cap = shed_cap(system, day, cfg, backend, hs["objective"])
                except Exception as exc:
                    cap = None
                    info["shed_cap_error"] = f"{type(exc).__name__}: {exc}"
                info["shed_cap_mwh"] = cap
                info["shed_cap_s"] = time.perf_counter() - tc
    return start, cap, base


def _repaired_start(system, day, net, cfg, backend, t0, info, start, cap, base):
    """Multi-input networks (``headroom``, ``paper+context``): the lazy repair of the start's
    case (a) schedule is a far better start for ``tight`` than the heuristic's (quick day,
    largest-unit headroom [16]: 1,451,881 against 4,690,164 with 300 MWh shed), and its cost
    a tighter shed cap.  Gets a third of the time limit."""
    from fscuc.milp import lazy
    from fscuc.milp.uc import forced_status

    if lazy.applicable(net) is not None:
        return start, cap
    tr = time.perf_counter()
    deadline = tr + cfg["time_limit_s"] / 3.0
    try:
        rep = lazy.repair(system, day, net, cfg, backend, base, cap, deadline,
                          forced_status(system, day.hours, cfg["initial_state"]))
    except Exception as exc:  # only a start: a fault in it must not end the solve
        info["repair_start_error"] = f"{type(exc).__name__}: {exc}"
        return start, cap
    info["repair_start_s"] = time.perf_counter() - tr
    if rep is None:
        return start, cap
    sched, objective = rep
    info["repair_start_objective"] = objective
    if start is not None and objective >= float(info.get("start_objective") or np.inf):
        return start, cap
    info["start_objective"] = objective
    info["start_found_s"] = time.perf_counter() - t0
    if cfg["bound_tightening"]:
        try:
            cap = shed_cap(system, day, cfg, backend, objective)
            info["shed_cap_mwh"] = cap
        except Exception as exc:
            info["shed_cap_error"] = f"{type(exc).__name__}: {exc}"
    return sched, cap


def _solve(system, day, net, cfg, backend, progress, t0) -> Solution:
    info: dict[str, Any] = {"formulation": cfg["formulation"], "criterion": cfg["criterion"],
                            "backend": getattr(backend, "name", "?")}
    limit = cfg["time_limit_s"]
    if cfg.get("tie_mw", 0.0) > 0 and net is not None and cfg["criterion"] == "largest-unit":
        from fscuc.milp import lazy
        if not lazy.secures_near_ties(cfg["formulation"], net.feature_set):
            return _fail("error", f"tie_mw = {cfg['tie_mw']:g} (near ties secured) is not yet "
                                  f"supported by formulation {cfg['formulation']!r} with "
                                  f"{net.feature_set!r} features; it needs formulation "
                                  "'check' with 'headroom' or 'paper+context' features",
                         time.perf_counter() - t0, info=info)
    start, cap, base = _start_and_cap(system, day, net, cfg, backend, t0, info)
    if cfg["formulation"] == "check" and net is not None:
        from fscuc.milp import check
        why = check.applicable(net, system.units.count)
        if why is None:
            return check.solve(system, day, net, cfg, backend, progress, t0, info, start, cap)
        from fscuc.milp import lazy
        if lazy.applicable(net) is None:  # multi-input features: copies at visited commitments
            info["formulation"] = "check-lazy"
            return lazy.solve(system, day, net, cfg, backend, progress, t0, info, start, cap,
                              base=base)
        info["check_fallback"] = why
        info["formulation"] = "tight"  # exact too, just slower
        cfg = {**cfg, "formulation": "tight"}
    if cfg["formulation"] == "tight" and net is not None and base is not None:
        start, cap = _repaired_start(system, day, net, cfg, backend, t0, info, start, cap,
                                     base)
    # Envelope cuts may use the build until 40 % of the limit; past it they are skipped.
    uc, emb, binfo = build(system, day, net, cfg, backend, shed_cap_mw=cap,
                           cut_deadline=t0 + 0.4 * limit)
    info.update(binfo)
    m = uc.model
    sizes = {"n_vars": m.num_cols, "n_binaries": m.num_int, "n_constraints": m.num_rows}
    if emb is not None:
        info.update({"copies": len(emb.copies), "copies_dropped": emb.copies_dropped,
                     "units_fixed_off": emb.units_fixed_off, "big_m": emb.big_m,
                     "envelopes_skipped": emb.info.get("envelopes_skipped", 0)})
        bad = emb.info.get("hours_no_secure") or {}
        if bad:  # proven before any solve: the bounds say no commitment there is secure
            return _fail("infeasible", no_secure_message(bad, net.bound), time.perf_counter() - t0, info=info,
                         neurons_total=emb.neurons_total, neurons_folded=emb.neurons_folded,
                         **sizes)
    if emb is not None and emb.envelopes and cfg["cut_rounds"] > 0:
        info.update(_separate(m, emb, cfg, min(0.15 * limit,
                                               t0 + 0.5 * limit - time.perf_counter())))
    root_lp = None
    if cfg["root_lp"]:
        tr = time.perf_counter()
        m.threads = cfg["threads"]
        st = _relax(m, max(1.0, 0.1 * limit))
        if st == mip.OptimizationStatus.OPTIMAL:
            root_lp = float(m.objective_value)
        info["root_lp_s"] = time.perf_counter() - tr

    if start is not None:
        start_values = _start(uc, emb, net, start)
        m.start = start_values
    left = max(1.0, limit - (time.perf_counter() - t0))
    info["solver_offset_s"] = time.perf_counter() - t0
    res = backend.optimize(m, time_limit_s=left, mip_gap=cfg["mip_gap"],
                           threads=cfg["threads"], progress=progress)
    info["solver_s"] = res["wall_s"]
    info["solver_message"] = res.get("message", "")
    info["log"] = res.get("log", [])  # (wall s into the solve, bound, incumbent) if reported
    first = res["first_incumbent_s"]
    if first is not None:
        first += info["solver_offset_s"]
    if start is not None:  # the start is an incumbent from the moment the solver starts
        first = min(first, info["start_found_s"]) if first is not None else info["start_found_s"]
    status = {"no_incumbent": "time_limit_no_incumbent"}.get(res["status"], res["status"])
    common = dict(root_lp=root_lp, info=info, neurons_total=emb.neurons_total if emb else 0,
                  neurons_folded=emb.neurons_folded if emb else 0, **sizes)
    from_start = None
    if res["objective"] is None and start is not None and res["status"] != "infeasible":
        # The solver ran out of time before taking the start in (a huge model): the start is
        # secure by the forward pass; fix its binaries and solve the LP, which also yields
        # the MILP's network outputs for the exactness check.
        from_start = _polish(uc, emb, cfg, fixed=start_values)
        info["solution_from_start"] = from_start is not None
    if res["objective"] is None and from_start is None:
        sol = _fail(status, res.get("message") or f"solver returned {res['status']}",
                    time.perf_counter() - t0, **common)
        sol.best_bound = res["best_bound"]
        sol.nodes = res["nodes"]
        return sol

    if from_start is not None:
        sched, y_mip, objective = from_start
        status = "feasible"
    else:
        sched = uc.schedule()
        y_mip = {c.key: float(c.output.x) for c in emb.copies} if emb else {}
        objective = res["objective"]
    if cfg["polish"] and from_start is None:
        polished = _polish(uc, emb, cfg)
        info["polished"] = polished is not None
        if polished is not None:
            sched, y_mip, objective = polished
    sol = solution(status, sched, objective, res["best_bound"], t0, first, res["nodes"],
                   res.get("message", ""), **common)
    sol.info["incumbent_objective"] = res["objective"]
    if "polish_status" in uc.info:
        sol.info["polish_status"] = uc.info["polish_status"]
    if net is not None:
        sol.predicted_nadir = predicted(net, cfg["criterion"], day, sched,
                                        uc.system.units.pmax_mw)
        sol.exactness_err = _exactness(uc, emb, net, sched, y_mip)
        pn = sol.predicted_nadir
        sol.info["insecure_hours"] = int((np.nan_to_num(pn, nan=np.inf).min(axis=-1)
                                          if pn.ndim == 2 else pn) .__lt__(net.bound).sum())
    return sol


def solution(status: str, sched: dict, objective: float, bound: float | None, t0: float,
             first: float | None, nodes, message: str, *, root_lp: float | None,
             **common) -> Solution:
    """The Solution of a schedule with its objective: the best bound is the solver's or the
    root LP's, whichever is higher (both valid; CBC's can be weaker), never above the
    objective; a shed-load total is appended to the message."""
    best = bound
    if root_lp is not None:
        best = root_lp if best is None else max(best, root_lp)
    if best is not None:
        best = min(best, objective)
    gap = None if best is None else max(0.0, (objective - best) / max(abs(objective), 1e-9))
    sol = Solution(status=status, objective=objective, best_bound=best, gap=gap,
                   wall_s=time.perf_counter() - t0, first_incumbent_s=first, nodes=nodes,
                   message=message, root_lp=root_lp, **common, **sched)
    if sched["shed_mw"].sum() > 1e-6:
        sol.message = (sol.message + f" load shed: {sched['shed_mw'].sum():.1f} MWh").strip()
    return sol


def root_rounds(m: mip.Model, max_rounds: int, budget_s: float, stall_rel: float,
                add_cuts) -> tuple[list[float], int]:
    """The root cutting loop both cut families share: solve the LP, call ``add_cuts()``
    (returns how many it added), repeat while the bound rises by >= ``stall_rel``
    (relative) and cuts come, at most ``max_rounds``; the budget is only a safety.
    Returns the LP bounds and the cuts added."""
    t0 = time.perf_counter()
    added, bounds = 0, []
    for _ in range(int(max_rounds)):
        if time.perf_counter() - t0 > budget_s:
            break
        if _relax(m, max(1.0, budget_s)) != mip.OptimizationStatus.OPTIMAL:
            break
        bounds.append(float(m.objective_value))
        if len(bounds) > 1 and bounds[-1] - bounds[-2] < stall_rel * abs(bounds[-1]):
            break
        new = add_cuts()
        added += new
        if not new:
            break
    return bounds, added


def _separate(m: mip.Model, emb: em.Embedding, cfg: dict, budget_s: float) -> dict:
    """Root cutting loop: solve the LP, add the envelope cut (see :class:`embed.Envelope`)
    lowest at the LP point wherever it is violated, repeat while the LP bound rises."""
    t0 = time.perf_counter()
    m.threads = cfg["threads"]
    bounds, added = root_rounds(m, cfg["cut_rounds"], budget_s, 1e-4,
                                lambda: sum(env.separate(m) for env in emb.envelopes))
    return {"envelope_cuts": sum(e.n_cuts for e in emb.envelopes), "separated_cuts": added,
            "cut_lp_bounds": bounds, "cut_s": time.perf_counter() - t0}


def _polish(uc: UCModel, emb, cfg, fixed=None):
    """Fix every binary at its rounded value (of the solution, or of ``fixed``, a MIP start)
    and re-solve the LP: continuous values then satisfy the network equations to LP precision
    (no integrality-tolerance leak through big-M), and the dispatch is optimal for the
    commitment found."""
    m = uc.model
    bins = _binaries(uc, emb)
    saved = [(v, v.lb, v.ub) for v in bins]
    given = None if fixed is None else {id(v): val for v, val in fixed}
    try:
        for v in bins:
            val = float(np.rint(v.x if given is None else given.get(id(v), 0.0)))
            v.lb = v.ub = val
        st = _relax(m, 1e5)  # HiGHS counts time since the model's first run
        if st != mip.OptimizationStatus.OPTIMAL:
            uc.info["polish_status"] = st.name
            return None
        sched = uc.schedule()
        y = {c.key: float(c.output.x) for c in emb.copies} if emb else {}
        return sched, y, float(m.objective_value)
    except Exception as exc:
        uc.info["polish_status"] = f"{type(exc).__name__}: {exc}"
        return None
    finally:
        for v, lb, ub in saved:
            v.lb, v.ub = lb, ub

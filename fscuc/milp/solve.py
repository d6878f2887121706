"""Entry points the runner calls: one UC solve, model export.

``solve_uc`` builds the solve's :class:`~fscuc.milp.context.UCSolve` once (settings, clock,
backend, info record), finds the heuristic start, picks the formulation from
:data:`STRATEGIES` and hands the solve to it.  It never raises for a solver fault: a time
limit without incumbent, infeasibility, numerical trouble or an exception inside the solver
all come back as ``Solution.status``.
"""
from __future__ import annotations

import dataclasses
import traceback
from collections.abc import Callable
from pathlib import Path

from fscuc.errors import FscucError, ParamError
from fscuc.milp import branch_check, embedded, lazy
from fscuc.milp.build import build
from fscuc.milp.context import UCSolve
from fscuc.milp.deadline import Deadline
from fscuc.milp.incumbent import Start, start_and_cap
from fscuc.milp.pins import fit_problem, off_pins
from fscuc.milp.record import SolveInfo, failed_solution
from fscuc.milp.settings import UCSettings
from fscuc.protocols import Progress, no_progress
from fscuc.types import Day, Solution, System, TrainedModel

#: What runs a formulation, by the name stored in ``info.formulation``: ``(solve, start) ->
#: Solution``.  ``[uc] formulation = "check"`` picks ``check``, ``check-lazy`` or ``tight``
#: (:func:`pick`); none of them imports this module.
STRATEGIES: dict[str, Callable[[UCSolve, Start], Solution]] = {
    "tight": embedded.solve_tight,
    "paper": embedded.solve,
    "check": branch_check.solve,
    "check-lazy": lazy.solve,
}

#: The ``[uc] formulation`` a strategy runs with, where it differs from its name.
_RUNS_AS = {"check-lazy": "check"}


def solve_uc(system: System, day: Day, model: TrainedModel | None, settings, backend,
             progress: Progress = no_progress) -> Solution:
    """Build and solve one UC day; ``model`` None means no frequency constraint (case a).
    ``settings``: the ``[uc]`` table (a dict, validated here, or :class:`UCSettings`)."""
    cfg = UCSettings.of(settings)  # a bad table raises ParamError: not a solver fault
    misfit = fit_problem(cfg.pinned, system, day) if cfg.pinned else None
    if misfit:
        raise ParamError("pinned", misfit)
    deadline = Deadline.starting_now(cfg.time_limit_s)
    info = SolveInfo(cfg.formulation, cfg.criterion, getattr(backend, "name", "?"))
    # so does a back-off that does not fit the day or the model (UCSolve.bound_t)
    ctx = UCSolve(system, day, model, cfg, backend, deadline, info, progress,
                  resolve=lambda sub: solve_uc(system, day, model, sub, backend))
    try:
        return _kept_pins(with_floor(_solve(ctx), cfg), cfg)
    except Exception as exc:  # a fault in building or solving is a status, not a crash
        return failed_solution("error",
                               f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}",
                               deadline.elapsed())


def _kept_pins(sol: Solution, cfg: UCSettings) -> Solution:
    """``sol``, or an error if its schedule left a pinned hour (every model is built with
    the pins as bounds, so this is a fault of a path, never the user's)."""
    if not cfg.pinned or sol.commitment is None:
        return sol
    why = off_pins({"commitment": sol.commitment, "dispatch_mw": sol.dispatch_mw}, cfg.pinned)
    if why is None:
        return sol
    return failed_solution("error", f"internal: the schedule found {why}", sol.wall_s,
                           info=sol.info)


def with_floor(sol: Solution, cfg: UCSettings) -> Solution:
    """``sol`` with ``[uc] bound_floor`` as its best bound where that is higher (never above
    its objective), the gap recomputed, and "optimal" when that closes it."""
    floor = cfg.bound_floor
    if floor is None or sol.objective is None or (sol.best_bound is not None
                                                  and sol.best_bound >= floor):
        return sol
    sol.best_bound = min(float(floor), float(sol.objective))
    sol.gap = max(0.0, (sol.objective - sol.best_bound) / max(abs(sol.objective), 1e-9))
    sol.info["bound_from_floor"] = True
    if sol.status == "feasible" and sol.gap <= cfg.mip_gap + 1e-12:
        sol.status = "optimal"
    return sol


def _solve(ctx: UCSolve) -> Solution:
    cfg, net = ctx.cfg, ctx.net
    if cfg.tie_mw > 0 and net is not None and cfg.criterion == "largest-unit" and \
            not lazy.secures_near_ties(cfg.formulation, net.feature_set):
        return failed_solution(
            "error", f"tie_mw = {cfg.tie_mw:g} (near ties secured) is not yet supported by "
                     f"formulation {cfg.formulation!r} with {net.feature_set!r} features; it "
                     "needs formulation 'check' with 'headroom' or 'paper+context' features",
            ctx.deadline.elapsed(), info=ctx.info)
    start = start_and_cap(ctx)
    name = pick(ctx)
    runs_as = _RUNS_AS.get(name, name)
    if runs_as != cfg.formulation:  # the tight fallback builds as tight
        ctx = dataclasses.replace(ctx, cfg=cfg.replace(formulation=runs_as))
    return STRATEGIES[name](ctx, start)


def pick(ctx: UCSolve) -> str:
    """The strategy that runs ``ctx``: the formulation asked for, except that ``check``
    becomes ``check-lazy`` for multi-input features and falls back to ``tight`` (exact too,
    just slower) where neither applies (recorded in ``info.check_fallback``).  No network:
    the plain UC (the embedded path without copies), still stored as ``check``."""
    cfg, net, info = ctx.cfg, ctx.net, ctx.info
    if cfg.formulation != "check":
        return cfg.formulation
    if net is None:
        return "tight"
    why = branch_check.applicable(net, ctx.system.units.count)
    if why is None:
        return "check"
    if lazy.applicable(net) is None:  # multi-input features: copies at visited commitments
        info.formulation = "check-lazy"
        return "check-lazy"
    info.check_fallback = why
    info.formulation = "tight"
    return "tight"


def export_model(system: System, day: Day, model: TrainedModel | None, settings,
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

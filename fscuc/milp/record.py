"""What a UC solve reports: the typed ``info`` record and the :class:`Solution` assembly
every formulation shares (a schedule's solution, a failure, a loop's outcome).

``Solution.info`` is stored as JSON with each solve; its keys are the fields of
:class:`SolveInfo` that the solve wrote, so a key's meaning is declared once, here.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from fscuc.types import Solution

#: A solver's "no incumbent" as the stored status says it.
_STATUS = {"no_incumbent": "time_limit_no_incumbent"}


def stored_status(status: str) -> str:
    return _STATUS.get(status, status)


@dataclasses.dataclass(eq=False)
class SolveInfo:
    """The ``info`` of one solve: only the fields written are stored (in the order they
    were written), so a key absent today stays absent."""

    formulation: str  # tight | paper | check | check-lazy (what actually ran)
    criterion: str
    backend: str
    # -- the heuristic start and the proven shed cap (fscuc.milp.incumbent) --------------
    start_error: str | None = None  # the start raised: the solve went on without it
    start_log: list | None = None  # one line per start round
    start_s: float | None = None
    start_objective: float | None = None  # the best start's cost (or the repaired start's)
    start_found_s: float | None = None  # when the first secure start was found
    shed_cap_error: str | None = None
    shed_cap_mwh: float | None = None  # None: no cap proven
    shed_cap_s: float | None = None
    repair_start_error: str | None = None  # tight, multi-input: the repaired start
    repair_start_s: float | None = None
    repair_start_objective: float | None = None
    check_fallback: str | None = None  # why check ran as tight
    # -- the build --------------------------------------------------------------------------
    build_s: float | None = None
    copies: int | None = None  # tight/paper: network copies embedded
    copies_dropped: int | None = None
    units_fixed_off: int | None = None  # gates proven never secure
    big_m: float | None = None  # paper: the one constant
    envelopes_skipped: int | None = None  # past the build's cut share
    secure_sets_with_gaps: int | None = None  # check: commitments whose secure set has gaps
    caps: int | None = None  # check (and check-lazy beyond 12 units): static master rows
    floors: int | None = None
    envelopes: int | None = None
    # check beyond 12 units (fscuc.milp.cap_certified; check-lazy: fscuc.milp.headroom_caps):
    # certification MILPs, their time, and round rows that bind at one commitment only
    certify_milps: int | None = None
    certify_s: float | None = None
    local_rows: int | None = None
    # ... and the local search from the start's incumbent (moves kept, cost, seconds)
    start_improve: dict | None = None
    commitments: int | None = None  # check: (hour, unit, commitment) intervals computed
    # -- root rounds and the root LP (fscuc.milp.rounds) ----------------------------------------
    envelope_cuts: int | None = None
    separated_cuts: int | None = None
    cut_lp_bounds: list | None = None
    hull_hours: int | None = None  # check, every-online-unit: the hull cuts (fscuc.milp.hull)
    hull_cuts: int | None = None
    hull_lps: int | None = None
    hull_lp_bounds: list | None = None
    cut_s: float | None = None
    root_lp_s: float | None = None
    # -- starts from other solves ----------------------------------------------------------
    stricter_start_s: float | None = None  # check, largest-unit (fscuc.milp.branch_check)
    stricter_start_status: str | None = None
    stricter_start_objective: float | None = None
    incumbent_from_stricter: bool | None = None
    base_repair: float | None = None  # check-lazy: the repaired case (a) schedule's cost
    base_bound: float | None = None  # case (a)'s bound from the start: a floor of every bound
    incumbent_from_base_repair: bool | None = None
    # check-lazy: the commitment-cost bound (fscuc.milp.commit_costs)
    commit_cost_skipped: str | None = None  # why it did not run
    commit_cost_first: bool | None = None  # it ran before the loop (an incumbent was there)
    commit_cost_error: str | None = None
    commit_cost_columns: int | None = None  # (hour, commitment) columns
    commit_cost_merit_secure: int | None = None  # ... whose merit-order dispatch is secure
    commit_cost_table_s: float | None = None
    commit_cost_build_s: float | None = None  # the bound model, its table and columns
    commit_cost_lps: int | None = None  # one-hour secure dispatch LPs
    commit_cost_lp_failures: int | None = None  # LPs that failed (merit-order cost kept)
    commit_cost_fixed: int | None = None  # columns fixed to 0 by reduced cost
    commit_cost_rounds: int | None = None
    commit_cost_refine_s: float | None = None
    commit_cost_lp_bounds: list | None = None
    # a free network's support settled by MILPs (its secant LPs only relax it)
    commit_cost_milps: int | None = None
    commit_cost_exact_s: float | None = None
    commit_cost_exact_bounds: list | None = None
    commit_cost_lp: float | None = None
    commit_cost_milp_status: str | None = None
    commit_cost_bound: float | None = None
    commit_cost_total_s: float | None = None
    commit_cost_polish: float | None = None  # the bound MILP's commitment, polished
    # every-online-unit: the bound MILP's commitments settled exactly and cut off in turn
    commit_cost_nogood_rounds: int | None = None
    commit_cost_nogood_s: float | None = None
    # [settle s, its bound, MILP s, how the MILP ended: bound / below / quit / a status]
    commit_cost_nogood_log: list | None = None
    commit_cost_nogood_parallel: bool | None = None  # settles in a thread beside the MILPs
    # -- the solver and the loops -----------------------------------------------------------
    solver_offset_s: float | None = None  # when the (first) MILP started
    solver_s: float | None = None
    check_rounds: list | None = None  # check: one entry per master
    check_cuts: int | None = None
    lazy_rounds: list | None = None  # check-lazy: one entry per master
    lazy_copies: int | None = None
    lazy_binaries: int | None = None
    incumbent_from: str | None = None  # "start", "round k", "commitment costs" (the loops)
    solution_from_start: bool | None = None
    solver_message: str | None = None
    log: list | None = None  # tight/paper: (wall s, bound, incumbent) if the backend reports
    polished: bool | None = None  # tight/paper: the binaries fixed and the LP re-solved
    incumbent_objective: float | None = None  # tight/paper: the solver's, before the polish
    polish_status: str | None = None  # the polish LP failed: its status or error
    insecure_hours: int | None = None  # hours the forward pass finds insecure (0)

    def __post_init__(self):
        object.__setattr__(self, "_written", ["formulation", "criterion", "backend"])

    def __setattr__(self, name: str, value: Any) -> None:
        written = self.__dict__.get("_written")
        if written is not None:
            if name not in self.__dataclass_fields__:
                raise AttributeError(f"SolveInfo has no key {name!r} (declare it)")
            if name not in written:
                written.append(name)
        object.__setattr__(self, name, value)

    def update(self, values: dict[str, Any]) -> None:
        for k, v in values.items():
            setattr(self, k, v)

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self._written}


def _info_dict(info: SolveInfo | dict | None) -> dict:
    if isinstance(info, SolveInfo):
        return info.as_dict()
    return dict(info or {})


def failed_solution(status: str, message: str, wall: float, *, info=None,
                    **sizes: Any) -> Solution:
    """A solve without a schedule: ``status`` and why (``sizes``: n_vars, n_binaries,
    n_constraints, root_lp, neurons_* when the model was built)."""
    return Solution(status=status, objective=None, best_bound=None, gap=None, wall_s=wall,
                    first_incumbent_s=None, nodes=None, root_lp=sizes.pop("root_lp", None),
                    n_vars=sizes.pop("n_vars", 0), n_binaries=sizes.pop("n_binaries", 0),
                    n_constraints=sizes.pop("n_constraints", 0), message=message,
                    info=_info_dict(info), **sizes)


def model_sizes(m) -> dict[str, int]:
    return {"n_vars": m.num_cols, "n_binaries": m.num_int, "n_constraints": m.num_rows}


def no_secure_message(bad: dict, bound_t: np.ndarray, eps_hz: float) -> str:
    """The infeasibility proven before solving: per hour, the largest prediction any
    commitment can reach is below the hour's bound (``bound_t``, see
    :func:`fscuc.milp.backoff.hour_bounds`)."""
    return "; ".join(f"hour {t}: no commitment is predicted secure (the largest possible "
                     f"prediction, {hi:.6f}, is below the bound {bound_t[t]:.6f} + "
                     f"{eps_hz:g})" for t, hi in sorted(bad.items()))


def solution(status: str, sched: dict, objective: float, bound: float | None, t0: float,
             first: float | None, nodes, message: str, *, root_lp: float | None,
             info=None, **common) -> Solution:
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
                   message=message, root_lp=root_lp, info=_info_dict(info), **common,
                   **sched)
    if sched["shed_mw"].sum() > 1e-6:
        sol.message = (sol.message + f" load shed: {sched['shed_mw'].sum():.1f} MWh").strip()
    return sol


def hour_minimum(predicted: np.ndarray) -> np.ndarray:
    """[T] the smallest prediction of each hour (per hour, or per hour and unit with NaN
    offline: an offline unit's counts as +inf)."""
    pn = np.nan_to_num(predicted, nan=np.inf)
    return pn.min(axis=1) if pn.ndim == 2 else pn


def count_insecure_hours(predicted: np.ndarray, bound) -> int:
    """Hours whose predicted nadir (as :func:`hour_minimum` reads it) is below ``bound``
    (one number, or the hour's, [T])."""
    return int((hour_minimum(predicted) < bound).sum())


def shortfall_hz(predicted: np.ndarray, bound) -> float:
    """How far the worst secured trip's prediction falls short of its hour's ``bound``
    (one number or [T]); 0 when every hour is secure."""
    return float(max(0.0, np.max(bound - hour_minimum(predicted), initial=-np.inf)))


@dataclasses.dataclass
class LoopOutcome:
    """How a branch-and-check loop (``check``, ``check-lazy``) ended."""

    status: str  # optimal | feasible | infeasible | no_incumbent
    incumbent: tuple | None  # (schedule, objective): the best secure schedule
    best_bound: float | None  # the best master bound
    rounds: list  # one log entry per master
    nodes: int
    message: str  # the last master's solver message
    source: str | None  # where the incumbent came from: "start", "round k"


def loop_solution(out: LoopOutcome, t0: float, first: float | None, root_lp: float | None,
                  info: SolveInfo, what: str, **common) -> Solution:
    """The Solution of a branch-and-check loop's outcome; ``what`` names the loop in the
    message of a loop without incumbent.  The caller adds the forward-pass fields."""
    if out.incumbent is None:
        status = stored_status(out.status)
        sol = failed_solution(status, out.message or f"{what} ended {status}",
                              time.perf_counter() - t0, root_lp=root_lp, info=info, **common)
        best = out.best_bound
        if root_lp is not None:
            best = root_lp if best is None else max(best, root_lp)
        sol.best_bound, sol.nodes = best, out.nodes
        return sol
    sched, objective = out.incumbent
    return solution(out.status, sched, objective, out.best_bound, t0, first,
                    out.nodes, out.message, root_lp=root_lp, info=info, **common)

"""The master problem both branch-and-check variants start from (:mod:`fscuc.milp.branch_check`,
:mod:`fscuc.milp.lazy`): the UC without a frequency constraint, the hours' polytopes and,
for largest-unit, the eq. (3) ``mu`` tie rule."""
from __future__ import annotations

import time
from dataclasses import dataclass

import mip

from fscuc.milp import embed as em
from fscuc.milp.deadline import FLOORS_S
from fscuc.milp.build import build
from fscuc.milp.settings import UCSettings
from fscuc.milp.uc import UCModel


@dataclass
class Master:
    uc: UCModel
    polys: list
    emb: em.Embedding  # holds mu and mu_none (largest-unit)
    mu: dict | None
    build_s: float


def build_master(system, day, cfg, backend, shed_cap_mw: float | None) -> Master:
    """The master on a fresh model of ``backend`` (``cfg``: the solve's settings)."""
    cfg = UCSettings.of(cfg)
    uc, _, binfo = build(system, day, None, cfg.replace(formulation="tight"), backend,
                         shed_cap_mw=shed_cap_mw)
    tb = time.perf_counter()
    polys = em.hour_polytopes(uc)
    emb = em.Embedding()
    mu = None
    if cfg.criterion == "largest-unit":  # mu_g = 1 iff g is the largest by eq. (3)
        for t in range(uc.hours):
            em.mu_tie_rule(uc, emb, t, polys[t])
        mu = emb.mu
    return Master(uc, polys, emb, mu, binfo["build_s"] + time.perf_counter() - tb)


def take_round(res: dict, rounds: list, lb: float) -> tuple[dict, float, str | None]:
    """Log one master solve in ``rounds``; returns ``(entry, best bound so far, stop)`` with
    ``stop`` "infeasible" (a relaxation is infeasible: so is the model), "no_incumbent"
    (nothing to check) or None."""
    entry = {"solve_s": round(res["wall_s"], 3), "status": res["status"],
             "objective": res["objective"], "bound": res["best_bound"]}
    rounds.append(entry)
    if res["status"] == "infeasible":
        return entry, lb, "infeasible"
    if res["best_bound"] is not None:
        lb = max(lb, res["best_bound"])
    return entry, lb, "no_incumbent" if res["objective"] is None else None


def proof_bound(objective: float, mip_gap: float) -> float:
    """The bound at which an incumbent of ``objective`` is proven within ``mip_gap``."""
    return objective - mip_gap * max(abs(objective), 1e-9)


def proven(incumbent: tuple | None, lb: float, mip_gap: float) -> bool:
    """The incumbent ``(schedule, objective)`` is within ``mip_gap`` of the bound ``lb``."""
    return incumbent is not None and lb > -float("inf") and \
        lb >= proof_bound(incumbent[1], mip_gap) - 1e-6


def root_lp(ctx, m) -> float | None:
    """The LP relaxation of ``m`` (a master, with its cuts so far) within the ``root_lp``
    share of ``ctx``'s limit: its objective is a valid lower bound (None if not optimal)."""
    if not ctx.cfg.root_lp:
        return None
    tr = time.perf_counter()
    out = None
    if ctx.relax(m, max(FLOORS_S["root_lp"], ctx.deadline.share_s("root_lp"))) == \
            mip.OptimizationStatus.OPTIMAL:
        out = float(m.objective_value)
    ctx.info.root_lp_s = time.perf_counter() - tr
    return out

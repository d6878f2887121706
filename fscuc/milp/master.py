"""The master problem both branch-and-check variants start from (:mod:`fscuc.milp.branch_check`,
:mod:`fscuc.milp.lazy`): the UC without a frequency constraint, the hours' polytopes and,
for largest-unit, the eq. (3) ``mu`` tie rule."""
from __future__ import annotations

import time
from dataclasses import dataclass

from fscuc.milp import embed as em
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


def proven(incumbent: tuple | None, lb: float, mip_gap: float) -> bool:
    """The incumbent ``(schedule, objective)`` is within ``mip_gap`` of the bound ``lb``."""
    return incumbent is not None and lb > -float("inf") and \
        incumbent[1] - lb <= mip_gap * max(abs(incumbent[1]), 1e-9) + 1e-6

"""One UC model on a fresh backend model: the UC of eq. (1), the proven shed cap and, for the
embedded formulations, the predictor's copies (``tight`` or ``paper``)."""
from __future__ import annotations

import time

import mip
import numpy as np

from fscuc.milp.backoff import hour_bounds
from fscuc.milp.embed import Embedding, hour_polytopes
from fscuc.milp.embed_paper import embed_paper
from fscuc.milp.embed_tight import embed_tight
from fscuc.milp.settings import UCSettings
from fscuc.milp.uc import UCModel, build_uc
from fscuc.types import Day, System, TrainedModel


def embed_network(uc: UCModel, net: TrainedModel, criterion: str, formulation: str,
                  tighten: bool, presolve: bool = True, cut_deadline: float | None = None,
                  bounds: str = "enumerate", bound_t: np.ndarray | None = None) -> Embedding:
    """Add the frequency constraint of ``net`` for every hour of ``uc``: the ``paper``
    formulation, or else the gated copies of ``tight`` (also what a ``check`` model exports).

    ``presolve`` (tight with tightening): drop copies proven always secure and fix off units
    (or mu) proven never secure.  ``bounds``: ``"enumerate"`` (exact over the hour's integer
    commitments, where the case is small enough and the features have no context) or
    ``"lp"`` (the hour's relaxation).  ``bound_t``: each hour's bound (default: from
    ``uc.settings.backoff_hz``, see :func:`fscuc.milp.backoff.hour_bounds`)."""
    polys = hour_polytopes(uc)
    if bound_t is None:
        bound_t = hour_bounds(net, uc.settings, uc.system, uc.day)
    if formulation == "paper":
        return embed_paper(uc, net, criterion, tighten, polys, Embedding(), bound_t)
    return embed_tight(uc, net, criterion, tighten, presolve and tighten, polys, Embedding(),
                       bound_t, cut_deadline, bounds == "enumerate")


def build(system: System, day: Day, model: TrainedModel | None, settings, backend,
          shed_cap_mw: float | None = None, cut_deadline: float | None = None
          ) -> tuple[UCModel, Embedding | None, dict]:
    """Build the UC (and the embedded predictor) on a fresh model of ``backend``; returns
    ``(uc, embedding or None, {"build_s"})``.

    ``shed_cap_mw``: a proven cap on the day's total shed load (see
    :func:`fscuc.milp.incumbent.shed_cap`); it becomes a row and narrows every copy's input
    region (shedding lets any commitment serve any load, which is what keeps neurons
    unstable)."""
    cfg = UCSettings.of(settings)
    m = backend.new_model(f"fscuc-uc-{day.name}")
    t0 = time.perf_counter()
    uc = build_uc(m, system, day, cfg)
    if shed_cap_mw is not None and cfg.shedding:
        uc.info["shed_cap_mw"] = float(shed_cap_mw)
        m.add_constr(mip.xsum(s for s in uc.shed if s is not None) <= float(shed_cap_mw),
                     name="shed_cap")
    emb = None
    if model is not None:
        emb = embed_network(uc, model, cfg.criterion, cfg.formulation,
                            cfg.bound_tightening and cfg.formulation == "tight",
                            cut_deadline=cut_deadline, bounds=cfg.bounds)
    return uc, emb, {"build_s": time.perf_counter() - t0}


def binaries(uc: UCModel, emb: Embedding | None) -> list[mip.Var]:
    """Every binary of the model: the commitment, mu, and the unstable neurons' (per copy
    and shared)."""
    out = [v for row in uc.u for v in row]
    if emb is not None:
        out += [v for mu in emb.mu.values() for v in mu]
        out += [a for c in emb.copies for layer in c.layers for kind, _, a in layer
                if kind == "relu"]
        out += [n[2] for hour in emb.shared.values() for n in hour.values() if n[0] == "relu"]
    return out

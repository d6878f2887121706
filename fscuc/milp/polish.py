"""The polish of an embedded model's solution: every binary fixed, the LP re-solved."""
from __future__ import annotations

import mip
import numpy as np

from fscuc.milp.build import binaries
from fscuc.milp.embed import Embedding
from fscuc.milp.rounds import Relax
from fscuc.milp.uc import UCModel


def polish_fixed(uc: UCModel, emb: Embedding | None, relax: Relax, time_limit_s: float,
                 fixed=None):
    """Fix every binary at its rounded value (of the solution, or of ``fixed``, a MIP start)
    and re-solve the LP: continuous values then satisfy the network equations to LP precision
    (no integrality-tolerance leak through big-M), and the dispatch is optimal for the
    commitment found.  Returns (schedule, copy outputs, objective), or None (the LP's status
    or error is then in ``uc.info["polish_status"]``)."""
    m = uc.model
    bins = binaries(uc, emb)
    saved = [(v, v.lb, v.ub) for v in bins]
    given = None if fixed is None else {id(v): val for v, val in fixed}
    try:
        for v in bins:
            val = float(np.rint(v.x if given is None else given.get(id(v), 0.0)))
            v.lb = v.ub = val
        st = relax(m, time_limit_s)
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

"""The core's calls into a backend beyond ``optimize``: the LP relaxation.

:class:`fscuc.protocols.Backend` declares ``new_model`` and ``optimize``;
:class:`fscuc.protocols.RelaxingBackend` adds ``relax(model, *, time_limit_s, threads)``,
which both built-in backends implement.  It is optional so that backends written before it
keep working: for those :func:`relax` solves the LP through python-mip itself (the models are
python-mip models), with no solver-specific handling (silencing, time-limit quirks).
"""
from __future__ import annotations

from typing import Any


def relax(backend: Any, model: Any, *, time_limit_s: float, threads: int):
    """Solve the LP relaxation of ``model`` in place (variable values and
    ``objective_value`` then hold the LP optimum); returns python-mip's
    ``OptimizationStatus``."""
    own = getattr(backend, "relax", None)
    if own is not None:
        return own(model, time_limit_s=time_limit_s, threads=threads)
    model.threads = int(threads)
    return model.optimize(relax=True, max_seconds=float(time_limit_s))

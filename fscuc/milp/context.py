"""One UC solve as one object: the case, the settings, the clock, the backend and the record.

:func:`fscuc.milp.solve.solve_uc` builds a :class:`UCSolve` once and hands it to the
formulation it picks; every part of the solve reads its settings, takes its time from its
:class:`~fscuc.milp.deadline.Deadline` and writes its :class:`~fscuc.milp.record.SolveInfo`.
A formulation that needs another whole solve (the stricter start) calls ``resolve``.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fscuc.milp.backend import relax
from fscuc.milp.backoff import hour_bounds
from fscuc.milp.deadline import Deadline
from fscuc.milp.record import SolveInfo
from fscuc.milp.settings import UCSettings
from fscuc.protocols import Progress, no_progress
from fscuc.types import Day, Solution, System, TrainedModel


@dataclass
class UCSolve:
    system: System
    day: Day
    net: TrainedModel | None
    cfg: UCSettings
    backend: Any
    deadline: Deadline
    info: SolveInfo
    progress: Progress = no_progress
    #: ``resolve(settings) -> Solution``: the same day solved again with other settings
    resolve: Callable[[UCSettings], Solution] | None = None
    #: [T] each hour's bound, ``net.bound + backoff_hz[t]``, computed when the solve is
    #: built (:func:`fscuc.milp.backoff.hour_bounds`: a back-off that does not fit the day
    #: or the model raises ParamError there); None without a network (a back-off is ignored)
    bound_t: np.ndarray | None = None

    def __post_init__(self):
        if self.bound_t is None and self.net is not None:
            self.bound_t = hour_bounds(self.net, self.cfg, self.system, self.day)

    @property
    def t0(self) -> float:
        return self.deadline.t0

    def optimize(self, model, time_limit_s: float, *, progress: bool = True) -> dict:
        """The MILP ``model`` with the solve's gap and threads (``progress``: report it)."""
        return self.backend.optimize(model, time_limit_s=time_limit_s,
                                     mip_gap=self.cfg.mip_gap, threads=self.cfg.threads,
                                     **({"progress": self.progress} if progress else {}))

    def relax(self, model, time_limit_s: float):
        """The LP relaxation of ``model``, solved in place (python-mip's status)."""
        return relax(self.backend, model, time_limit_s=time_limit_s, threads=self.cfg.threads)

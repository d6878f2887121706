"""The five component kinds a plugin can register, as Protocols.

Every component has a ``name`` (how a study refers to it), a ``version`` (part of every cache
key, so bumping it recomputes what the component produced) and ``check_params``, which turns
the component's TOML table into normalised parameters or raises :class:`fscuc.errors.ParamError`
naming the key and what is allowed.  The host adds the file and the table path to that message.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from fscuc.types import Labels, OperatingPoints, System, TrainedModel

#: ``progress(advance, total=None, **fields)``: a component reports work done; the runner
#: draws it (rich progress bar, incumbent and gap while solving).  Always safe to call.
Progress = Callable[..., None]


def no_progress(*_args: Any, **_kw: Any) -> None:
    """A progress callback that ignores everything."""


@runtime_checkable
class Component(Protocol):
    name: str
    version: str

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """Return normalised parameters (defaults filled in) or raise ``ParamError``."""


@runtime_checkable
class Simulator(Component, Protocol):
    """Simulates the loss of ``points.tripped`` at every operating point of a batch."""

    def simulate(
        self,
        system: System,
        points: OperatingPoints,
        params: Mapping[str, Any],
        progress: Progress = no_progress,
    ) -> Labels:
        """Return one label per point.  A sample that fails or diverges is returned with
        ``converged=False`` (and NaN metrics), never raised."""


@runtime_checkable
class Loss(Component, Protocol):
    """A training loss of (y, ŷ) for torch predictors."""

    def make(self, params: Mapping[str, Any]) -> Callable[[Any, Any], Any]:
        """Return ``fn(y, y_hat) -> scalar tensor`` (the mean over the batch)."""


@runtime_checkable
class Predictor(Component, Protocol):
    """Learns a frequency-security predictor from eq. (2) features."""

    #: True if ``fit`` uses a ``loss`` component (torch regressors); False for classifiers.
    uses_loss: bool

    def fit(
        self,
        x_train: np.ndarray,
        y_train: np.ndarray,
        x_val: np.ndarray,
        y_val: np.ndarray,
        *,
        params: Mapping[str, Any],
        loss: Callable[[Any, Any], Any] | None,
        limit_hz: float,
        system: System,
        seed: int,
        progress: Progress = no_progress,
    ) -> TrainedModel:
        """Train and return a :class:`TrainedModel` whose ``forward`` maps raw features."""


@runtime_checkable
class Backend(Component, Protocol):
    """A MILP solver reached through python-mip."""

    def new_model(self, name: str) -> Any:
        """Return an empty ``mip.Model`` bound to this solver."""

    def optimize(
        self,
        model: Any,
        *,
        time_limit_s: float,
        mip_gap: float,
        threads: int,
        progress: Progress = no_progress,
    ) -> dict[str, Any]:
        """Solve ``model`` and return ``{"status", "objective", "best_bound", "gap", "wall_s",
        "first_incumbent_s", "nodes"}``; ``status`` is one of ``optimal``, ``feasible``,
        ``no_incumbent``, ``infeasible``, ``unbounded``, ``error``."""


@runtime_checkable
class Executor(Component, Protocol):
    """Runs independent units of work (simulation batches, trainings, solves)."""

    def map(
        self,
        fn: Callable[[Any], Any],
        tasks: Iterable[Any],
        *,
        jobs: int,
        params: Mapping[str, Any] | None = None,
        progress: Progress = no_progress,
    ) -> Iterator[tuple[int, Any]]:
        """Yield ``(task_index, result)`` as tasks finish; a failed task yields its exception
        as the result instead of raising.  ``fn`` and tasks must be picklable; ``params`` are
        the executor's own options (already passed through ``check_params``)."""


KINDS: dict[str, type] = {
    "simulator": Simulator,
    "loss": Loss,
    "predictor": Predictor,
    "backend": Backend,
    "executor": Executor,
}

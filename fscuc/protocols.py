"""The five component kinds a plugin can register, as Protocols.

Every component has a ``name`` (how a study refers to it), a ``version`` (part of every cache
key, so bumping it recomputes what the component produced) and ``check_params``, which turns
the component's TOML table into normalised parameters or raises :class:`fscuc.errors.ParamError`
naming the key and what is allowed.  The host adds the file and the table path to that message.
"""
from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any, Generic, Protocol, runtime_checkable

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
    """A MILP solver reached through python-mip.

    fscuc solves one model several times (root rounds, branch-and-check masters, polish
    LPs): every call's ``time_limit_s`` counts from that call, and the backend hides any
    solver quirk that says otherwise.  A backend may also implement ``relax`` (see
    :class:`RelaxingBackend`); without it fscuc solves LP relaxations through python-mip
    itself (``model.threads = threads; model.optimize(relax=True, max_seconds=...)``)."""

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
        """Solve ``model`` with ``threads`` threads and at most ``time_limit_s`` seconds
        from this call, and return ``{"status", "objective", "best_bound", "gap", "wall_s",
        "first_incumbent_s", "nodes"}`` (optionally ``"message"`` and ``"log"``, a list of
        ``(wall s, bound, incumbent)``); ``status`` is one of ``optimal``, ``feasible``,
        ``no_incumbent``, ``infeasible``, ``unbounded``, ``error``."""


@runtime_checkable
class RelaxingBackend(Backend, Protocol):
    """A backend that also solves LP relaxations itself (both built-in backends do).
    Optional: registration checks only :class:`Backend`; fscuc calls ``relax`` when the
    backend has it (:func:`fscuc.milp.backend.relax`)."""

    def relax(self, model: Any, *, time_limit_s: float, threads: int) -> Any:
        """Solve the LP relaxation of ``model`` in place (its variable values and
        ``objective_value`` then hold the LP optimum) with ``threads`` threads and at most
        ``time_limit_s`` seconds from this call; return python-mip's
        ``OptimizationStatus``.  May raise: fscuc records the fault."""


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


# -- conformance: what a registered object lacks, by name ----------------------------------
# ``isinstance`` with a runtime_checkable Protocol looks at member names only; fscuc calls a
# method's positional parameters by position and its keyword-only ones by keyword, leaving
# out those with a default, so that is what a signature must accept.

_P = inspect.Parameter
_SLOTS = (_P.POSITIONAL_ONLY, _P.POSITIONAL_OR_KEYWORD)


def _members(protocol: type) -> tuple[list[str], dict[str, inspect.Signature]]:
    """The attributes and the methods (signatures without ``self``) a Protocol declares."""
    attrs: list[str] = []
    methods: dict[str, inspect.Signature] = {}
    for cls in reversed(protocol.__mro__):
        if cls in (object, Protocol, Generic):
            continue
        attrs += [a for a in vars(cls).get("__annotations__", {}) if a not in attrs]
        for name, fn in vars(cls).items():
            if inspect.isfunction(fn) and not name.startswith("_"):
                sig = inspect.signature(fn)
                methods[name] = sig.replace(parameters=list(sig.parameters.values())[1:])
    return attrs, methods


def render(name: str, sig: inspect.Signature) -> str:
    """``map(fn, tasks, *, jobs, params, progress)``: names only, as the README writes them."""
    out: list[str] = []
    for p in sig.parameters.values():
        if p.kind is _P.KEYWORD_ONLY and "*" not in out:
            out.append("*")
        out.append(p.name)
    return f"{name}({', '.join(out)})"


def _quoted(what: str, names: list[str]) -> str:
    return f"{what}{'s' if len(names) > 1 else ''} {', '.join(repr(n) for n in names)}"


def _unfilled(params: list[inspect.Parameter], expected: list[inspect.Parameter]) -> list[str]:
    """Required parameters of an implementation that fscuc's calls do not always fill."""
    n_always = sum(p.kind in _SLOTS and p.default is _P.empty for p in expected)
    always_kw = {p.name for p in expected if p.kind is _P.KEYWORD_ONLY and p.default is _P.empty}
    slots = [p for p in params if p.kind in _SLOTS]
    out = []
    for p in params:
        if p.default is not _P.empty or p.kind in (_P.VAR_POSITIONAL, _P.VAR_KEYWORD):
            continue
        by_position = p.kind in _SLOTS and slots.index(p) < n_always
        by_keyword = p.kind is not _P.POSITIONAL_ONLY and p.name in always_kw
        if not (by_position or by_keyword):
            out.append(p.name)
    return out


def signature_problems(impl: inspect.Signature, expected: inspect.Signature) -> list[str]:
    """How ``impl`` fails to accept fscuc's calls of a method declared as ``expected``."""
    params = list(impl.parameters.values())
    kinds = {p.kind for p in params}
    exp = list(expected.parameters.values())
    exp_pos = [p for p in exp if p.kind in _SLOTS]
    problems = []
    n_slots = sum(p.kind in _SLOTS for p in params)
    if _P.VAR_POSITIONAL not in kinds and n_slots < len(exp_pos):
        problems.append("has no " + _quoted("positional parameter",
                                            [p.name for p in exp_pos[n_slots:]]))
    if _P.VAR_KEYWORD not in kinds:
        names = {p.name for p in params if p.kind not in (_P.POSITIONAL_ONLY, _P.VAR_POSITIONAL)}
        missing = [p.name for p in exp if p.kind is _P.KEYWORD_ONLY and p.name not in names]
        if missing:
            problems.append("has no " + _quoted("keyword", missing))
    unfilled = _unfilled(params, exp)
    if unfilled:
        problems.append(f"requires {', '.join(map(repr, unfilled))}, which fscuc does not "
                        f"always pass")
    return problems


def _title(comp: Any, kind: str) -> str:
    name = getattr(comp, "name", None)
    cls = type(comp).__name__
    return f"{kind} {name!r} ({cls})" if isinstance(name, str) else f"{kind} ({cls})"


def conformance(comp: Any, kind: str) -> str | None:
    """Why ``comp`` is not a ``kind`` component, naming what it lacks and which method
    signature differs from the Protocol's and how; None if it is one."""
    if isinstance(comp, type):
        return (f"{kind} {comp.__name__} is a class; register an instance: "
                f"register({comp.__name__}())")
    attrs, methods = _members(KINDS[kind])
    lacks = [a for a in attrs if not hasattr(comp, a)]
    wrong = []
    for name, expected in methods.items():
        fn = getattr(comp, name, None)
        if not callable(fn):
            lacks.append(render(name, expected))
            continue
        try:
            sig = inspect.signature(fn)
        except (TypeError, ValueError):  # not introspectable (C code): trust it
            continue
        problems = signature_problems(sig, expected)
        if problems:
            wrong.append(f"{name}() {' and '.join(problems)} (expected {render(name, expected)})")
    if "name" not in lacks and not isinstance(getattr(comp, "name", ""), str):
        wrong.append(f"name must be a string, got {comp.name!r}")
    if not lacks and not wrong:
        return None
    parts = ([f"lacks {', '.join(lacks)}"] if lacks else []) + wrong
    return _title(comp, kind) + (" " if lacks else ": ") + "; ".join(parts)

"""The fscuc hook specifications: the whole public plugin API.

A plugin is any module (or object) with functions decorated by ``fscuc.hookimpl`` whose names
are hooks below.  Distributions register plugins through the ``fscuc`` entry-point group::

    [project.entry-points.fscuc]
    my_sim = "my_package.plugin"

Each hook hands the plugin a ``register`` callback (the style of simonw/llm): call it once per
component (or, in :func:`fscuc_add_run_options`, once per option).  A component is an object
satisfying the matching Protocol in :mod:`fscuc.protocols`.  All hooks are called for every
plugin, one plugin at a time; none is ``firstresult`` because every plugin may contribute.  Two
components of one kind with the same name are an error naming both plugins.

What the host checks when it loads a plugin (``fscuc plugins`` shows the result): every
``fscuc_*`` hookimpl whose name is not a hook below is reported, each with its file and line
and the closest hook name; a plugin with no hookimpl at all (say, a hook function without
``@fscuc.hookimpl``) is listed as registering nothing, with the reason; each registered
component must have the Protocol's attributes and methods, with signatures that accept the
host's calls (positional parameters by position, keyword-only ones by keyword, ``**kwargs``
absorbing keywords); an exception raised by a hook or by the plugin's import is shown with
the plugin file and line it came from (:mod:`fscuc.blame`).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

hookspec = pluggy.HookspecMarker("fscuc")

Register = Callable[[Any], None]
#: ``register(*param_decls, **attrs)``: the arguments of a ``click.Option``.
RegisterOption = Callable[..., None]

# -- simulators ---------------------------------------------------------------------------


@hookspec
def fscuc_register_simulators(register: Register) -> None:
    """Register frequency-response simulators.

    :param register: call ``register(simulator)`` for each simulator; a simulator satisfies
        :class:`fscuc.protocols.Simulator`: ``name``, ``version``, ``check_params(params)`` and
        ``simulate(system, points, params, progress) -> Labels``, which simulates the trip of
        ``points.tripped[i]`` at every operating point and returns the nadir label (minimum over
        buses), COI nadir, RoCoF, quasi-steady-state frequency, time and bus of the nadir, a
        converged flag and wall seconds.  Samples that fail are returned unconverged.
    :return: nothing; results are passed through ``register``.
    """


# -- loss functions -----------------------------------------------------------------------


@hookspec
def fscuc_register_losses(register: Register) -> None:
    """Register training losses for torch predictors (eqs. 9-12 of the paper and others).

    :param register: call ``register(loss)`` for each loss; a loss satisfies
        :class:`fscuc.protocols.Loss`: ``name``, ``version``, ``check_params(params)`` and
        ``make(params) -> fn(y, y_hat)`` returning the batch-mean loss as a torch scalar.
    :return: nothing; results are passed through ``register``.
    """


# -- predictors ---------------------------------------------------------------------------


@hookspec
def fscuc_register_predictors(register: Register) -> None:
    """Register frequency-security predictors.

    :param register: call ``register(predictor)`` for each predictor; a predictor satisfies
        :class:`fscuc.protocols.Predictor`: ``name``, ``version``, ``uses_loss``,
        ``check_params(params)`` and ``fit(x_train, y_train, x_val, y_val, *, params, loss,
        limit_hz, system, seed, progress) -> TrainedModel``.  The returned model must be a
        ReLU network over the raw feature vector (a single layer is a linear model), so the
        MILP can embed it exactly.
    :return: nothing; results are passed through ``register``.
    """


# -- MILP backends ------------------------------------------------------------------------


@hookspec
def fscuc_register_backends(register: Register) -> None:
    """Register MILP solver backends.

    :param register: call ``register(backend)`` for each backend; a backend satisfies
        :class:`fscuc.protocols.Backend`: ``name``, ``version``, ``check_params(params)``,
        ``new_model(name) -> mip.Model`` and ``optimize(model, *, time_limit_s, mip_gap,
        threads, progress) -> dict`` with status, objective, best bound, gap, wall seconds,
        time to first incumbent and nodes; every call's time limit counts from that call.
        Optionally ``relax(model, *, time_limit_s, threads) -> mip.OptimizationStatus``
        (:class:`fscuc.protocols.RelaxingBackend`), the LP relaxation solved in place;
        without it fscuc runs the LP through python-mip itself.
    :return: nothing; results are passed through ``register``.
    """


# -- executors ----------------------------------------------------------------------------


@hookspec
def fscuc_register_executors(register: Register) -> None:
    """Register executors that run independent units of work.

    :param register: call ``register(executor)`` for each executor; an executor satisfies
        :class:`fscuc.protocols.Executor`: ``name``, ``version``, ``check_params(params)`` and
        ``map(fn, tasks, *, jobs, params, progress)`` yielding ``(index, result)`` pairs as tasks
        finish (an exception object as the result of a failed task).  Executors never touch
        the store: the runner alone writes results.
    :return: nothing; results are passed through ``register``.
    """


# -- options of ``fscuc run`` -------------------------------------------------------------


@hookspec
def fscuc_add_run_options(register: RegisterOption) -> None:
    """Add options to ``fscuc run`` for an executor (as tox's ``tox_add_option``), e.g. the
    ``dask`` executor's ``--address`` and ``--workers``.

    :param register: call ``register(*param_decls, **attrs)`` once per option, with the
        arguments of :class:`click.Option`: the flags and, optionally, the parameter name
        (``register("--workers", "n_workers", type=click.IntRange(1, 4096), help=...)``;
        without one, click's: ``--address`` gives ``address``), then attributes such as
        ``type``, ``metavar``, ``help`` or ``is_flag``.  An option may not have a
        ``default``, be ``required`` or ``prompt``: a run that does not use the plugin must
        not notice it.  When the user gives the option, its value goes to ``check_params`` of
        the executor chosen with ``--executor`` (whichever plugin added the option), under
        the parameter name; an option not given is left out, so the executor's own default
        applies.  ``check_params`` validates the value; its ``ParamError`` is reported
        against ``--executor`` before anything runs.
    :return: nothing; options are passed through ``register``.

    Not ``firstresult``: called for every plugin, each time the host builds its registry
    (``fscuc run --help`` lists the options).  An option click refuses, one with a flag or
    parameter name that ``fscuc run`` or another plugin already has, or a hook that raises
    fails the plugin like any registration hook: it is listed as failed in ``fscuc plugins``
    with the reason and contributes nothing, and every other command and option keeps
    working.
    """

"""The public API for plugins: everything a plugin may import from fscuc, and nothing more.

A plugin imports from here (and ``fscuc.hookimpl``, also re-exported here); every other fscuc
module is internal and may change without notice.  The names below are stable for plugin
authors: they keep their meaning within a major version of fscuc.

* ``hookimpl`` -- decorate the plugin's ``fscuc_register_*`` functions with it
  (the hooks are documented in :mod:`fscuc.hookspecs` and ``docs/plugins.md``).
* The component Protocols -- ``Component``, ``Simulator``, ``Loss``, ``Predictor``,
  ``Backend``, ``Executor`` -- and the ``Progress`` callback type with its no-op default
  ``no_progress``.  A registered component must match its Protocol: names and signatures.
* The data types that cross the plugin boundary -- ``System`` (with ``Units``, ``WindFarms``,
  ``Network``), ``OperatingPoints``, ``Labels``, ``Layer``, ``TrainedModel``, ``Day``.
* Errors and parameter helpers for ``check_params`` -- ``ParamError(key, message)``,
  ``FscucError`` (a one-line user error), ``check_keys``, ``number``, ``choice``.
* The eq. (2) features -- ``features``, ``n_features``, ``FEATURE_SETS``, ``largest_unit``
  (the tie rule of "the largest unit", ``TIE_TOL_MW``).
* Input checks -- ``check_training_data`` (a predictor's ``x``/``y``: float64, finite, long
  enough; returns the feature set) and ``check_points`` (a simulator's operating points are a
  valid pre-contingency state of the system, else ``FscucError``).

This module only re-exports; each object is the very one its home module defines.
"""
from __future__ import annotations

from fscuc import hookimpl
from fscuc.checks import MIN_TRAIN_SAMPLES, check_training_data
from fscuc.errors import FscucError, ParamError, check_keys, choice, number
from fscuc.protocols import (Backend, Component, Executor, Loss, Predictor, Progress,
                             RelaxingBackend, Simulator, no_progress)
from fscuc.system.features import FEATURE_SETS, features, largest_unit, n_features
from fscuc.system.sampler import check_points
from fscuc.types import (TIE_TOL_MW, Day, Labels, Layer, Network, OperatingPoints, System,
                         TrainedModel, Units, WindFarms)

__all__ = [
    # hooks
    "hookimpl",
    # component Protocols
    "Component", "Simulator", "Loss", "Predictor", "Backend", "RelaxingBackend", "Executor",
    "Progress", "no_progress",
    # data types
    "System", "Units", "WindFarms", "Network", "OperatingPoints", "Labels", "Layer",
    "TrainedModel", "Day",
    # errors and parameter helpers
    "FscucError", "ParamError", "check_keys", "number", "choice",
    # eq. (2) features
    "features", "n_features", "FEATURE_SETS", "largest_unit", "TIE_TOL_MW",
    # input checks
    "check_training_data", "MIN_TRAIN_SAMPLES", "check_points",
]

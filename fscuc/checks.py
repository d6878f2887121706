"""Checks on what plugins hand back, before anything is stored.

A plugin's output is input to the host: a wrong shape, a NaN weight or a schedule of the
wrong size is reported against the plugin by name and never reaches the store.
"""
from __future__ import annotations

import numpy as np

from fscuc.errors import FscucError, ParamError
from fscuc.system.features import FEATURE_SETS, n_features
from fscuc.types import Labels, Solution, System, TrainedModel

#: Fewest training samples a built-in predictor accepts.
MIN_TRAIN_SAMPLES = 10

LABEL_FIELDS = ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s", "nadir_bus",
                "converged", "wall_s")


class PluginOutputError(FscucError):
    pass


def check_labels(labels: object, n: int, plugin: str) -> Labels:
    """Shapes right, and every sample marked converged has a finite nadir.  A NaN nadir
    with ``converged=True`` is a bug in the plugin, reported as one: quietly marking it
    unconverged would hide the bug (an unconverged sample is allowed any nadir)."""
    if not isinstance(labels, Labels):
        raise PluginOutputError(f"simulator {plugin!r} returned {type(labels).__name__}, "
                                f"expected fscuc.types.Labels")
    for name in LABEL_FIELDS:
        arr = np.asarray(getattr(labels, name))
        if arr.shape != (n,):
            raise PluginOutputError(f"simulator {plugin!r}: Labels.{name} has shape "
                                    f"{arr.shape}, expected ({n},)")
    labels.converged = np.asarray(labels.converged, dtype=bool)
    bad = np.flatnonzero(labels.converged & ~np.isfinite(np.asarray(labels.nadir_hz, float)))
    if len(bad):
        shown = ", ".join(str(i) for i in bad[:10]) + (", …" if len(bad) > 10 else "")
        raise PluginOutputError(f"simulator {plugin!r} returned converged=True with a "
                                f"non-finite nadir_hz at {len(bad)} of {n} samples "
                                f"(indices {shown})")
    return labels


def check_model(model: object, n_features: int, plugin: str) -> TrainedModel:
    if not isinstance(model, TrainedModel):
        raise PluginOutputError(f"predictor {plugin!r} returned {type(model).__name__}, "
                                f"expected fscuc.types.TrainedModel")
    if not model.layers:
        raise PluginOutputError(f"predictor {plugin!r} returned a model with no layers")
    width = n_features
    for i, layer in enumerate(model.layers):
        w, b = np.asarray(layer.weight), np.asarray(layer.bias)
        if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
            raise PluginOutputError(f"predictor {plugin!r}: layer {i} has weight {w.shape} and "
                                    f"bias {b.shape}, expected [*, {width}] and [*]")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise PluginOutputError(f"predictor {plugin!r}: layer {i} has non-finite weights "
                                    f"(training diverged?)")
        width = w.shape[0]
    if width != 1:
        raise PluginOutputError(f"predictor {plugin!r}: the last layer has {width} outputs, "
                                f"expected 1")
    if model.output not in ("nadir_hz", "score") or not np.isfinite(model.bound):
        raise PluginOutputError(f"predictor {plugin!r}: output {model.output!r} with bound "
                                f"{model.bound!r}; expected 'nadir_hz' or 'score' and a finite "
                                f"bound")
    return model


def check_solution(sol: object, hours: int, units: int, plugin: str) -> Solution:
    if not isinstance(sol, Solution):
        raise PluginOutputError(f"backend {plugin!r}: solve returned {type(sol).__name__}, "
                                f"expected fscuc.types.Solution")
    if sol.commitment is not None:
        for name in ("commitment", "dispatch_mw"):
            arr = np.asarray(getattr(sol, name))
            if arr.shape != (hours, units) or not np.all(np.isfinite(arr)):
                raise PluginOutputError(f"backend {plugin!r}: schedule {name} has shape "
                                        f"{arr.shape} or non-finite values, expected "
                                        f"({hours}, {units})")
    return sol


# -- for predictor plugins: what ``fit`` receives -------------------------------------------

def feature_set_of(n_cols: int, system: System) -> str:
    """Which eq. (2) feature set a matrix with ``n_cols`` columns belongs to."""
    for fs in FEATURE_SETS:
        if n_features(system.units.count, fs) == n_cols:
            return fs
    raise ParamError("features", f"{n_cols} columns match no feature set for "
                                 f"{system.units.count} units (allowed: {', '.join(FEATURE_SETS)})")


def check_training_data(x, y, system: System, *, what: str = "training",
                        min_samples: int = MIN_TRAIN_SAMPLES) -> tuple[np.ndarray, np.ndarray, str]:
    """Float64 ``(x, y, feature_set)`` of a predictor's training data, or ParamError."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if x.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ParamError("samples", f"{what} features and labels disagree in length")
    if x.shape[0] < min_samples:
        raise ParamError("samples", f"{x.shape[0]} {what} samples; at least {min_samples} "
                                    f"are needed")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ParamError("samples", f"{what} data contain NaN or inf (drop unconverged samples)")
    return x, y, feature_set_of(x.shape[1], system)

"""Pytest fixtures for plugin authors, loaded through fscuc's ``pytest11`` entry point.

pytest loads them by itself wherever fscuc and pytest are installed together (``pip install
fscuc[test]``; pytest is not a dependency of a plain install).  A plugin's own tests get a
small real system and dataset without touching fscuc internals::

    def test_my_simulator(fscuc_system, fscuc_points):
        labels = MySimulator().simulate(fscuc_system, fscuc_points, {})
        assert labels.nadir_hz.shape == (len(fscuc_points),)

    def test_my_predictor(fscuc_system, fscuc_training_data):
        x, y, feature_set = fscuc_training_data
        model = MyPredictor().fit(x[:48], y[:48], x[48:], y[48:], params={}, loss=None,
                                  limit_hz=49.2, system=fscuc_system, seed=0)

Fixtures (all session-scoped): ``fscuc_registry``, ``fscuc_system``, ``fscuc_points``,
``fscuc_labels``, ``fscuc_training_data``, ``fscuc_day``.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest


class TrainingData(NamedTuple):
    """What a predictor's ``fit`` is given: eq. (2) features, nadir labels, their feature set."""

    x: np.ndarray  # float64 [n, F]
    y: np.ndarray  # float64 [n], nadir in Hz
    feature_set: str


@pytest.fixture(scope="session")
def fscuc_registry():
    """Every installed component, loaded through the ``fscuc`` entry points."""
    from fscuc.plugins import load_registry

    return load_registry()


@pytest.fixture(scope="session")
def fscuc_system():
    """The built-in ``ieee39-wind`` case."""
    from fscuc.system.case import load_system

    return load_system({"case": "ieee39-wind"}, Path("."))


@pytest.fixture(scope="session")
def fscuc_points(fscuc_system):
    """64 sampled operating points (seed 0), each tripping its largest unit."""
    from fscuc.system.sampler import check_sampler_params, sample_operating_points

    return sample_operating_points(fscuc_system, 64, 0, check_sampler_params({}))


@pytest.fixture(scope="session")
def fscuc_labels(fscuc_system, fscuc_points, fscuc_registry):
    """``swing`` labels of :func:`fscuc_points`."""
    swing = fscuc_registry.get("simulator", "swing")
    return swing.simulate(fscuc_system, fscuc_points, swing.check_params({}))


@pytest.fixture(scope="session")
def fscuc_day(fscuc_system):
    """The default 24-h UC day (3-7 GW load, four wind farms)."""
    from fscuc.system.day import check_day_params, make_day

    return make_day(fscuc_system, check_day_params({}))


@pytest.fixture(scope="session")
def fscuc_training_data(fscuc_system, fscuc_points, fscuc_labels) -> TrainingData:
    """``(x, y, feature_set)``: :func:`fscuc_points` as eq. (2) features (``paper`` set:
    commitment of the 10 units, then the tripped unit's output in its slot; [n, 20]) and
    their ``swing`` nadirs in Hz, unconverged samples dropped -- the arrays a predictor's
    ``fit`` receives (rows in sample order; split them as you need).  Both secure and
    insecure points at 49.2 Hz are present.  For another feature set call
    ``fscuc.api.features`` yourself: ``paper+context`` needs ``load_mw`` and ``wind_mw``,
    ``headroom`` needs ``load_mw`` and ``pmax_mw`` (``fscuc_system.units.pmax_mw``).
    """
    from fscuc.system.features import features

    ok = np.asarray(fscuc_labels.converged, dtype=bool)
    x = features(fscuc_points.commitment[ok], fscuc_points.dispatch_mw[ok],
                 fscuc_points.tripped[ok], feature_set="paper")
    y = np.asarray(fscuc_labels.nadir_hz, dtype=np.float64)[ok]
    return TrainingData(x, y, "paper")

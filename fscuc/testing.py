"""Pytest fixtures for plugin authors (auto-loaded through the ``pytest11`` entry point).

A plugin's own tests get a small real system and dataset without touching fscuc internals::

    def test_my_simulator(fscuc_system, fscuc_points):
        labels = MySimulator().simulate(fscuc_system, fscuc_points, {})
        assert labels.nadir_hz.shape == (len(fscuc_points),)
"""
from __future__ import annotations

from pathlib import Path

import pytest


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

"""The ``andes`` simulator plugin: registration without ANDES, and a few real ANDES runs.

The simulation tests need ANDES (``pip install 'fscuc[andes]'``) and are skipped without it;
each sample costs about a second, so the batch is tiny and simulated once per module.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from fscuc.errors import FscucError, ParamError
from fscuc.plugins import load_registry
from fscuc.protocols import Simulator
from fscuc.system.case import load_system
from fscuc.system.sampler import sample_operating_points
from fscuc.types import OperatingPoints

try:
    from fscuc_andes import plugin as andes_plugin
except ImportError:  # until the editable install is refreshed with the new package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "plugins"))
    from fscuc_andes import plugin as andes_plugin

F0 = 50.0


def _has_andes() -> bool:
    try:
        import andes  # noqa: F401
    except ImportError:
        return False
    return True


needs_andes = pytest.mark.skipif(not _has_andes(), reason="ANDES is not installed")


# -- without ANDES ------------------------------------------------------------------------


def test_registers_as_a_simulator():
    reg = load_registry(entry_points=False, extra={"andes": andes_plugin})
    sim = reg.get("simulator", "andes")
    assert isinstance(sim, Simulator)
    assert sim.name == "andes" and "andes" in sim.version


def test_missing_andes_is_a_one_line_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "andes", None)  # makes `import andes` raise ImportError
    with pytest.raises(FscucError, match=r"pip install 'fscuc\[andes\]'"):
        andes_plugin.AndesSimulator().check_params({})


@needs_andes
def test_check_params():
    sim = andes_plugin.AndesSimulator()
    p = sim.check_params({})
    assert p["tstep_s"] == 1 / 16 and p["processes"] == 2 and p["qss"] == "equilibrium"
    with pytest.raises(ParamError, match="tstep"):
        sim.check_params({"tstep": 0.01})  # misspelt key: did you mean tstep_s?
    with pytest.raises(ParamError, match="processes"):
        sim.check_params({"processes": 0})
    with pytest.raises(ParamError, match="qss"):
        sim.check_params({"qss": "steady"})


# -- with ANDES -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def case():
    pytest.importorskip("andes")
    system = load_system({"case": "ieee39-wind"}, Path("."))
    pts = sample_operating_points(system, 3, seed=11)
    # Append a no-trip copy of point 0.
    def cat(a):
        return np.concatenate([a, a[:1]])
    points = OperatingPoints(
        commitment=cat(pts.commitment), dispatch_mw=cat(pts.dispatch_mw),
        wind_mw=cat(pts.wind_mw), load_mw=cat(pts.load_mw),
        tripped=np.concatenate([pts.tripped, [-1]]))
    labels = andes_plugin.AndesSimulator().simulate(system, points, {"processes": 1})
    return system, points, labels


@needs_andes
def test_trip_gives_a_plausible_nadir(case):
    system, points, lab = case
    trip = slice(0, 3)
    assert lab.converged.all()
    assert lab.simulator == "andes"
    nadir = lab.nadir_hz[trip]
    assert np.all((nadir > 47.0) & (nadir < 49.9))
    assert np.all(lab.coi_nadir_hz[trip] >= nadir - 0.05)  # buses swing below the COI
    assert np.all((lab.qss_hz[trip] > nadir) & (lab.qss_hz[trip] < F0))
    assert np.all((lab.t_nadir_s[trip] > 0.5) & (lab.t_nadir_s[trip] < 10.0))
    tripped_bus = system.units.bus[points.tripped[trip]]
    assert np.all(lab.nadir_bus[trip] != tripped_bus)
    assert np.all(np.isin(lab.nadir_bus[trip], system.network.bus))
    # Initial RoCoF is the swing equation's -f0 P_lost / (2 sum H S) of the remaining units.
    rows = np.arange(3)
    p_lost = points.dispatch_mw[rows, points.tripped[trip]]
    stay = points.commitment[trip].astype(bool).copy()
    stay[rows, points.tripped[trip]] = False
    e_kin = (stay * system.units.h_s * system.units.mva).sum(axis=1)
    expected = -F0 * p_lost / (2.0 * e_kin)
    assert np.allclose(lab.rocof_hz_s[trip], expected, rtol=0.25)
    assert np.all(lab.wall_s > 0)


@needs_andes
def test_no_trip_is_flat(case):
    _, _, lab = case
    assert lab.converged[3]
    assert abs(lab.nadir_hz[3] - F0) < 1e-3
    assert abs(lab.qss_hz[3] - F0) < 1e-9
    assert abs(lab.rocof_hz_s[3]) < 1e-3


@needs_andes
def test_failures_are_unconverged_not_raised(case, monkeypatch):
    system, points, _ = case
    sim = andes_plugin.AndesSimulator()
    two = OperatingPoints(commitment=points.commitment[:2], dispatch_mw=points.dispatch_mw[:2],
                          wind_mw=points.wind_mw[:2], load_mw=points.load_mw[:2],
                          tripped=points.tripped[:2])
    # A frequency excursion beyond the divergence band, and the wall-clock guard.
    for params in ({"diverged_hz": 0.05}, {"timeout_s": 1e-3}):
        lab = sim.simulate(system, two, dict(params, processes=1))
        assert not lab.converged.any()
        assert np.isnan(lab.nadir_hz).all() and (lab.nadir_bus == -1).all()
    # A power flow that does not solve.
    import fscuc_andes.model as model

    monkeypatch.setattr(model, "_power_flow", lambda ss, system: False)
    lab = sim.simulate(system, two, {"processes": 1})
    assert not lab.converged.any() and np.isnan(lab.qss_hz).all()


@needs_andes
def test_two_processes_match_one(case):
    system, points, lab1 = case
    two = OperatingPoints(commitment=points.commitment[:2], dispatch_mw=points.dispatch_mw[:2],
                          wind_mw=points.wind_mw[:2], load_mw=points.load_mw[:2],
                          tripped=points.tripped[:2])
    lab2 = andes_plugin.AndesSimulator().simulate(system, two, {"processes": 2})
    assert lab2.converged.all()
    np.testing.assert_allclose(lab2.nadir_hz, lab1.nadir_hz[:2], atol=1e-9)
    np.testing.assert_array_equal(lab2.nadir_bus, lab1.nadir_bus[:2])



def test_a_threaded_process_does_not_fork_its_workers(monkeypatch):
    """A fork of a threaded process can deadlock in the child (pytest-xdist workers did)."""
    monkeypatch.setattr(andes_plugin.threading, "active_count", lambda: 1)
    assert andes_plugin._start_method() == "fork"
    monkeypatch.setattr(andes_plugin.threading, "active_count", lambda: 3)
    assert andes_plugin._start_method() == "forkserver"


@needs_andes
def test_workers_from_a_fork_server_match_one_process(case, monkeypatch):
    system, points, lab1 = case
    seen = []
    real = andes_plugin.mp.get_context
    monkeypatch.setattr(andes_plugin.threading, "active_count", lambda: 3)
    monkeypatch.setattr(andes_plugin.mp, "get_context",
                        lambda name=None: seen.append(name) or real(name))
    two = OperatingPoints(commitment=points.commitment[:2], dispatch_mw=points.dispatch_mw[:2],
                          wind_mw=points.wind_mw[:2], load_mw=points.load_mw[:2],
                          tripped=points.tripped[:2])
    lab2 = andes_plugin.AndesSimulator().simulate(system, two, {"processes": 2})
    assert seen == ["forkserver"] and lab2.converged.all()
    np.testing.assert_allclose(lab2.nadir_hz, lab1.nadir_hz[:2], atol=1e-9)

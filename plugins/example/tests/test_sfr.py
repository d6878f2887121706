"""The sfr simulator against the physics it models and the fscuc label contract."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import fscuc.api as fa
from fscuc_example.sfr import SfrSimulator

SIM = SfrSimulator()
LABEL_FIELDS = ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s", "nadir_bus",
                "converged", "wall_s")


def _run(system, points, **params):
    return SIM.simulate(system, points, SIM.check_params(params))


def _with_units(system, **fields):
    return dataclasses.replace(system, units=dataclasses.replace(system.units, **fields))


def test_labels_follow_the_contract(fscuc_system, fscuc_points):
    n = len(fscuc_points)
    lab = _run(fscuc_system, fscuc_points)
    assert isinstance(lab, fa.Labels)
    for name in LABEL_FIELDS:
        assert np.asarray(getattr(lab, name)).shape == (n,), name
    assert (lab.simulator, lab.simulator_version) == ("sfr", SIM.version)
    assert lab.converged.all()
    f0 = fscuc_system.f_nominal_hz
    assert np.all(lab.nadir_hz < f0) and np.all(lab.nadir_hz <= lab.qss_hz)
    assert np.array_equal(lab.nadir_hz, lab.coi_nadir_hz)
    assert np.all(lab.rocof_hz_s < 0) and np.all(lab.t_nadir_s > 0)
    assert np.all(lab.nadir_bus == -1) and np.all(lab.wall_s >= 0)


def _one(points, i):
    return fa.OperatingPoints(points.commitment[i:i + 1].copy(),
                              points.dispatch_mw[i:i + 1].copy(), points.wind_mw[i:i + 1].copy(),
                              points.load_mw[i:i + 1].copy(), points.tripped[i:i + 1].copy())


def test_larger_trip_lowers_the_nadir(fscuc_system, fscuc_points):
    """The same point, its tripped unit moved up to Pmax (wind backs down to balance)."""
    un = fscuc_system.units
    i = next(i for i in range(len(fscuc_points))
             if fscuc_points.dispatch_mw[i, fscuc_points.tripped[i]]
             < un.pmax_mw[fscuc_points.tripped[i]] - 50
             and fscuc_points.wind_mw[i].sum() > 60)
    base = _one(fscuc_points, i)
    bigger = _one(fscuc_points, i)
    g = int(base.tripped[0])
    bigger.dispatch_mw[0, g] += 50.0
    w = bigger.wind_mw[0]
    w -= 50.0 * w / w.sum()
    for method in ("analytical", "ode"):
        a, b = _run(fscuc_system, base, method=method), _run(fscuc_system, bigger, method=method)
        assert b.nadir_hz[0] < a.nadir_hz[0] - 1e-3, method
        assert b.rocof_hz_s[0] < a.rocof_hz_s[0] and b.qss_hz[0] < a.qss_hz[0]


def test_more_inertia_raises_the_nadir(fscuc_system, fscuc_points):
    heavy = _with_units(fscuc_system, h_s=fscuc_system.units.h_s * 1.5)
    a, b = _run(fscuc_system, fscuc_points), _run(heavy, fscuc_points)
    assert np.all(b.nadir_hz > a.nadir_hz)
    np.testing.assert_allclose(b.rocof_hz_s, a.rocof_hz_s / 1.5)
    np.testing.assert_allclose(b.qss_hz, a.qss_hz)  # inertia does not move the equilibrium


def test_closed_form_equals_the_ode(fscuc_system, fscuc_points):
    a = _run(fscuc_system, fscuc_points, method="analytical")
    o = _run(fscuc_system, fscuc_points, method="ode")
    np.testing.assert_allclose(o.nadir_hz, a.nadir_hz, atol=1e-7)
    np.testing.assert_allclose(o.t_nadir_s, a.t_nadir_s, atol=1e-5)
    np.testing.assert_array_equal(o.qss_hz, a.qss_hz)


def test_equilibrium_is_the_droop_balance(fscuc_system, fscuc_points):
    """qss: the lost power is shared by droop K and load damping D (no wind response here)."""
    lab = _run(fscuc_system, fscuc_points, wind_response="none")
    un, f0 = fscuc_system.units, fscuc_system.f_nominal_hz
    rows = np.arange(len(fscuc_points))
    post = fscuc_points.commitment.astype(bool)
    post[rows, fscuc_points.tripped] = False
    k = (post * un.pmax_mw / un.gov_r_pu).sum(axis=1)
    d = fscuc_system.load_damping_pu * fscuc_points.load_mw
    lost = fscuc_points.dispatch_mw[rows, fscuc_points.tripped]
    np.testing.assert_allclose(lab.qss_hz, f0 * (1 - lost / (k + d)), rtol=1e-12)


def test_headroom_limit_and_unsettled_systems(fscuc_system, fscuc_points):
    # Turbines limited to 80 % of their rating: the cap binds where little is spare.
    tight = _with_units(fscuc_system, gov_pmax_pu=np.full(fscuc_system.units.count, 0.8))
    free = _run(tight, fscuc_points, method="ode")
    capped = _run(tight, fscuc_points, method="ode", headroom="limit")
    assert capped.converged.all()
    assert np.all(capped.nadir_hz <= free.nadir_hz + 1e-9)
    binds = capped.qss_hz < free.qss_hz - 1e-6
    assert binds.any() and np.all(capped.nadir_hz[binds] < free.nadir_hz[binds] - 1e-3)
    np.testing.assert_array_equal(capped.nadir_hz[~binds], free.nadir_hz[~binds])
    # No damping and no headroom: nothing can stop the fall -> unconverged, NaN, not raised.
    stuck = dataclasses.replace(_with_units(fscuc_system, gov_pmax_pu=np.zeros(
        fscuc_system.units.count)), load_damping_pu=0.0)
    lab = _run(stuck, fscuc_points, method="ode", headroom="limit", wind_response="none")
    assert not lab.converged.any()
    assert np.isnan(lab.nadir_hz).all() and np.isnan(lab.qss_hz).all()


def test_no_event_is_flat(fscuc_system, fscuc_points):
    pts = _one(fscuc_points, 0)
    pts.tripped[:] = -1
    lab = _run(fscuc_system, pts)
    f0 = fscuc_system.f_nominal_hz
    assert lab.converged[0] and lab.nadir_hz[0] == f0 == lab.qss_hz[0] and lab.t_nadir_s[0] == 0


@pytest.mark.parametrize("params, key", [
    ({"method": "euler"}, "method"),
    ({"t_end_s": 0}, "t_end_s"),
    ({"headroom": "limit"}, "headroom"),  # the closed form cannot cap the governors
    ({"tend": 3}, "tend"),
])
def test_bad_params_are_param_errors(params, key):
    with pytest.raises(fa.ParamError) as exc:
        SIM.check_params(params)
    assert exc.value.key == key


def test_invalid_points_are_refused(fscuc_system, fscuc_points):
    pts = _one(fscuc_points, 0)
    pts.load_mw[0] += 100.0  # generation no longer meets load
    with pytest.raises(fa.FscucError, match="generation - load"):
        _run(fscuc_system, pts)

"""wecc179-wind, the second built-in case: it loads as its header documents, ``swing`` labels
its points (the reduced network path giving the direct path's labels), and ``andes`` builds
it from ``wecc/wecc_full`` and agrees with ``swing`` on a point."""
from __future__ import annotations

import importlib.util
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fscuc.errors import ParamError
from fscuc.system.case import CASES_DIR, load_system
from fscuc.system.sampler import sample_operating_points
from fscuc.types import OperatingPoints
from fscuc_swing import model as swing_model
from fscuc_swing import network
from fscuc_swing.plugin import SwingSimulator

ROOT = Path(__file__).resolve().parents[1]
CASE_FILE = CASES_DIR / "wecc179-wind.toml"
STUDY = ROOT / "studies" / "wecc179-wind.toml"
FIELDS = ("commitment", "dispatch_mw", "wind_mw", "load_mw", "tripped")
#: A point of the study's sampler (seed 0) that ANDES solves (a 4.1 GW trip of G17; swing
#: 49.335 Hz, andes 49.358 Hz with the case's loads, 49.500 Hz with constant impedance), and
#: the difference allowed: swing - andes MAE 0.034 Hz, bias +0.007 Hz, max 0.277 Hz on 207
#: points (session 16; constant impedance: MAE 0.185 Hz, max 0.518 Hz on 200).
ANDES_POINT = 5
ANDES_TOL_HZ = 0.06  # 0.022 here; 0.165 with constant-impedance loads
needs_andes = pytest.mark.skipif(importlib.util.find_spec("andes") is None,
                                 reason="ANDES is not installed")


@pytest.fixture(scope="module")
def system():
    return load_system({"case": "wecc179-wind"})


@pytest.fixture(scope="module")
def points(system):
    with open(STUDY, "rb") as fh:
        sampler = tomllib.load(fh)["dataset"]["sampler"]
    return sample_operating_points(system, 64, 0, sampler)


def test_case_loads_as_documented(system):
    assert system.name == "wecc179-wind" and system.f_nominal_hz == 50.0
    assert system.units.count == 29 and len(system.network.bus) == 131
    assert system.wind.name == ("W118", "W75", "W77", "W79", "W149", "W135")
    assert np.all(system.wind.capacity_mw == 4000.0)
    assert np.all(system.wind.synthetic_h_s == 0.0) and np.all(system.wind.droop_r_pu == 0.0)
    # Every branch is rated at its static AC limit base / x.
    net = system.network
    np.testing.assert_allclose(net.branch_rating_mw, 100.0 / net.branch_x_pu, rtol=1e-3)
    # The four equivalents are scaled to 6900 MVA, no unit is larger, Pmax = 1.2 x PG.
    units = system.units
    big = dict(zip(units.name, units.mva))
    assert all(big[g] == 6900.0 for g in ("G8", "G9", "G17", "G18"))
    assert units.mva.max() == 6900.0 and units.pmax_mw.sum() == pytest.approx(61328.8, abs=1)
    assert np.all(units.gov_r_pu == 0.05) and np.all(units.gov_pmax_pu == 1.1)


def test_header_lists_the_sources_and_every_value_names_one():
    text = CASE_FILE.read_text()
    header = text[:text.index("[case]")]
    for tag in ("[R]", "[D]", "[I]", "[C]", "[M]", "[A]"):
        assert re.search(rf"^#   {re.escape(tag)}  \S", header, re.M), tag
    for name in ("wecc.raw", "wecc_full.dyr", "defaults.py", "ieee39-wind.toml",
                 "bench_wecc.py"):
        assert name in header
    body = text[text.index("[units.G1]"):text.index("[wind.")]
    for line in body.splitlines():
        if "=" in line and not line.startswith(("bus =", "#")):
            assert re.search(r"#\s*(\[[RDICMA]\]|modified \(header\)|max\(Pmin)", line), line


def test_swing_labels_a_batch_on_both_sides_of_the_limit(system, points):
    labels = SwingSimulator().simulate(system, points, {})
    assert labels.converged.all()
    assert np.all(np.isfinite(labels.nadir_hz))
    assert np.all((labels.nadir_hz > 46.0) & (labels.nadir_hz < 50.0))
    below = np.mean(labels.nadir_hz < 49.2)
    assert 0.1 < below < 0.9


@pytest.mark.parametrize("case, all_buses", [("wecc179-wind", False), ("wecc179-wind", True),
                                             ("ieee39-wind", False)])
def test_reduced_network_path_gives_the_direct_labels(case, all_buses):
    # ieee39-wind with synthetic inertia and droop: the wind-bus terms are used too.
    over = {"wind": {"synthetic_h_s": 2.0, "droop_r_pu": 0.05}} if case == "ieee39-wind" else {}
    system = load_system({"case": case, **over})
    sampler = {"load_mw": [29500.0, 61400.0]} if case == "wecc179-wind" else {}
    pts = sample_operating_points(system, 40, 5, sampler)
    kw = dict(t_end_s=20.0, dt_s=0.025, t_trip_s=1.0, stop_after_nadir=True, hold_s=1.0,
              settle_hz=0.002, qss="equilibrium", wind_response=True, all_buses=all_buses)
    out = {m: swing_model.simulate_arrays(system, pts, method=m, **kw) for m in network.METHODS}
    np.testing.assert_allclose(out["reduced"]["nadir_hz"], out["direct"]["nadir_hz"], atol=1e-9)
    np.testing.assert_allclose(out["reduced"]["rocof_hz_s"], out["direct"]["rocof_hz_s"],
                               atol=1e-9)
    np.testing.assert_array_equal(out["reduced"]["nadir_bus"], out["direct"]["nadir_bus"])
    # The default: direct up to DIRECT_MAX_BUSES (ieee39-wind's stored labels), else reduced.
    assert (len(system.network.bus) <= network.DIRECT_MAX_BUSES) == (case == "ieee39-wind")


def _point(points: OperatingPoints, i: int) -> dict:
    return {k: getattr(points, k)[i] for k in FIELDS}


@pytest.fixture(scope="module")
def andes_params():
    pytest.importorskip("andes")
    from fscuc_andes.plugin import AndesSimulator

    return AndesSimulator().check_params({})


@needs_andes
def test_andes_agrees_with_swing_on_a_point(system, points, andes_params):
    from fscuc_andes.model import simulate_point

    res = simulate_point(system, _point(points, ANDES_POINT), andes_params)
    assert res["converged"], res["reason"]
    one = OperatingPoints(*(getattr(points, k)[ANDES_POINT:ANDES_POINT + 1] for k in FIELDS))
    swing = SwingSimulator().simulate(system, one, {})
    assert abs(swing.nadir_hz[0] - res["nadir_hz"]) < ANDES_TOL_HZ
    assert res["qss_hz"] == pytest.approx(swing.qss_hz[0], abs=0.05)


@needs_andes
def test_andes_keeps_the_full_order_turbine(points, andes_params):
    """The IEEEG1 keeps its own time constants: a case whose TGOV1 form is not their
    reduction is a case mismatch, not a silently different turbine."""
    from fscuc_andes.model import simulate_point

    other = load_system({"case": "wecc179-wind", "units": {"G3": {"gov_t1_s": 0.9}}})
    res = simulate_point(other, _point(points, ANDES_POINT), andes_params)
    assert not res["converged"]
    assert res["reason"].startswith("case: unit G3: gov_t1_s")


def test_large_quick_study_is_the_case_with_a_closed_loop():
    """studies/large-quick.toml loads: the 29-unit case, its sampler's load range on the
    day too, the two references and a learned case with closed-loop back-off rounds."""
    from fscuc.plugins import load_registry
    from fscuc.study import load_study

    study = load_study(ROOT / "studies" / "large-quick.toml", load_registry())
    assert study.system.units.count == 29 and study.system.name == "wecc179-wind"
    assert study.sampler["load_mw"] == [29500.0, 61400.0]
    assert (study.day["load_min_mw"], study.day["load_max_mw"]) == (29500, 61400)
    by_name = {c.name: c for c in study.cases}
    assert set(by_name) == {"a-no-constraint", "d-inertia-floor", "b-mlp16"}
    loop = by_name["b-mlp16"].closed_loop
    assert loop["rounds"] == 2 and loop["backoff"] and not loop["retrain"]


@needs_andes
def test_constant_power_loads_remove_most_of_the_gap_to_swing(system, points):
    """``load_voltage_exponent``: constant-impedance loads (2, ANDES' default) shed load as
    voltages sag after the trip, which swing does not model; with the case's mostly
    constant-power loads (0.5) and constant power (0) the nadir falls, toward swing's."""
    from fscuc_andes.model import simulate_point
    from fscuc_andes.plugin import AndesSimulator

    sim = AndesSimulator()
    assert "load_voltage_exponent" not in sim.check_params({})  # the cache keys stand
    with pytest.raises(ParamError, match="load_voltage_exponent"):
        sim.check_params({"load_voltage_exponent": 3})
    point = _point(points, ANDES_POINT)
    z = simulate_point(system, point, sim.check_params({"load_voltage_exponent": 2}))
    one = OperatingPoints(*(getattr(points, k)[ANDES_POINT:ANDES_POINT + 1] for k in FIELDS))
    swing = float(SwingSimulator().simulate(system, one, {}).nadir_hz[0])
    for params in ({}, {"load_voltage_exponent": 0}):
        p = simulate_point(system, point, sim.check_params(params))
        assert z["converged"] and p["converged"], (z["reason"], p["reason"])
        assert p["nadir_hz"] < z["nadir_hz"] - 0.02
        assert abs(p["nadir_hz"] - swing) < abs(z["nadir_hz"] - swing)

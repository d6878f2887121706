"""The built-in case, user case files, overrides and the UC day."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from fscuc.errors import ParamError
from fscuc.system.case import CASES_DIR, UNIT_FIELDS, list_cases, load_system
from fscuc.system.day import LOAD_SHAPE, check_day_params, make_day


@pytest.fixture(scope="module")
def system():
    return load_system({"case": "ieee39-wind"}, Path("."))


def test_builtin_case_contents(system):
    assert "ieee39-wind" in list_cases()
    u, w, net = system.units, system.wind, system.network
    assert system.f_nominal_hz == 50.0
    assert u.name == tuple(f"G{i}" for i in range(1, 11))
    assert u.bus.tolist() == list(range(30, 40))
    assert len(net.bus) == 39 and len(net.branch_from) == 46
    assert np.isclose(net.load_share.sum(), 1.0) and np.all(net.load_share >= 0)
    assert w.bus.tolist() == [2, 10, 20, 25] and np.all(w.capacity_mw == 900)
    assert np.all(w.synthetic_h_s == 0)  # no inertia from wind by default
    assert np.all(u.pmin_mw <= u.pmax_mw) and np.all(u.h_s > 0)
    # The bus-39 equivalent is modified to an ordinary unit (H = 4.5 s, 1100 MW).
    assert u.h_s[9] == 4.5 and u.pmax_mw[9] == 1100
    # Distinct marginal costs: no merit-order ties.
    assert len(set(u.cost_per_mwh.tolist())) == 10
    # The initial online output lies within limits.
    on = u.init_on
    assert np.all((u.init_p_mw[on] >= u.pmin_mw[on]) & (u.init_p_mw[on] <= u.pmax_mw[on]))


def test_same_inputs_same_system(system):
    again = load_system({"case": "ieee39-wind"}, Path("."))
    for a, b in ((system.units, again.units), (system.network, again.network)):
        for k, v in a.__dict__.items():
            assert np.array_equal(np.asarray(v), np.asarray(getattr(b, k)))


def test_overrides(system):
    s = load_system({"case": "ieee39-wind", "units": {"G10": {"h_s": 6.0, "pmin_mw": 100}},
                     "wind": {"synthetic_h_s": 2.0, "droop_r_pu": [0.05, 0, 0, 0.04]},
                     "load_damping_pu": 1.5, "f_nominal_hz": 60.0}, Path("."))
    assert s.units.h_s[9] == 6.0 and s.units.pmin_mw[9] == 100
    assert s.units.h_s[0] == system.units.h_s[0]
    assert np.all(s.wind.synthetic_h_s == 2.0)
    assert s.wind.droop_r_pu.tolist() == [0.05, 0, 0, 0.04]
    assert s.load_damping_pu == 1.5 and s.f_nominal_hz == 60.0
    s2 = load_system({"case": "ieee39-wind", "wind": {"W10": {"capacity_mw": 500}}}, Path("."))
    assert s2.wind.capacity_mw.tolist() == [900, 500, 900, 900]


@pytest.mark.parametrize("params, key, text", [
    ({"case": "ieee39"}, "case", "ieee39-wind"),
    ({"case": "ieee39-wind", "units": {"G11": {"h_s": 1}}}, "units.G11", "G1"),
    ({"case": "ieee39-wind", "units": {"G10": {"hs": 1}}}, "units.G10.hs", "h_s"),
    ({"case": "ieee39-wind", "units": {"G10": {"h_s": 0}}}, "units.G10.h_s", "range"),
    ({"case": "ieee39-wind", "units": {"G10": {"h_s": "big"}}}, "units.G10.h_s", "number"),
    ({"case": "ieee39-wind", "units": {"G2": {"pmin_mw": 700}}}, "units.G2.pmin_mw", "Pmax"),
    ({"case": "ieee39-wind", "units": {"G4": {"cost_per_mwh": -1}}}, "units.G4.cost_per_mwh",
     "range"),
    ({"case": "ieee39-wind", "units": {"G4": {"init_on": 1}}}, "units.G4.init_on", "true"),
    ({"case": "ieee39-wind", "wind": {"synthetic_h_s": [1, 2]}}, "wind.synthetic_h_s", "4"),
    ({"case": "ieee39-wind", "wind": {"inertia": 1}}, "wind.inertia", "synthetic_h_s"),
    ({"case": "ieee39-wind", "load_damping_pu": -1}, "load_damping_pu", "range"),
    ({"case": "ieee39-wind", "cases": "x"}, "cases", "case"),
    ({"case_file": "nope.toml"}, "case_file", "no such file"),
])
def test_bad_overrides(params, key, text):
    with pytest.raises(ParamError) as exc:
        load_system(params, Path("."))
    assert exc.value.key == key
    assert text in str(exc.value)


def _write_case(tmp_path: Path, drop: str | None = None) -> Path:
    text = (CASES_DIR / "ieee39-wind.toml").read_text()
    if drop:
        lines = text.splitlines()
        # Drop the field from unit G3's table only.
        start = lines.index("[units.G3]   # bus 32, nuclear [M]")
        for i in range(start, len(lines)):
            if lines[i].startswith(drop + " "):
                del lines[i]
                break
        text = "\n".join(lines)
    path = tmp_path / "mycase.toml"
    path.write_text(text)
    return path


def test_user_case_file(tmp_path, system):
    path = _write_case(tmp_path)
    s = load_system({"case_file": "mycase.toml"}, tmp_path)
    assert np.array_equal(s.units.h_s, system.units.h_s)
    s_abs = load_system({"case_file": str(path)}, Path("/"))
    assert s_abs.units.name == system.units.name


@pytest.mark.parametrize("field", ["h_s", "gov_t1_s", "cost_startup"])
def test_user_case_missing_column(tmp_path, field):
    _write_case(tmp_path, drop=field)
    with pytest.raises(ParamError) as exc:
        load_system({"case_file": "mycase.toml"}, tmp_path)
    assert exc.value.key == f"units.G3.{field}"
    assert "missing" in str(exc.value)


def test_case_file_documents_sources():
    data = tomllib.loads((CASES_DIR / "ieee39-wind.toml").read_text())
    assert set(UNIT_FIELDS) <= set(data["units"]["G1"])
    text = (CASES_DIR / "ieee39-wind.toml").read_text()
    for tag in ("MATPOWER", "ANDES", "[A]", "external-system equivalent"):
        assert tag in text


def test_default_day(system):
    day = make_day(system, {})
    assert day.hours == 24
    assert np.isclose(day.load_mw.min(), 3000) and np.isclose(day.load_mw.max(), 7000)
    assert int(np.argmax(day.load_mw)) == int(np.argmax(LOAD_SHAPE))
    assert day.wind_mw.shape == (24, 4)
    assert np.all(day.wind_mw >= 0) and np.all(day.wind_mw <= 900)
    assert np.allclose(day.wind_mw.mean(axis=0), 0.35 * 900)
    # Deterministic and feasible: net load never exceeds the committed fleet's capacity.
    again = make_day(system, {})
    assert np.array_equal(day.wind_mw, again.wind_mw)
    assert np.all(day.load_mw - day.wind_mw.sum(axis=1) < system.units.pmax_mw.sum())


def test_explicit_day(system):
    load = [4000.0 + 10 * h for h in range(6)]
    wind = [[100.0 * f] * 6 for f in range(4)]
    day = make_day(system, {"load_mw": load, "wind_mw": wind, "name": "d6"})
    assert day.hours == 6 and day.name == "d6"
    assert day.load_mw.tolist() == load
    assert day.wind_mw[:, 2].tolist() == [200.0] * 6
    scaled = make_day(system, {"load_min_mw": 2000, "load_max_mw": 5000,
                               "wind_capacity_factor": 0.1})
    assert np.isclose(scaled.load_mw.max(), 5000) and np.isclose(scaled.wind_mw.mean(), 90)


@pytest.mark.parametrize("params, key", [
    ({"load_min_mw": 8000}, "load_min_mw"),
    ({"load_mw": [1, "a"]}, "load_mw"),
    ({"wind_mw": [[1, 2], [3]]}, "wind_mw"),
    ({"hourz": 24}, "hourz"),
    ({"wind_capacity_factor": 2}, "wind_capacity_factor"),
])
def test_bad_day(params, key):
    with pytest.raises(ParamError) as exc:
        check_day_params(params)
    assert exc.value.key == key


def test_day_wind_shape_mismatch(system):
    with pytest.raises(ParamError) as exc:
        make_day(system, {"load_mw": [1000.0] * 3, "wind_mw": [[1.0, 2.0]] * 3})
    assert exc.value.key == "wind_mw"

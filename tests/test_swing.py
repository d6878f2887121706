"""Physics and contract tests of the built-in ``swing`` simulator."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fscuc.errors import FscucError, ParamError
from fscuc.plugins import load_registry
from fscuc.protocols import Simulator
from fscuc.system.case import load_system
from fscuc.system.sampler import expand_contingencies, sample_operating_points
from fscuc.types import OperatingPoints
from fscuc_swing import plugin as swing_plugin
from fscuc_swing.plugin import SwingSimulator

SIM = SwingSimulator()


@pytest.fixture(scope="module")
def system():
    return load_system({"case": "ieee39-wind"}, Path("."))


def _points(system, trip_mw, *, tripped=9, commitment=None, wind_mw=1000.0):
    """All (or the given) units online; unit ``tripped`` at ``trip_mw``, the rest sharing the
    remaining load in proportion to their ranges; wind spread over the farms."""
    u_data = system.units
    trip_mw = np.atleast_1d(np.asarray(trip_mw, dtype=np.float64))
    n, g = len(trip_mw), u_data.count
    u = np.ones((n, g), np.int8) if commitment is None else np.tile(commitment, (n, 1))
    load = 5000.0
    others = u.astype(bool).copy()
    others[:, tripped] = False
    rest = load - wind_mw - trip_mw
    lo = (others * u_data.pmin_mw).sum(1)
    span = (others * (u_data.pmax_mw - u_data.pmin_mw)).sum(1)
    a = (rest - lo) / span
    assert np.all((a >= 0) & (a <= 1))
    p = others * (u_data.pmin_mw + a[:, None] * (u_data.pmax_mw - u_data.pmin_mw))
    p[:, tripped] = trip_mw
    wind = np.full((n, 4), wind_mw / 4)
    return OperatingPoints(commitment=u, dispatch_mw=p, wind_mw=wind,
                           load_mw=p.sum(1) + wind.sum(1),
                           tripped=np.full(n, tripped, dtype=np.int64))


def test_component_contract():
    assert isinstance(SIM, Simulator)
    assert SIM.name == "swing" and SIM.version
    got = []
    swing_plugin.fscuc_register_simulators(got.append)
    assert len(got) == 1 and got[0].name == "swing"
    registry = load_registry(entry_points=False, extra={"swing": swing_plugin})
    assert registry.get("simulator", "swing").name == "swing"
    p = SIM.check_params({})
    assert p["t_end_s"] == 20.0 and p["stop_after_nadir"] is True


@pytest.mark.parametrize("params, key", [({"dt_s": 0}, "dt_s"), ({"t_end_s": 0.5}, "t_end_s"),
                                         ({"qss": "late"}, "qss"), ({"dtt": 1}, "dtt"),
                                         ({"stop_after_nadir": 1}, "stop_after_nadir")])
def test_bad_params(params, key):
    with pytest.raises(ParamError) as exc:
        SIM.check_params(params)
    assert exc.value.key == key


def test_no_power_lost_is_flat(system):
    # G10 online at 0 MW (its Pmin lowered to 0): tripping it loses inertia but no power.
    s = load_system({"case": "ieee39-wind", "units": {"G10": {"pmin_mw": 0.0}}}, Path("."))
    pts = _points(s, [0.0])
    lab = SIM.simulate(s, pts, {"t_end_s": 5.0, "stop_after_nadir": False})
    assert abs(lab.nadir_hz[0] - 50.0) < 1e-9 and abs(lab.coi_nadir_hz[0] - 50.0) < 1e-9
    assert abs(lab.rocof_hz_s[0]) < 1e-9 and abs(lab.qss_hz[0] - 50.0) < 1e-12
    none = _points(system, [800.0])
    none.tripped[:] = -1  # no event at all
    lab = SIM.simulate(system, none, {"t_end_s": 5.0, "stop_after_nadir": False})
    assert abs(lab.nadir_hz[0] - 50.0) < 1e-9 and lab.converged[0]


def test_qss_matches_droop_formula(system):
    """Without governor limits the settled deviation is exact:

    delta_f = -f0 * dP / (sum_i P_r,i / R_i + D_load * P_load)

    with dP the lost MW, P_r,i the MW rating (R on the MW rating, pu/pu), the sum over the
    units still online, D_load the load damping (pu/pu) and P_load the load (MW).  Machine
    damping acts on speeds relative to the COI, so it adds nothing in steady state.
    """
    pts = _points(system, [350.0, 500.0])
    lab = SIM.simulate(system, pts, {"t_end_s": 80.0, "stop_after_nadir": False, "qss": "end"})
    eq = SIM.simulate(system, pts, {})
    u = pts.commitment.astype(bool).copy()
    u[:, 9] = False
    k = (u * system.units.pmax_mw / system.units.gov_r_pu).sum(1)
    dp = pts.dispatch_mw[:, 9]
    expected = 50.0 * (1.0 - dp / (k + system.load_damping_pu * pts.load_mw))
    # No governor reaches its limit at these deviations (check the premise).
    x = 1.0 - expected / 50.0
    head = u * (system.units.pmax_mw - pts.dispatch_mw)
    assert np.all((u * system.units.pmax_mw / system.units.gov_r_pu) * x[:, None] <= head + 1e-9)
    assert np.all(np.abs(lab.qss_hz - expected) < 1e-3)
    assert np.all(np.abs(eq.qss_hz - expected) < 1e-9)


def test_qss_with_limits_matches_simulation(system):
    pts = sample_operating_points(system, 40, 5, {})
    end = SIM.simulate(system, pts, {"t_end_s": 120.0, "stop_after_nadir": False, "qss": "end"})
    eq = SIM.simulate(system, pts, {})
    assert np.all(np.abs(end.qss_hz - eq.qss_hz) < 1e-3)


def test_nadir_falls_with_lost_power(system):
    lab = SIM.simulate(system, _points(system, [400.0, 600.0, 800.0, 1000.0]), {})
    assert np.all(np.diff(lab.nadir_hz) < 0) and np.all(np.diff(lab.qss_hz) < 0)
    assert np.all(np.diff(lab.rocof_hz_s) < 0)
    assert np.all(lab.nadir_hz < 50) and np.all(lab.converged)
    assert np.all(lab.t_nadir_s > 0) and np.all(lab.nadir_bus != 39)  # not the tripped bus


def test_nadir_rises_with_inertia(system):
    pts = _points(system, [800.0])
    base = SIM.simulate(system, pts, {})
    heavy = load_system({"case": "ieee39-wind",
                         "units": {f"G{i}": {"h_s": 6.0} for i in range(1, 10)}}, Path("."))
    more = SIM.simulate(heavy, pts, {})
    assert more.nadir_hz[0] > base.nadir_hz[0] + 0.01
    assert more.rocof_hz_s[0] > base.rocof_hz_s[0]
    assert abs(more.qss_hz[0] - base.qss_hz[0]) < 1e-9  # inertia does not move the equilibrium


def test_wind_synthetic_inertia_and_droop(system):
    pts = _points(system, [900.0])
    base = SIM.simulate(system, pts, {})
    inertia = load_system({"case": "ieee39-wind", "wind": {"synthetic_h_s": 4.0}}, Path("."))
    lab_h = SIM.simulate(inertia, pts, {})
    assert lab_h.nadir_hz[0] > base.nadir_hz[0] and lab_h.rocof_hz_s[0] > base.rocof_hz_s[0]
    off = SIM.simulate(inertia, pts, {"wind_response": "none"})
    assert off.nadir_hz[0] == base.nadir_hz[0]
    droop = load_system({"case": "ieee39-wind", "wind": {"droop_r_pu": 0.05}}, Path("."))
    lab_d = SIM.simulate(droop, pts, {})
    assert lab_d.qss_hz[0] > base.qss_hz[0] and lab_d.nadir_hz[0] > base.nadir_hz[0]


def test_batch_equals_single_runs(system):
    pts = sample_operating_points(system, 12, 11, {})
    pts = expand_contingencies(pts, "every-online-unit")
    pick = np.arange(0, len(pts), max(1, len(pts) // 10))
    batch = SIM.simulate(system, pts, {})
    for i in pick:
        one = OperatingPoints(commitment=pts.commitment[i:i + 1],
                              dispatch_mw=pts.dispatch_mw[i:i + 1], wind_mw=pts.wind_mw[i:i + 1],
                              load_mw=pts.load_mw[i:i + 1], tripped=pts.tripped[i:i + 1])
        single = SIM.simulate(system, one, {})
        for f in ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s"):
            assert abs(getattr(single, f)[0] - getattr(batch, f)[i]) < 1e-9, f
        assert single.nadir_bus[0] == batch.nadir_bus[i]
    small = SIM.simulate(system, pts, {"batch_size": 7, "threads": 3})
    serial = SIM.simulate(system, pts, {"threads": 1})
    assert np.array_equal(serial.nadir_hz, batch.nadir_hz)
    assert np.allclose(small.nadir_hz, batch.nadir_hz, atol=1e-9, rtol=0)


def test_terminal_buses_give_the_all_bus_minimum(system):
    pts = expand_contingencies(sample_operating_points(system, 15, 2, {}), "every-online-unit")
    terminals = SIM.simulate(system, pts, {})
    every_bus = SIM.simulate(system, pts, {"buses": "all"})
    assert np.allclose(terminals.nadir_hz, every_bus.nadir_hz, atol=1e-9, rtol=0)
    assert np.all(terminals.nadir_bus != system.units.bus[pts.tripped])


def test_no_machine_left_is_unconverged(system):
    pts = _points(system, [500.0])
    only = np.zeros((1, 10), np.int8)
    only[0, 9] = 1
    one = OperatingPoints(commitment=only, dispatch_mw=np.where(only > 0, 800.0, 0.0),
                          wind_mw=np.zeros((1, 4)), load_mw=np.array([800.0]),
                          tripped=np.array([9]))
    both = OperatingPoints(
        commitment=np.vstack([one.commitment, pts.commitment]),
        dispatch_mw=np.vstack([one.dispatch_mw, pts.dispatch_mw]),
        wind_mw=np.vstack([one.wind_mw, pts.wind_mw]),
        load_mw=np.concatenate([one.load_mw, pts.load_mw]),
        tripped=np.concatenate([one.tripped, pts.tripped]))
    lab = SIM.simulate(system, both, {})
    assert lab.converged.tolist() == [False, True]
    assert np.isnan(lab.nadir_hz[0]) and np.isfinite(lab.nadir_hz[1])


def test_rejects_bad_points(system):
    pts = _points(system, [500.0])
    pts.dispatch_mw[0, 0] += 50.0  # unbalanced
    with pytest.raises(FscucError):
        SIM.simulate(system, pts, {})


def test_dataset_is_informative(system):
    """The quick dataset has >= 20 % of samples on each side of 49.2 Hz."""
    pts = sample_operating_points(system, 400, 0, {})
    lab = SIM.simulate(system, pts, {})
    assert lab.converged.all() and lab.simulator == "swing"
    below = np.mean(lab.nadir_hz < 49.2)
    assert 0.2 <= below <= 0.8
    assert np.all(lab.wall_s > 0)


def test_day_needs_the_frequency_constraint_and_can_meet_it(system):
    """On the default day a merit-order commitment with N-1 capacity and merit dispatch (what a
    UC without frequency constraint picks) violates 49.2 Hz in some hours, while committing
    every unit with outputs spread in proportion to their ranges is secure in every hour."""
    from fscuc.system.day import make_day
    from fscuc.system.features import largest_unit
    from fscuc.system.sampler import merit_order

    day = make_day(system, {})
    un = system.units
    order = merit_order(system)
    net = day.load_mw - day.wind_mw.sum(1)
    hours = day.hours

    def labels(u, p):
        wind = day.wind_mw * ((day.load_mw - p.sum(1)) / day.wind_mw.sum(1))[:, None]
        pts = OperatingPoints(commitment=u, dispatch_mw=p, wind_mw=wind,
                              load_mw=p.sum(1) + wind.sum(1), tripped=largest_unit(u, p))
        return SIM.simulate(system, pts, {}).nadir_hz

    u = np.zeros((hours, un.count), np.int8)
    p = np.zeros((hours, un.count))
    for t in range(hours):
        k = next(k for k in range(1, un.count + 1)
                 if un.pmax_mw[order[:k]].sum() - un.pmax_mw[order[:k]].max() >= net[t])
        on = order[:k]
        u[t, on] = 1
        p[t, on] = un.pmin_mw[on]
        rest = max(net[t] - p[t].sum(), 0.0)
        for g in on:  # merit-order dispatch
            add = min(rest, un.pmax_mw[g] - p[t, g])
            p[t, g] += add
            rest -= add
    merit = labels(u, p)
    assert np.sum(merit < 49.2) >= 3

    a = (np.maximum(net, un.pmin_mw.sum()) - un.pmin_mw.sum()) / (un.pmax_mw - un.pmin_mw).sum()
    spread = un.pmin_mw[None] + a[:, None] * (un.pmax_mw - un.pmin_mw)[None]
    secure = labels(np.ones((hours, un.count), np.int8), spread)
    assert np.all(secure >= 49.2)

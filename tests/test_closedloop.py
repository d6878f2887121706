"""Closed-loop validation re-simulates exactly the scheduled point: near-tie trips, the wind
as dispatched per farm, and the coverage of the training data."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fscuc.closedloop import farm_wind, near_tie_trips, schedule_points
from fscuc.coverage import schedule_features, support_share
from fscuc.store import Store, records
from fscuc.system.case import load_system
from fscuc.system.day import check_day_params, make_day
from fscuc.types import Solution


def _system_day():
    system = load_system({"case": "ieee39-wind"}, Path("."))
    return system, make_day(system, check_day_params({}))


def _schedule(system, day):
    """Hour 0: units 1 and 2 a near tie (0.4 MW apart); hour 1: an exact tie; the rest one
    clear largest unit.  Balanced against each hour's load with the wind as given."""
    T, G = day.hours, system.units.count
    u = np.zeros((T, G), np.int8)
    u[:, :6] = 1
    p = np.tile(system.units.pmin_mw, (T, 1)) * u
    p[0, 1], p[0, 2] = 500.0, 499.6
    p[1, 1], p[1, 2] = 480.0, 480.0
    p[2:, 0] = 700.0
    wind = day.wind_mw * 0.5
    shed = np.zeros(T)
    return u, p, shed, wind


def test_near_tie_trips_every_credible_largest_unit():
    u = np.array([[1, 1, 1, 0], [1, 1, 0, 1], [0, 0, 0, 0]])
    p = np.array([[300.0, 299.5, 100.0, 0], [200.0, 200.0, 0, 199.2], [0, 0, 0, 0]])
    rows, units = near_tie_trips(u, p, 1.0)
    assert rows.tolist() == [0, 0, 1, 1, 1] and units.tolist() == [0, 1, 0, 1, 3]
    rows, units = near_tie_trips(u, p, 0.0)  # exact ties still both count
    assert rows.tolist() == [0, 1, 1] and units.tolist() == [0, 0, 1]


def test_validation_trips_both_units_of_a_near_tie_hour_and_uses_the_farm_wind():
    system, day = _system_day()
    u, p, shed, wind = _schedule(system, day)
    hour, points = schedule_points(system, day, u, p, shed, wind, tie_mw=1.0)
    trips_h0 = points.tripped[hour == 0].tolist()
    assert trips_h0 == [1, 2]  # the eq. (3) largest first, then the near tie
    assert points.tripped[hour == 1].tolist() == [1, 2]
    assert (np.bincount(hour) == [2, 2] + [1] * (day.hours - 2)).all()
    # exactly the dispatched wind per farm, not a proportional split
    np.testing.assert_array_equal(points.wind_mw[hour == 5][0], wind[5])
    hour0, points0 = schedule_points(system, day, u, p, shed, wind, tie_mw=0.0)
    assert points0.tripped[hour0 == 0].tolist() == [1]
    # every-online-unit: one trip per online unit, no tie rule
    hour_e, points_e = schedule_points(system, day, u, p, shed, wind,
                                       criterion="every-online-unit")
    assert len(points_e) == int(u.sum())


def test_hourly_wind_of_older_stores_is_split_by_availability():
    system, day = _system_day()
    total = day.wind_mw.sum(axis=1) * 0.5
    np.testing.assert_allclose(farm_wind(day, total), day.wind_mw * 0.5)
    per_farm = day.wind_mw * np.linspace(0.2, 0.9, day.wind_mw.shape[1])
    assert farm_wind(day, per_farm) is not None
    np.testing.assert_array_equal(farm_wind(day, per_farm), per_farm)


def test_the_store_keeps_the_wind_per_farm(tmp_path):
    system, day = _system_day()
    u, p, shed, wind = _schedule(system, day)
    sol = Solution(status="optimal", objective=1.0, best_bound=1.0, gap=0.0, wall_s=0.1,
                   first_incumbent_s=0.1, nodes=0, root_lp=None, n_vars=1, n_binaries=1,
                   n_constraints=1, commitment=u, dispatch_mw=p, wind_used_mw=wind,
                   shed_mw=shed)
    store = Store(tmp_path / "s.duckdb")
    store.open_for_run()
    meta = records.SolveMeta(run_id="r", model_key=None, backend="cbc", backend_version="1",
                             formulation="check", criterion="largest-unit", settings={},
                             seed=None)
    records.write_solve(store, key="k", meta=meta, sol=sol, day=day,
                        unit_names=system.units.name, kinetic_energy=None, study_hash="h",
                        item="a")
    with store.transaction() as con:
        got = records.read_schedule(con, "k")
    store.close()
    np.testing.assert_array_equal(got[0], u)
    np.testing.assert_allclose(got[3], wind)


def test_coverage_is_the_share_inside_the_training_support():
    rng = np.random.default_rng(0)
    x_train = rng.uniform(0, 1, size=(400, 3))
    inside = x_train[:50] + 1e-4  # next to a training sample
    outside = inside + 5.0
    assert support_share(x_train, inside) == 1.0
    assert support_share(x_train, outside) == 0.0
    assert support_share(x_train, np.vstack([inside, outside])) == 0.5
    # fresh draws from the same distribution: about the quantile's share
    assert 0.85 <= support_share(x_train, rng.uniform(0, 1, size=(400, 3))) <= 1.0
    assert support_share(x_train[:2], inside) is None


def test_schedule_features_are_the_secured_trips():
    system, day = _system_day()
    u, p, _, wind = _schedule(system, day)
    x = schedule_features("headroom", "largest-unit", u, p, day.load_mw, wind,
                          system.units.pmax_mw)
    G = system.units.count
    assert x.shape == (day.hours, 3 * G + 1)
    assert x[0, G + 1] == 500.0 and x[2, G + 0] == 700.0  # the eq. (3) largest unit's slot
    xe = schedule_features("paper", "every-online-unit", u, p, day.load_mw, wind,
                           system.units.pmax_mw)
    assert xe.shape == (int(u.sum()), 2 * G)

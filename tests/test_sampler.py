"""The operating-point sampler, contingency expansion and point checks."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fscuc.errors import FscucError, ParamError
from fscuc.system.case import load_system
from fscuc.system.features import largest_unit
from fscuc.system.sampler import (check_points, check_sampler_params, expand_contingencies,
                                  merit_order, sample_operating_points)


@pytest.fixture(scope="module")
def system():
    return load_system({"case": "ieee39-wind"}, Path("."))


@pytest.fixture(scope="module")
def points(system):
    return sample_operating_points(system, 300, 7, {})


def test_deterministic_per_seed(system, points):
    again = sample_operating_points(system, 300, 7, {})
    other = sample_operating_points(system, 300, 8, {})
    for f in ("commitment", "dispatch_mw", "wind_mw", "load_mw", "tripped"):
        assert np.array_equal(getattr(points, f), getattr(again, f))
    assert not np.array_equal(points.load_mw, other.load_mw)


def test_points_respect_limits(system, points):
    u = system.units
    on = points.commitment > 0
    assert points.commitment.dtype == np.int8 and points.tripped.dtype == np.int64
    assert np.all(on.sum(axis=1) >= 1)
    assert np.all(points.dispatch_mw[on] >= np.broadcast_to(u.pmin_mw, on.shape)[on] - 1e-6)
    assert np.all(points.dispatch_mw[on] <= np.broadcast_to(u.pmax_mw, on.shape)[on] + 1e-6)
    assert np.all(points.dispatch_mw[~on] == 0)
    assert np.all((points.wind_mw >= 0) & (points.wind_mw <= 900))
    assert np.all((points.load_mw >= 3000 - 1e-6) & (points.load_mw <= 7000 + 1e-6))
    assert np.allclose(points.dispatch_mw.sum(1) + points.wind_mw.sum(1), points.load_mw)
    assert np.array_equal(points.tripped, largest_unit(points.commitment, points.dispatch_mw))
    check_points(system, points)  # does not raise


def test_n1_headroom_and_min_sync(system, points):
    pmax = system.units.pmax_mw
    cap = points.commitment * pmax
    sync = points.dispatch_mw.sum(1)
    assert np.all(cap.sum(1) - cap.max(1) >= sync - 1e-6)
    assert np.all(sync >= 0.3 * points.load_mw - 1e-6)


def test_merit_and_random_mix(system):
    merit = sample_operating_points(system, 200, 3, {"merit_share": 1.0, "extra_unit_prob": 0.0,
                                                     "reserve_share": 0.0})
    order = merit_order(system)
    assert system.units.name[order[0]] == "G1"  # cheapest: hydro
    ranks = np.argsort(order)
    # Merit commitment: the committed units are a prefix of the merit order.
    for row in merit.commitment[:50]:
        on_ranks = np.sort(ranks[row > 0])
        assert np.array_equal(on_ranks, np.arange(len(on_ranks)))
    rand = sample_operating_points(system, 200, 3, {"merit_share": 0.0})
    prefix = [np.array_equal(np.sort(ranks[r > 0]), np.arange(r.sum())) for r in rand.commitment]
    assert np.mean(prefix) < 0.5


def test_wind_max_mw(system):
    pts = sample_operating_points(system, 100, 1, {"wind_max_mw": [0, 100, 900, 900]})
    assert np.all(pts.wind_mw[:, 0] == 0) and np.all(pts.wind_mw[:, 1] <= 100)


def test_sampler_params():
    p = check_sampler_params({})
    assert p["load_mw"] == [3000.0, 7000.0] and p["headroom_rule"] == "n-1"
    for bad, key in (({"load_mw": [7000, 3000]}, "load_mw"), ({"merit_share": 2}, "merit_share"),
                     ({"headroom_rule": "n-2"}, "headroom_rule"), ({"lod_mw": 1}, "lod_mw")):
        with pytest.raises(ParamError) as exc:
            check_sampler_params(bad)
        assert exc.value.key == key


def test_expand_every_online_unit(points):
    ex = expand_contingencies(points, "every-online-unit")
    assert len(ex) == int(points.commitment.sum())
    assert np.all(ex.commitment[np.arange(len(ex)), ex.tripped] == 1)
    assert np.array_equal(np.bincount(ex.group, minlength=len(points)),
                          points.commitment.sum(1))
    assert np.array_equal(ex.load_mw, points.load_mw[ex.group])
    same = expand_contingencies(points, "largest")
    assert same is points
    with pytest.raises(ParamError):
        expand_contingencies(points, "all")


def _bad(points, **changes):
    arrays = {f.name: None if getattr(points, f.name) is None else getattr(points, f.name).copy()
              for f in dataclasses.fields(points)}
    for key, fn in changes.items():
        arrays[key] = fn(arrays[key])
    return type(points)(**arrays)


def _set(idx, value):
    def fn(a):
        a[idx] = value
        return a
    return fn


@pytest.mark.parametrize("name, changes, text", [
    ("above pmax", {"dispatch_mw": _set((0, 0), 5000.0)}, "outside"),
    ("offline dispatched", {"commitment": _set((0, slice(None)), 1)}, None),
    ("nan", {"wind_mw": _set((1, 0), np.nan)}, "not finite"),
    ("no unit", {"commitment": _set(2, 0), "dispatch_mw": _set(2, 0.0)}, "no unit"),
    ("mismatch", {"load_mw": _set(3, 1.0)}, "generation - load"),
    ("shape", {"tripped": lambda a: a[:-1]}, "shape"),
    ("tripped offline", {"tripped": _set(0, 99)}, "tripped"),
])
def test_bad_points_rejected(system, points, name, changes, text):
    bad = _bad(points, **changes)
    with pytest.raises(FscucError) as exc:
        check_points(system, bad)
    msg = str(exc.value)
    assert "\n" not in msg
    if text:
        assert text in msg


def test_mixed_headroom_rule_covers_points_the_n1_rule_never_draws():
    """``headroom_rule = "mixed"``: about half of the samples keep the reserve rule only, so
    some have less headroom on the other units than the largest output (R < 1), as the UC
    without a reserve rule chooses; ``n-1`` never draws one.  The n-1 stream is unchanged."""
    from fscuc.system.case import load_system
    from fscuc.system.sampler import check_sampler_params, sample_operating_points

    system = load_system({"case": "ieee39-wind"}, Path("."))
    pmax = system.units.pmax_mw

    def ratio(points):
        u, p = points.commitment, points.dispatch_mw
        rows = np.arange(len(p))
        lost = p[rows, points.tripped]
        room = (u * pmax - p).sum(axis=1) - (pmax[points.tripped] - lost)
        return room / lost

    n1 = sample_operating_points(system, 400, 3, check_sampler_params({}))
    mixed = sample_operating_points(system, 400, 3,
                                    check_sampler_params({"headroom_rule": "mixed"}))
    assert (ratio(n1) >= 1 - 1e-9).all()
    assert 0.02 < (ratio(mixed) < 1).mean() < 0.6
    assert np.median(ratio(mixed)) < np.median(ratio(n1))
    again = sample_operating_points(system, 400, 3, check_sampler_params({"headroom_rule": "n-1"}))
    np.testing.assert_array_equal(again.dispatch_mw, n1.dispatch_mw)

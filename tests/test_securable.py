"""``fscuc securable``: which hours of a study's day can be secured at all (every unit online,
line limits, no shedding), and the least shedding found where none can."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fscuc.cli import main
from fscuc.securable import hour_security
from fscuc.types import Labels
from fscuc_mip.plugin import CbcBackend
from test_milp_exact import small_day, small_system

QUICK = Path(__file__).parent.parent / "studies" / "quick.toml"


def labels(nadir: np.ndarray) -> Labels:
    z = np.zeros(len(nadir))
    return Labels(nadir, nadir, z, z, z, np.zeros(len(nadir), int), np.ones(len(nadir), bool), z)


def lost_power_simulator(secure_up_to_mw: float):
    """A stand-in physics: the nadir falls 1 mHz per MW lost; secure (49.2 Hz) up to
    ``secure_up_to_mw``."""
    def simulate(system, points):
        lost = points.dispatch_mw[np.arange(len(points)), points.tripped]
        return labels(49.2 + 1e-3 * (secure_up_to_mw - lost))
    return simulate


def test_an_hour_is_secure_iff_a_dispatch_keeps_every_unit_below_the_secure_trip():
    system, day = small_system(), small_day(4)
    be = CbcBackend()
    # hour 2: 640 MW load, 30 MW wind, four units of 300/250/200/150 MW: the min-max
    # dispatch fills them like water, the largest output is (610 - 150) / 3 = 153.3 MW
    ok = hour_security(system, day, 2, simulate=lost_power_simulator(210.0), backend=be,
                       limit_hz=49.2)
    assert ok.feasible and ok.secure_unshed and ok.least_shed_mw == 0.0
    assert ok.best_largest_mw <= 210.0 + 1e-6
    assert ok.best_largest_nadir_hz >= 49.2
    assert ok.best_largest_mw == pytest.approx((610.0 - 150.0) / 3, abs=1e-4)
    # the same hour when only trips up to 150 MW are secure: no unshed dispatch is (153.3 MW
    # at least); shedding until every unit fits under a 150 MW cap (600 of 610 MW)
    bad = hour_security(system, day, 2, simulate=lost_power_simulator(150.0), backend=be,
                        limit_hz=49.2)
    assert bad.feasible and not bad.secure_unshed
    assert bad.best_largest_nadir_hz < 49.2
    assert bad.cap_mw == pytest.approx(150.0)
    assert bad.least_shed_mw == pytest.approx(10.0, abs=1e-4)
    # random dispatches never make the best worse than the min-max one
    more = hour_security(system, day, 2, simulate=lost_power_simulator(150.0), backend=be,
                         limit_hz=49.2, samples=5, seed=1)
    assert more.best_largest_nadir_hz >= bad.best_largest_nadir_hz - 1e-12


def interior_simulator(best_p0_mw: float, hz_per_mw: float):
    """Every trip's nadir peaks when unit 0 runs at ``best_p0_mw``, an interior point that
    LP vertices miss: secure within (0.01 / hz_per_mw) MW of it."""
    def simulate(system, points):
        return labels(49.21 - hz_per_mw * np.abs(points.dispatch_mw[:, 0] - best_p0_mw))
    return simulate


def test_the_local_search_finds_an_interior_secure_dispatch():
    system, day = small_system(), small_day(4)
    be = CbcBackend()
    sim = interior_simulator(120.0, 1e-3)  # secure for 110 <= P_0 <= 130 MW
    plain = hour_security(system, day, 2, simulate=sim, backend=be, limit_hz=49.2, samples=3)
    assert not plain.secure_unshed and not plain.every_trip_secure_unshed  # P_0 = 153.3 or a bound
    found = hour_security(system, day, 2, simulate=sim, backend=be, limit_hz=49.2, samples=3,
                          climb=200)
    assert found.secure_unshed and found.every_trip_secure_unshed
    assert found.least_shed_mw == 0.0 and found.best_largest_nadir_hz >= 49.2
    # the search goes on past the limit: the room reported is the best found (peak 49.21 at
    # P_0 = 120 MW), not the first secure dispatch (49.200-49.201 within 1 MW of the edge)
    assert found.best_largest_nadir_hz > 49.209


def test_quick_day_peak(capsys):
    """The built-in day's 7 GW hour 18 (measured): the min-max dispatch and LP vertices do
    not secure even the largest unit's trip unshed (the line limits into bus 39 keep G10 at
    788 MW there), shedding does; hour 3 is easy."""
    main(["securable", str(QUICK), "--hours", "3,18", "--samples", "2", "--climb", "0",
          "--json"])
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    easy, peak = rows
    assert easy["hour"] == 3 and easy["secure_unshed"] and easy["every_trip_secure_unshed"]
    assert easy["least_shed_mw"] == 0.0 and easy["best_largest_nadir_hz"] >= 49.2
    assert peak["hour"] == 18 and peak["feasible"] and not peak["secure_unshed"]
    assert not peak["every_trip_secure_unshed"]
    assert peak["best_largest_nadir_hz"] < 49.2
    assert 0.0 < peak["least_shed_mw"] < 300.0


@pytest.mark.parametrize("argv, words", [
    (["--hours", "24"], ["--hours", "0-23"]),
    (["--hours", "x"], ["--hours", "integers"]),
    (["--simulator", "nope"], ["--simulator", "nope"]),
    (["--samples", "-1"], ["--samples"]),
])
def test_bad_flags_are_one_line_and_exit_2(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["securable", str(QUICK), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert all(w in err for w in words), err


def test_an_unconverged_trip_counts_as_insecure():
    system, day = small_system(), small_day(4)

    def never_converges(system, points):
        out = lost_power_simulator(1e4)(system, points)  # secure, but not converged
        out.converged[:] = False
        return out
    r = hour_security(system, day, 2, simulate=never_converges, backend=CbcBackend(),
                      limit_hz=49.2, climb=3)
    assert r.feasible and not r.secure_unshed and not r.every_trip_secure_unshed
    assert r.least_shed_mw is None and np.isnan(r.best_largest_nadir_hz)


def test_the_search_starts_from_a_dispatch_whose_trips_all_failed():
    """ANDES at the quick day's 7 GW hour converged on none of the min-max dispatch's trips;
    the local search must still move from it to the dispatches it converges on."""
    system, day = small_system(), small_day(4)

    def converges_near_120(system, points):
        out = labels(np.full(len(points.tripped), 49.3))
        out.converged[:] = np.abs(points.dispatch_mw[:, 0] - 120.0) < 15.0
        return out
    r = hour_security(system, day, 2, simulate=converges_near_120, backend=CbcBackend(),
                      limit_hz=49.2, climb=100)
    assert r.secure_unshed and r.best_largest_nadir_hz == pytest.approx(49.3)
    assert abs(r.best_largest_dispatch_mw[0] - 120.0) < 15.0

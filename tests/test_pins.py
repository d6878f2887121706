"""``[uc] pinned``: hours fixed to a simulator-verified point in every MILP path
(fscuc.milp.pins), and the hour search that finds such points (fscuc.redispatch)."""
from __future__ import annotations

import numpy as np
import pytest

from fscuc.errors import ParamError
from fscuc.milp.backoff import hour_bounds
from fscuc.milp.pins import PIN_SLACK
from fscuc.milp.settings import UCSettings, check_uc_settings
from fscuc.milp.solve import solve_uc
from fscuc_mip.plugin import CbcBackend

from test_backoff import _hour_min
from test_headroom import headroom_net
from test_milp_exact import random_net, small_day, small_system


def _pin(sol, t: int) -> dict:
    return {"hour": t, "commitment": [int(x) for x in sol.commitment[t]],
            "dispatch_mw": [float(x) for x in sol.dispatch_mw[t]],
            "wind_mw": [float(x) for x in np.asarray(sol.wind_used_mw)[t]], "shed_mw": 0.0}


GOOD = {"hour": 1, "commitment": [1, 0], "dispatch_mw": [100.0, 0.0], "wind_mw": [5.0]}


@pytest.mark.parametrize("bad,key", [
    (GOOD, "pinned"),  # not a list
    ([3], "pinned[1]"),
    ([{**GOOD, "power": 1}], "pinned[1].power"),
    ([{**GOOD, "hour": -1}], "pinned[1].hour"),
    ([GOOD, GOOD], "pinned[2].hour"),
    ([{**GOOD, "commitment": [1, 2]}], "pinned[1].commitment"),
    ([{**GOOD, "dispatch_mw": [-1.0, 0.0]}], "pinned[1].dispatch_mw"),
    ([{**GOOD, "dispatch_mw": [1.0]}], "pinned[1].dispatch_mw"),
    ([{**GOOD, "wind_mw": ["5"]}], "pinned[1].wind_mw"),
    ([{**GOOD, "shed_mw": -2}], "pinned[1].shed_mw"),
])
def test_bad_pins_are_param_errors_naming_the_key(bad, key):
    with pytest.raises(ParamError) as err:
        check_uc_settings({"pinned": bad})
    assert err.value.key == key


def test_pins_are_written_only_when_set_and_round_trip():
    assert "pinned" not in check_uc_settings({})
    s = UCSettings.of({"pinned": [GOOD]})
    assert s.pinned[0].hour == 1 and s.as_dict()["pinned"][0]["dispatch_mw"] == [100.0, 0.0]
    assert UCSettings.of(s.as_dict()) == s


def test_pins_that_do_not_fit_the_system_or_day_are_param_errors():
    system, day = small_system(), small_day(4)
    G = system.units.count
    ok = {"hour": 1, "commitment": [1] * G,
          "dispatch_mw": list(map(float, system.units.pmin_mw)), "wind_mw": [0.0]}
    for pin, words in (({**ok, "hour": 4}, "beyond the day's 4 hours"),
                       ({**ok, "commitment": [1] * (G - 1),
                         "dispatch_mw": [50.0] * (G - 1)}, f"for {G} units"),
                       ({**ok, "wind_mw": [0.0, 0.0]}, "2 values for 1 wind farms"),
                       ({**ok, "dispatch_mw": [1.0] * G}, "outside")):
        with pytest.raises(ParamError, match=words):
            solve_uc(system, day, None, {"pinned": [pin]}, CbcBackend())


PATHS = [("random", "check"), ("random", "tight"), ("headroom", "check")]


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
@pytest.mark.parametrize("kind,formulation", PATHS)
def test_a_pinned_hour_is_held_and_its_learned_constraint_set_aside(kind, formulation,
                                                                    criterion):
    """The least secure hour of the unconstrained schedule, pinned: the constrained solve
    holds that hour exactly (though the network calls it insecure), secures every other
    hour, stays exact, costs no less than the unconstrained solve (a restriction of it),
    and that hour's bound is the network's own smallest prediction there."""
    system, day = small_system(), small_day(5)
    G, pmax = system.units.count, system.units.pmax_mw
    net = random_net(2 * G, [6], 7, G) if kind == "random" else headroom_net(G, [6], 3)
    base = {"criterion": criterion, "time_limit_s": 60, "threads": 1, "mip_gap": 1e-6,
            "formulation": formulation}
    free = solve_uc(system, day, None, {"time_limit_s": 30, "criterion": criterion},
                    CbcBackend())
    y = _hour_min(net, criterion, day, free, pmax)
    net.bound = float(np.quantile(y, 0.3)) + 1e-4
    t = int(np.argmin(y))
    assert y[t] < net.bound  # the pinned point is one the network calls insecure
    pin = _pin(free, t)
    cfg = UCSettings.of({**base, "pinned": [pin]})
    bt = hour_bounds(net, cfg, system, day)
    others = [h for h in range(day.hours) if h != t]
    assert (bt[others] == net.bound).all()
    assert bt[t] == pytest.approx(
        _hour_min(net, "every-online-unit", day, free, pmax)[t] - PIN_SLACK, abs=1e-12) \
        if criterion == "every-online-unit" else bt[t] <= y[t] - PIN_SLACK + 1e-12
    sol = solve_uc(system, day, net, {**base, "pinned": [pin]}, CbcBackend())
    assert sol.status == "optimal", sol.message
    assert np.array_equal(sol.commitment[t], free.commitment[t])
    assert np.abs(sol.dispatch_mw[t] - free.dispatch_mw[t]).max() <= 1e-6
    assert sol.exactness_err is not None and sol.exactness_err <= 1e-6
    m = _hour_min(net, criterion, day, sol, pmax)
    assert (m[others] >= net.bound - 1e-9).all()
    assert sol.objective >= free.objective * (1 - 1e-6)


def test_redispatch_finds_a_schedulable_point_the_simulators_call_secure(fscuc_system,
                                                                         fscuc_registry):
    """The hour search on a case (a) schedule of the 39-bus day: the point found keeps the
    hour's rows (balance, limits, ramps to the neighbouring hours; a UC with it pinned has a
    schedule), is at or above the target by the guiding simulator, and — with a stricter
    verifying simulator (swing 20 mHz lower) — by that one too."""
    import dataclasses

    from fscuc.closedloop import schedule_points
    from fscuc.redispatch import redispatch_hour, schedulable
    from fscuc.system.day import check_day_params, make_day
    from fscuc.types import Day

    system = fscuc_system
    day = make_day(system, check_day_params({"hours": 6, "load_min_mw": 5200,
                                             "load_max_mw": 6400}))
    free = solve_uc(system, day, None, {"time_limit_s": 30}, CbcBackend())
    assert free.status == "optimal"
    sched = {"commitment": free.commitment, "dispatch_mw": free.dispatch_mw,
             "wind_used_mw": free.wind_used_mw, "shed_mw": free.shed_mw}
    swing = fscuc_registry.get("simulator", "swing")

    def simulate(pts):
        return swing.simulate(system, pts, {})

    def stricter(pts):
        lab = simulate(pts)
        return dataclasses.replace(lab, nadir_hz=lab.nadir_hz - 0.02)

    hour, pts = schedule_points(system, day, free.commitment, free.dispatch_mw, free.shed_mw,
                                free.wind_used_mw, tie_mw=1.0)
    nadir = simulate(pts).nadir_hz
    t = int(hour[np.argmin(nadir)])
    worst = float(nadir[hour == t].min())
    cfg = UCSettings.of({})
    un = system.units
    for verify, need in (([], 0.0), ([stricter], 0.02)):
        target = worst + 0.03
        fix = redispatch_hour(system, day, sched, t, simulate=simulate, verify=verify,
                              target_hz=target, criterion="largest-unit", tie_mw=1.0,
                              settings=cfg, backend=CbcBackend())
        assert fix.status == "secure", fix
        assert fix.start_nadir_hz == pytest.approx(worst, abs=1e-9)
        assert fix.nadir_hz >= target
        u, p, w = (np.array(x, dtype=float) for x in (fix.commitment, fix.dispatch_mw,
                                                        fix.wind_mw))
        assert p.sum() + w.sum() == pytest.approx(day.load_mw[t], abs=1e-4)
        assert (p >= un.pmin_mw * u - 1e-6).all() and (p <= un.pmax_mw * u + 1e-6).all()
        for n in (t - 1, t + 1):
            if 0 <= n < day.hours:
                both = (u > 0) & (free.commitment[n] > 0)
                assert (np.abs(p - free.dispatch_mw[n])[both]
                        <= un.ramp_mw_per_h[both] + 1e-6).all()
        assert schedulable(system, day, cfg, CbcBackend(), [fix.pin])
        one = Day(day.load_mw[t:t + 1], day.wind_mw[t:t + 1], "hour")
        again = schedule_points(system, one, np.array([u]), np.array([p]), np.zeros(1),
                                np.array([w]), tie_mw=1.0)[1]
        assert simulate(again).nadir_hz.min() >= target + need - 1e-9
    # a unit an earlier hour started (``with_on``): the hour is searched with it online and
    # the point found keeps it; the reported start is still the schedule's own nadir
    g = int(np.flatnonzero(free.commitment[t] == 0)[0])
    fix = redispatch_hour(system, day, sched, t, simulate=simulate, target_hz=worst + 0.03,
                          criterion="largest-unit", tie_mw=1.0, settings=cfg,
                          backend=CbcBackend(), with_on=[g])
    assert fix.status == "secure" and fix.commitment[g] == 1, fix
    assert fix.start_nadir_hz == pytest.approx(worst, abs=1e-9) and fix.nadir_hz >= worst + 0.03
    assert np.array_equal(np.delete(fix.commitment, g), np.delete(free.commitment[t], g))


def test_ramps_hold_reads_the_ramp_rows_into_and_out_of_the_hour(fscuc_system):
    from fscuc.redispatch import HourFix, ramps_hold

    system, G = fscuc_system, fscuc_system.units.count
    un = system.units
    u = np.ones((3, G), np.int8)
    p = np.tile((un.pmin_mw + un.pmax_mw) / 2, (3, 1))
    sched = {"commitment": u, "dispatch_mw": p}
    cfg = UCSettings.of({})

    def fix(q, commitment=(1,) * G):
        return HourFix(1, "secure", 49.0, 49.3, 0.0, 1, 1, tuple(commitment), tuple(q), ())

    g = int(np.argmin(un.ramp_mw_per_h / un.pmax_mw))  # a unit whose ramp binds
    assert 0 < un.ramp_mw_per_h[g] < un.pmax_mw[g]
    p[:, g] = un.pmin_mw[g]
    q = p[1].copy()
    assert ramps_hold(system, sched, 1, fix(q), cfg)
    q[g] = un.pmin_mw[g] + un.ramp_mw_per_h[g] + 1.0  # one MW past the ramp up from hour 0
    assert q[g] <= un.pmax_mw[g]
    assert not ramps_hold(system, sched, 1, fix(q), cfg)
    assert ramps_hold(system, sched, 1, fix(q), cfg.replace(ramps=False))
    q[g] = un.pmin_mw[g] + un.ramp_mw_per_h[g] - 1.0  # within it, both ways
    assert ramps_hold(system, sched, 1, fix(q), cfg)
    off = np.ones(G, int)
    off[g] = 0
    assert not ramps_hold(system, sched, 1, fix(p[1] * off, off), cfg)  # commitment changed

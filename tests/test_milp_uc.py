"""UC constraints of fscuc.milp.uc hold in solutions; faults become statuses; settings check."""
from __future__ import annotations

import numpy as np
import pytest

from fscuc.errors import ParamError
from fscuc.milp.settings import check_uc_settings
from fscuc.milp.solve import export_model, solve_uc
from fscuc.types import Day, Layer, Network, System, TrainedModel
from fscuc_mip.plugin import CbcBackend, HighsBackend
from test_milp_exact import random_net, small_day, small_system

TOL = 1e-5


def check_schedule(system: System, day: Day, sol) -> None:
    un = system.units
    u, p = sol.commitment.astype(bool), sol.dispatch_mw
    T, G = u.shape
    # balance
    total = p.sum(1) + sol.wind_used_mw.sum(1) + sol.shed_mw
    assert np.allclose(total, day.load_mw, atol=1e-4)
    assert np.all(sol.wind_used_mw <= day.wind_mw + TOL)
    # limits
    assert np.all(p >= un.pmin_mw * u - TOL) and np.all(p <= un.pmax_mw * u + TOL)
    # min up / down, counting the initial state
    hist = np.vstack([np.repeat(un.init_on[None, :], int(un.init_hours.max()), 0), u])
    off0 = int(un.init_hours.max())
    for g in range(G):
        for t in range(T):
            cur, prev = hist[off0 + t, g], hist[off0 + t - 1, g]
            if cur and not prev:  # start at t: stays on min_up hours (within the horizon)
                assert hist[off0 + t: off0 + min(T, t + int(un.min_up_h[g])), g].all()
            if prev and not cur:
                assert not hist[off0 + t: off0 + min(T, t + int(un.min_down_h[g])), g].any()
    # ramps incl. start-up and shut-down ramps
    p_prev = np.vstack([un.init_p_mw * un.init_on, p[:-1]])
    u_prev = np.vstack([un.init_on, u[:-1]])
    su = np.maximum(un.startup_ramp_mw, un.pmin_mw)
    sd = np.maximum(un.shutdown_ramp_mw, un.pmin_mw)
    up_lim = np.where(u_prev, un.ramp_mw_per_h, su)
    dn_lim = np.where(u, un.ramp_mw_per_h, sd)
    assert np.all(p - p_prev <= up_lim + TOL)
    assert np.all(p_prev - p <= dn_lim + TOL)


@pytest.mark.parametrize("backend", [CbcBackend(), HighsBackend()], ids=["cbc", "highs"])
def test_uc_constraints_hold(backend):
    system, day = small_system(), small_day(6)
    sol = solve_uc(system, day, None, {"time_limit_s": 20, "threads": 1, "mip_gap": 1e-6},
                   backend)
    assert sol.status == "optimal", sol.message
    check_schedule(system, day, sol)
    assert sol.shed_mw.sum() == pytest.approx(0.0, abs=1e-6)
    assert sol.n_binaries == day.hours * system.units.count
    assert sol.root_lp is not None and sol.root_lp <= sol.objective + 1e-6
    assert sol.best_bound <= sol.objective + 1e-6


def test_frequency_constrained_schedule_respects_uc():
    system, day = small_system(), small_day(5)
    net = random_net(2 * system.units.count, [4], 7, system.units.count)
    sol = solve_uc(system, day, net, {"criterion": "every-online-unit", "time_limit_s": 20,
                                      "threads": 1}, HighsBackend())
    assert sol.status in ("optimal", "feasible")
    check_schedule(system, day, sol)
    assert sol.predicted_nadir.shape == (day.hours, system.units.count)


def test_load_beyond_capacity_is_shed_not_a_crash():
    system = small_system()
    day = Day(np.array([500.0, 1400.0, 600.0, 500.0]), np.array([[50.0]] * 4), "peak")
    sol = solve_uc(system, day, None, {"time_limit_s": 20, "threads": 1}, HighsBackend())
    assert sol.status == "optimal"
    cap = system.units.pmax_mw.sum() + 50.0
    assert sol.shed_mw[1] == pytest.approx(1400.0 - cap, abs=1e-3)
    assert "shed" in sol.message
    # Without shedding the same day is reported infeasible, still as a status.
    sol = solve_uc(system, day, None, {"time_limit_s": 20, "threads": 1, "shedding": False},
                   HighsBackend())
    assert sol.status == "infeasible" and sol.objective is None


def test_cbc_and_highs_agree():
    system, day = small_system(), small_day(4)
    net = random_net(2 * system.units.count, [3], 2, system.units.count)
    gap = 1e-5
    res = [solve_uc(system, day, net, {"time_limit_s": 30, "threads": 1, "mip_gap": gap}, be)
           for be in (CbcBackend(), HighsBackend())]
    assert all(r.status == "optimal" for r in res), [r.message for r in res]
    a, b = res[0].objective, res[1].objective
    assert abs(a - b) <= 2 * gap * max(abs(a), abs(b)) + 1e-6


def test_line_limits_bind():
    """Two buses, one line of 100 MW: the cheap unit behind the line is held back."""
    import dataclasses
    system = small_system()
    un = dataclasses.replace(system.units, bus=np.array([1, 2, 2, 2]))
    wind = dataclasses.replace(system.wind, bus=np.array([2]))
    net = Network(np.array([1, 2]), 100.0, np.array([1]), np.array([2]), np.array([0.1]),
                  np.array([100.0]), np.array([0.0, 1.0]))
    sys2 = dataclasses.replace(system, units=un, wind=wind, network=net)
    day = small_day(4)
    sol = solve_uc(sys2, day, None, {"time_limit_s": 20, "threads": 1}, HighsBackend())
    assert sol.status == "optimal"
    assert np.all(sol.dispatch_mw[:, 0] <= 100.0 + 1e-6)  # flow bus1->bus2 = P_G0
    free = solve_uc(sys2, day, None, {"time_limit_s": 20, "threads": 1, "line_limits": False},
                    HighsBackend())
    assert free.dispatch_mw[:, 0].max() > 100.0 + 1.0
    assert free.objective < sol.objective


def test_settings_validation():
    cfg = check_uc_settings({})
    assert cfg["formulation"] == "check" and cfg["criterion"] == "largest-unit"
    with pytest.raises(ParamError, match="did you mean 'time_limit_s'"):
        check_uc_settings({"time_limt_s": 5})
    with pytest.raises(ParamError, match=r"mip_gap.*out of range.*\[0.0, 1.0\]"):
        check_uc_settings({"mip_gap": 2})
    with pytest.raises(ParamError, match="time_limit_s"):
        check_uc_settings({"time_limit_s": 0})
    with pytest.raises(ParamError, match="criterion"):
        check_uc_settings({"criterion": "largest"})
    with pytest.raises(ParamError, match="shedding"):
        check_uc_settings({"shedding": "yes"})


def test_export_writes_lp(tmp_path):
    system, day = small_system(), small_day(3)
    net = random_net(2 * system.units.count, [3], 1, system.units.count)
    # without tightening no copy is presolved away, so every hour has its freq_ row
    path = export_model(system, day, net, {"bound_tightening": False}, CbcBackend(),
                        tmp_path / "uc.lp")
    text = path.read_text()
    assert "freq_" in text and "balance_0" in text
    with pytest.raises(ParamError):
        export_model(system, day, net, {}, CbcBackend(), tmp_path / "uc.txt")


def test_hour_without_secure_commitment_is_reported_before_solving():
    """A context-feature model that no commitment can satisfy at hour 2's load (640 MW):
    the bounds prove it, and the status names the hour instead of a long failed solve."""
    system, day = small_system(), small_day(4)
    G = system.units.count
    w = np.zeros((1, 2 * G + 2))
    w[0, 2 * G] = -1e-3  # nadir falls with load: 49.8 - load/1000 >= 49.2 iff load <= 600
    net = TrainedModel("ctx", [Layer(w, np.array([49.8]))], "nadir_hz", 49.2,
                       feature_set="paper+context")
    for criterion in ("largest-unit", "every-online-unit"):
        sol = solve_uc(system, day, net, {"criterion": criterion, "time_limit_s": 8,
                                          "threads": 1}, CbcBackend())
        assert sol.status == "infeasible", (criterion, sol.status, sol.message)
        assert "hour 2:" in sol.message and "hour 0:" not in sol.message
        assert "no commitment is predicted secure" in sol.message
        assert sol.wall_s < 5


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_context_features_solve_exactly(criterion):
    """paper+context models: load is a constant and wind a variable in every copy."""
    system, day = small_system(), small_day(4)
    G = system.units.count
    net = random_net(2 * G, [4], 3, G)
    w0 = net.layers[0].weight
    net.layers[0] = Layer(np.hstack([w0, np.full((4, 1), 1e-4), np.full((4, 1), -2e-3)]),
                          net.layers[0].bias)
    net.feature_set = "paper+context"
    sol = solve_uc(system, day, net, {"criterion": criterion, "time_limit_s": 20,
                                      "threads": 1}, HighsBackend())
    assert sol.status in ("optimal", "feasible"), sol.message
    assert sol.exactness_err <= 1e-6
    pn = sol.predicted_nadir
    assert np.all((np.nanmin(pn, axis=1) if pn.ndim == 2 else pn) >= net.bound)


def test_cbc_and_highs_agree_every_online_unit():
    system, day = small_system(), small_day(4)
    net = random_net(2 * system.units.count, [4], 5, system.units.count)
    gap = 1e-5
    res = [solve_uc(system, day, net, {"criterion": "every-online-unit", "time_limit_s": 30,
                                       "threads": 1, "mip_gap": gap}, be)
           for be in (CbcBackend(), HighsBackend())]
    assert all(r.status == "optimal" for r in res), [r.message for r in res]
    a, b = res[0].objective, res[1].objective
    assert abs(a - b) <= 2 * gap * max(abs(a), abs(b)) + 1e-6
    assert all(r.exactness_err <= 1e-6 for r in res)


def test_heuristic_start_is_secure_and_within_budget():
    from fscuc.milp.start import heuristic_start, insecure_hours
    system, day = small_system(), small_day(5)
    net = random_net(2 * system.units.count, [6], 7, system.units.count)
    for criterion in ("largest-unit", "every-online-unit"):
        cfg = check_uc_settings({"criterion": criterion, "threads": 1})
        hs = heuristic_start(system, day, net, cfg, CbcBackend(), budget_s=3.0)
        assert hs["wall_s"] < 3.0 + 1.5
        assert hs["schedule"] is not None, hs["log"]
        assert not insecure_hours(net, criterion, day, hs["schedule"]).any()


def test_start_is_returned_when_the_solver_finds_nothing():
    """A solver that gives up (huge model, short limit) still yields the secure MIP start,
    polished through the MILP so that exactness is checked."""
    system, day = small_system(), small_day(5)
    net = random_net(2 * system.units.count, [6], 7, system.units.count)
    be = CbcBackend()
    real = be.optimize

    def gives_up(model, **kw):
        if model.name.startswith("fscuc-uc"):
            return {"status": "no_incumbent", "objective": None, "best_bound": None,
                    "gap": None, "wall_s": 0.0, "first_incumbent_s": None, "nodes": None,
                    "message": "", "log": []}
        return real(model, **kw)

    be.optimize = gives_up
    for criterion in ("largest-unit", "every-online-unit"):
        sol = solve_uc(system, day, net, {"criterion": criterion, "time_limit_s": 10,
                                          "threads": 1}, be)
        assert sol.status == "feasible" and sol.info["solution_from_start"]
        assert sol.exactness_err <= 1e-6 and sol.info["insecure_hours"] == 0
        assert sol.gap is not None and sol.gap >= 0
        check_schedule(system, day, sol)


def test_a_fault_in_the_start_or_shed_cap_does_not_end_the_solve(monkeypatch):
    """The heuristic start and the shed cap only help the solver: if either raises, the
    solve goes on without it and the error is kept in the solve's info."""
    import fscuc.milp.incumbent as sv
    system, day = small_system(), small_day(4)
    net = random_net(2 * system.units.count, [5], 3, system.units.count)

    def boom(*a, **k):
        raise RuntimeError("solver library fault")

    monkeypatch.setattr(sv, "heuristic_start", boom)
    sol = solve_uc(system, day, net, {"time_limit_s": 10, "threads": 1}, HighsBackend())
    assert sol.status == "optimal" and sol.exactness_err <= 1e-6
    assert sol.info["start_error"] == "RuntimeError: solver library fault"
    monkeypatch.undo()
    monkeypatch.setattr(sv, "shed_cap", boom)
    sol = solve_uc(system, day, net, {"time_limit_s": 10, "threads": 1}, HighsBackend())
    assert sol.status == "optimal" and sol.info["shed_cap_mwh"] is None
    assert sol.info["shed_cap_error"].startswith("RuntimeError")

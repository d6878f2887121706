"""Branch-and-check (``[uc] formulation = "check"``, fscuc.milp.branch_check): the exact secure
interval per commitment, the cuts it adds, and that its optimum is the embedded network's."""
from __future__ import annotations

import numpy as np
import pytest

from fscuc.errors import ParamError
from fscuc.milp import branch_check, kinks
from fscuc.milp.cap_table import fit_at
from fscuc.milp.settings import check_uc_settings
from fscuc.milp.solve import solve_uc
from fscuc.milp.start import predicted
from fscuc_mip.plugin import CbcBackend, HighsBackend

from test_milp_bounds import _dense, _net
from test_milp_exact import random_net, small_day, small_system


@pytest.mark.parametrize("hidden", [[5], [4, 6], [3, 4, 3]])
def test_secure_span_matches_brute_force(hidden):
    rng = np.random.default_rng(7 + len(hidden))
    layers = _net(3 * sum(hidden), hidden)
    rows = 60
    z0 = rng.normal(size=(rows, hidden[0])) * 2
    ws = layers[0].weight[:, 0]
    lo = rng.uniform(-2, 0, rows)
    hi = lo + rng.uniform(0, 3, rows)
    hi[0] = lo[0]
    lo[1], hi[1] = np.inf, 1.0  # empty
    lo_d, hi_d = np.where(np.isfinite(lo), lo, 0.0), np.where(np.isfinite(lo), hi, 0.0)
    s, z = _dense(layers, z0, ws, lo_d, hi_d)
    y = z[-1][..., 0]
    need = float(np.median(y[2:]))  # a level the outputs cross often: gaps appear
    a, b, one = kinks.secure_span_1d(layers, z0, ws, lo, hi, need)
    intervals = kinks.secure_intervals_1d(layers, z0, ws, lo, hi, need)
    assert a[1] == b[1] == -np.inf and intervals[1] == []
    seen_gaps = 0
    step = (hi_d - lo_d).max() / 20000
    seen_hole = seen_one = 0
    for r in range(2, rows):
        ok = y[r] >= need
        if not ok.any():
            assert b[r] == -np.inf or b[r] - a[r] <= step + 1e-9  # at most a sliver
            continue
        assert a[r] <= s[r][ok].min() + 1e-9 and b[r] >= s[r][ok].max() - 1e-9
        assert a[r] >= s[r][ok].min() - step - 1e-9 and b[r] <= s[r][ok].max() + step + 1e-9
        inside = (s[r] >= a[r]) & (s[r] <= b[r])
        grid_hole = bool((inside & ~ok).any())
        if grid_hole:
            assert not one[r]  # an insecure grid point inside [a, b]: not one interval
            seen_hole += 1
        elif one[r]:
            seen_one += 1
        # the exact intervals: every secure grid point in one, every insecure one at most a
        # grid step from the secure set
        iv = intervals[r]
        assert iv[0][0] == pytest.approx(a[r], abs=1e-9)
        assert iv[-1][1] == pytest.approx(b[r], abs=1e-9)
        assert len(iv) == 1 or not one[r]
        within = np.zeros(len(s[r]), dtype=bool)
        for x0, x1 in iv:
            assert x0 <= x1
            within |= (s[r] >= x0 - 1e-9) & (s[r] <= x1 + 1e-9)
        assert within[ok].all()
        for x0, x1 in iv:
            strict = (s[r] > x0 + step) & (s[r] < x1 - step)
            assert ok[strict].all()
        seen_gaps += len(iv) > 1
    assert seen_one > 0
    assert seen_gaps > 0 or hidden != [4, 6]  # that net's sets have gaps at this level


def test_fitted_cut_is_exact_at_its_commitment_and_valid_elsewhere():
    rng = np.random.default_rng(3)
    us = rng.integers(0, 2, size=(200, 6)).astype(float)
    us = np.unique(us, axis=0)
    vals = rng.uniform(50, 300, len(us))
    for i in (0, len(us) // 2, len(us) - 1):
        alpha, beta = fit_at(us, vals, us[i], float(vals[i]))
        lhs = alpha + us @ beta
        assert (lhs >= vals - 1e-9).all()
        assert abs(lhs[i] - vals[i]) <= 1e-4 * (1 + abs(vals[i]))


def _secure(net, criterion, day, sol):
    y = predicted(net, criterion, day, {"commitment": sol.commitment,
                                                  "dispatch_mw": sol.dispatch_mw,
                                                  "wind_used_mw": sol.wind_used_mw})
    return bool((np.nan_to_num(y, nan=np.inf) >= net.bound).all())


@pytest.mark.parametrize("criterion,backend", [("every-online-unit", CbcBackend),
                                               ("every-online-unit", HighsBackend),
                                               ("largest-unit", CbcBackend),
                                               ("largest-unit", HighsBackend)])
def test_check_finds_the_embedded_networks_optimum(criterion, backend, monkeypatch):
    """Same optimum as the embedded (tight) formulation on small instances whose frequency
    constraint binds (the bound is a quantile of the predictions on the unconstrained
    schedule), every accepted schedule secure by the float64 forward pass, and the cut
    rounds exercised.  Every-online-unit alternates the hull cuts (fscuc.milp.hull) on and
    off: both paths must reach the same optimum."""
    monkeypatch.setattr(branch_check, "STRICTER_MIN_LIMIT_S", 10.0)  # the 30 s solves get it
    system, day = small_system(), small_day(4)
    G = system.units.count
    free = solve_uc(system, day, None, {"time_limit_s": 30, "threads": 1}, backend())
    gap, binding, rounds, n, hull_cuts, plain, repairs = 1e-6, 0, 0, 0, 0, 0, 0
    for seed in (0, 1, 4, 6):  # 4 and 6 need a cut round without the hull cuts
        net = random_net(2 * G, [5], seed, G)
        y = predicted(net, criterion, day, {"commitment": free.commitment,
                                                      "dispatch_mw": free.dispatch_mw,
                                                      "wind_used_mw": free.wind_used_mw})
        for q in (0.3, 0.6):
            # off any plateau of the net (a bound equal to a flat output is met within the
            # 1e-6 exactness tolerance by one formulation and not by the other)
            net.bound = float(np.quantile(y[~np.isnan(y)], q)) + 1e-4
            base = {"criterion": criterion, "time_limit_s": 30, "threads": 1, "mip_gap": gap}
            hull = criterion == "every-online-unit" and seed < 4
            tight = solve_uc(system, day, net, {**base, "formulation": "tight"}, backend())
            chk = solve_uc(system, day, net, {**base, "formulation": "check",
                                              "hull_rounds": 8 if hull else 0}, backend())
            assert chk.status == tight.status == "optimal", (seed, q, chk.message)
            assert chk.info.get("check_fallback") is None
            n_bin = day.hours * G * (2 if criterion == "largest-unit" else 1)  # u (and mu)
            assert chk.info["formulation"] == "check" and chk.n_binaries == n_bin
            # the secure intervals are moved inward by 1e-6 relative: a hair above at most
            assert -gap <= (chk.objective - tight.objective) / tight.objective <= 5e-6
            assert _secure(net, criterion, day, chk) and chk.exactness_err == 0.0
            assert chk.gap <= gap
            binding += chk.objective > free.objective + 1.0
            if criterion == "largest-unit":  # the every-online-unit schedule is a start
                # its sub-solve has 3 s and wall-clock shares inside (the heuristic start:
                # 0.3 s): under load it once stopped 'feasible' (a CI run, session 6)
                assert chk.info["stricter_start_status"] in ("optimal", "feasible")
                assert chk.objective <= chk.info["stricter_start_objective"] * (1 + 1e-9)
            hull_cuts += chk.info.get("hull_cuts", 0)
            # largest-unit: a failed or costly polish gets the repair with mu free
            repairs += sum(r.get("repair") == "secure" for r in chk.info["check_rounds"])
            if not hull:
                rounds += len(chk.info["check_rounds"])
                plain += 1
    n = 8
    assert binding >= n // 2 and rounds > plain  # binding, and some needed a cut round
    assert (hull_cuts > 0) == (criterion == "every-online-unit")
    assert (repairs > 0) == (criterion == "largest-unit")


@pytest.mark.parametrize("criterion", ["every-online-unit", "largest-unit"])
def test_check_is_exact_where_secure_sets_have_gaps(criterion):
    """Two-layer nets whose secure sets are not one interval at some commitments: check
    adds a disjunction per gap a master's output falls into (no fallback to the embedding)
    and reaches the embedded model's optimum."""
    system, day = small_system(), small_day(4)
    G = system.units.count
    free = solve_uc(system, day, None, {"time_limit_s": 30, "threads": 1}, CbcBackend())
    seen_gaps = gap_cuts = 0
    for seed in (8, 10, 11):  # found by a scan: secure sets with gaps for both criteria
        net = random_net(2 * G, [4, 4], seed, G)
        y = predicted(net, criterion, day, {"commitment": free.commitment,
                                            "dispatch_mw": free.dispatch_mw,
                                            "wind_used_mw": free.wind_used_mw})
        for q in (0.3, 0.6):
            net.bound = float(np.quantile(y[~np.isnan(y)], q)) + 1e-4
            base = {"criterion": criterion, "time_limit_s": 30, "threads": 1, "mip_gap": 1e-6,
                    "stricter_start": False}
            tight = solve_uc(system, day, net, {**base, "formulation": "tight"}, CbcBackend())
            chk = solve_uc(system, day, net, {**base, "formulation": "check"}, CbcBackend())
            assert chk.status == tight.status == "optimal", (seed, q, chk.message)
            assert chk.info["formulation"] == "check"
            assert -1e-6 <= (chk.objective - tight.objective) / tight.objective <= 5e-6
            assert _secure(net, criterion, day, chk) and chk.exactness_err == 0.0
            seen_gaps += chk.info["secure_sets_with_gaps"] > 0
            n_bin = day.hours * G * (2 if criterion == "largest-unit" else 1)
            gap_cuts += chk.n_binaries - n_bin  # one binary per gap disjunction
    assert seen_gaps >= 4 and gap_cuts > 0


def test_default_formulation_is_check_for_both_criteria():
    assert check_uc_settings({})["formulation"] == "check"
    assert check_uc_settings({"criterion": "every-online-unit"})["formulation"] == "check"
    assert check_uc_settings({"formulation": "tight"})["formulation"] == "tight"
    with pytest.raises(ParamError, match="formulation"):
        check_uc_settings({"formulation": "chek"})


def test_hull_cut_holds_at_every_secure_point_and_cuts_off_the_lp_point():
    """fscuc.milp.hull: the duals of the distance LP give a cut valid on the whole hull of
    the hour's secure set (every commitment, every output inside its interval)."""
    from fscuc.milp import hull
    rng = np.random.default_rng(11)
    G = 6
    pmax = rng.uniform(200, 800, G)
    pmin = 0.3 * pmax
    rows = np.unique(rng.integers(0, 2, size=(60, G)).astype(float), axis=0)
    hi = rows * rng.uniform(0.5, 1.0, rows.shape) * pmax
    lo = rows * np.minimum(pmin + rng.uniform(0, 50, rows.shape), hi)
    hs = hull.HourSet(0, rows, hi, lo, (lo > rows * pmin + 1e-6).any(axis=0))
    found = 0
    for _ in range(40):
        lam = rng.dirichlet(np.ones(len(rows)) * 0.3)
        u = lam @ rows
        p = lam @ hi * rng.uniform(1.0, 1.6, G)  # pushed above the hull
        cut = hull._cut(hs, u, p, pmax)
        if cut is None:
            continue
        found += 1
        cu, cp, c0 = cut
        assert cu @ u + cp @ p + c0 > hull.TOL_MW * 1e-3  # violated at the point
        for _ in range(20):  # valid at random secure points and at the interval ends
            w = rng.random(rows.shape)
            pts = lo + w * (hi - lo)
            assert (rows @ cu + pts @ cp + c0 <= 1e-9).all()
        assert (rows @ cu + np.where(cp > 0, hi * cp, lo * cp).sum(axis=1) + c0 <= 1e-9).all()
        assert hull._cut(hs, rows[3], hi[3], pmax) is None  # a secure vertex: no cut
    assert found >= 20


def test_small_lps_match_scipy():
    """fscuc.milp.lp calls HiGHS directly; same optimum and duals as scipy's linprog."""
    from fscuc.milp import lp
    rng = np.random.default_rng(5)
    for _ in range(10):
        n, m = 12, 30
        a = rng.normal(size=(m, n))
        x0 = rng.uniform(-1, 1, n)
        x0 += (0.5 - x0.sum()) / n
        b = a @ x0 + rng.uniform(0.1, 1, m)  # x0 is feasible
        c = rng.normal(size=n)
        a_eq, b_eq = np.ones((1, n)), [0.5]
        fast = lp.linprog(c, a, b, a_eq, b_eq, lb=-5.0, ub=5.0)
        ref = lp._scipy(c, a, b, a_eq, b_eq, np.full(n, -5.0), np.full(n, 5.0))
        assert fast.status == ref.status == 0
        assert abs(fast.fun - ref.fun) <= 1e-7 * (1 + abs(ref.fun))
        # strong duality holds with the returned duals (bounds add their own term)
        assert np.all(fast.ub_duals <= 1e-9)
    assert lp.linprog([1.0], [[1.0]], [-1.0]).status == 1  # x >= 0 and x <= -1

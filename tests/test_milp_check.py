"""Branch-and-check (``[uc] formulation = "check"``, fscuc.milp.check): the exact secure
interval per commitment, the cuts it adds, and that its optimum is the embedded network's."""
from __future__ import annotations

import numpy as np
import pytest

from fscuc.errors import ParamError
from fscuc.milp import bounds as bd
from fscuc.milp import check
from fscuc.milp.solve import check_uc_settings, solve_uc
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
    a, b, one = bd.secure_span_1d(layers, z0, ws, lo, hi, 0.0)
    assert a[1] == b[1] == -np.inf
    lo_d, hi_d = np.where(np.isfinite(lo), lo, 0.0), np.where(np.isfinite(lo), hi, 0.0)
    s, z = _dense(layers, z0, ws, lo_d, hi_d)
    y = z[-1][..., 0]
    step = (hi_d - lo_d).max() / 20000
    seen_hole = seen_one = 0
    for r in range(2, rows):
        ok = y[r] >= 0.0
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
    assert seen_one > 0


def test_fitted_cut_is_exact_at_its_commitment_and_valid_elsewhere():
    rng = np.random.default_rng(3)
    us = rng.integers(0, 2, size=(200, 6)).astype(float)
    us = np.unique(us, axis=0)
    vals = rng.uniform(50, 300, len(us))
    for i in (0, len(us) // 2, len(us) - 1):
        alpha, beta = check._fit_at(us, vals, us[i], float(vals[i]))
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
def test_check_finds_the_embedded_networks_optimum(criterion, backend):
    """Same optimum as the embedded (tight) formulation on small instances whose frequency
    constraint binds (the bound is a quantile of the predictions on the unconstrained
    schedule), every accepted schedule secure by the float64 forward pass, and the cut
    rounds exercised."""
    system, day = small_system(), small_day(4)
    G = system.units.count
    free = solve_uc(system, day, None, {"time_limit_s": 30, "threads": 1}, backend())
    gap, binding, rounds, n = 1e-6, 0, 0, 0
    for seed in range(6):
        net = random_net(2 * G, [5], seed, G)
        y = predicted(net, criterion, day, {"commitment": free.commitment,
                                                      "dispatch_mw": free.dispatch_mw,
                                                      "wind_used_mw": free.wind_used_mw})
        for q in (0.3, 0.6):
            # off any plateau of the net (a bound equal to a flat output is met within the
            # 1e-6 exactness tolerance by one formulation and not by the other)
            net.bound = float(np.quantile(y[~np.isnan(y)], q)) + 1e-4
            base = {"criterion": criterion, "time_limit_s": 30, "threads": 1, "mip_gap": gap}
            tight = solve_uc(system, day, net, {**base, "formulation": "tight"}, backend())
            chk = solve_uc(system, day, net, {**base, "formulation": "check"}, backend())
            assert chk.status == tight.status == "optimal", (seed, q, chk.message)
            assert chk.info.get("check_fallback") is None
            n_bin = day.hours * G * (2 if criterion == "largest-unit" else 1)  # u (and mu)
            assert chk.info["formulation"] == "check" and chk.n_binaries == n_bin
            # the secure intervals are moved inward by 1e-6 relative: a hair above at most
            assert -gap <= (chk.objective - tight.objective) / tight.objective <= 5e-6
            assert _secure(net, criterion, day, chk) and chk.exactness_err == 0.0
            assert chk.gap <= gap
            binding += chk.objective > free.objective + 1.0
            rounds += len(chk.info["check_rounds"])
            n += 1
    assert binding >= n // 2 and rounds > n  # binding, and some needed a cut round


def test_check_falls_back_to_the_embedding_when_a_secure_set_has_holes(monkeypatch):
    system, day = small_system(), small_day(4)
    G = system.units.count
    net = random_net(2 * G, [5], 1, G)
    real = bd.secure_span_1d

    def holes(*args, **kw):
        a, b, one = real(*args, **kw)
        return a, b, np.zeros_like(one)

    monkeypatch.setattr(bd, "secure_span_1d", holes)
    sol = solve_uc(system, day, net, {"criterion": "every-online-unit", "time_limit_s": 30,
                                      "threads": 1, "formulation": "check"}, HighsBackend())
    assert "not one interval" in sol.info["check_fallback"]
    assert sol.info["formulation"] == "tight"
    assert sol.status == "optimal" and sol.exactness_err <= 1e-6


def test_default_formulation_is_check_for_both_criteria():
    assert check_uc_settings({})["formulation"] == "check"
    assert check_uc_settings({"criterion": "every-online-unit"})["formulation"] == "check"
    assert check_uc_settings({"formulation": "tight"})["formulation"] == "tight"
    with pytest.raises(ParamError, match="formulation"):
        check_uc_settings({"formulation": "chek"})

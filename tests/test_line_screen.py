"""The line screen drops only rows no dispatch of the hour's relaxation can violate."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from fscuc.milp.line_screen import binding_sides, knapsack_max
from fscuc.milp.uc import flow_factors
from fscuc.system.case import load_system


@pytest.mark.parametrize("seed", range(6))
def test_knapsack_equals_the_lp(seed):
    rng = np.random.default_rng(seed)
    n = 7
    coef = rng.normal(size=(5, n))
    lo = rng.uniform(0, 1, n) * (rng.uniform(size=n) < 0.4)
    hi = lo + rng.uniform(0.1, 3, n)
    total = float(rng.uniform(lo.sum(), hi.sum()))
    got = knapsack_max(coef, lo, hi, total)
    for row, value in zip(coef, got):
        lp = linprog(-row, A_eq=np.ones((1, n)), b_eq=[total], bounds=list(zip(lo, hi)),
                     method="highs")
        assert lp.status == 0
        assert value == pytest.approx(-lp.fun, abs=1e-9)


def test_no_balance_point_keeps_the_row():
    coef = np.ones((2, 3))
    assert np.isnan(knapsack_max(coef, np.ones(3), np.full(3, 2.0), 1.0)).all()
    assert np.isinf(knapsack_max(coef, np.zeros(3), np.ones(3), 9.0)).all()


def test_dropped_sides_never_bind_on_the_wecc_case():
    """Random dispatches of an hour (balance met): every flow on a dropped side is inside
    the rating, and the screen drops most of the case's line-hours."""
    system = load_system({"case": "wecc179-wind"})
    un = system.units
    sf_g, sf_w, lsf = flow_factors(system)
    rating = np.asarray(system.network.branch_rating_mw, float)
    lines = np.flatnonzero(rating > 0)
    load = 45000.0
    wind_hi = np.asarray(system.wind.capacity_mw, float) * 0.6
    zero = np.zeros(un.count)
    up, dn = binding_sides(sf_g[lines], sf_w[lines], lsf[lines],
                           rating[lines], load, zero, un.pmax_mw, np.zeros(len(wind_hi)), wind_hi,
                           load)
    assert (up | dn).mean() < 0.5
    rng = np.random.default_rng(0)
    # the LP over the same relaxation cannot push a dropped side past its rating
    coef = np.concatenate([sf_g[lines], sf_w[lines], lsf[lines][:, None]], axis=1)
    box = list(zip(np.zeros(coef.shape[1]), np.concatenate([un.pmax_mw, wind_hi, [load]])))
    closest = knapsack_max(coef, np.zeros(coef.shape[1]), np.array([b for _, b in box]), load) \
        - lsf[lines] * load - rating[lines]
    dropped = np.flatnonzero(~up)
    for i in dropped[np.argsort(-closest[dropped])[:10]]:  # the ten nearest their rating
        lp = linprog(-coef[i], A_eq=np.ones((1, coef.shape[1])), b_eq=[load], bounds=box,
                     method="highs")
        assert -lp.fun - lsf[lines][i] * load <= rating[lines][i] + 1e-6
    hi = np.concatenate([un.pmax_mw, wind_hi, [load]])
    for _ in range(2000):
        x = rng.uniform(0, 1, len(hi)) ** rng.uniform(0.2, 4) * hi
        x *= load / x.sum()
        if np.any(x > hi):
            continue
        flow = sf_g[lines] @ x[:len(un.pmax_mw)] + sf_w[lines] @ x[len(un.pmax_mw):-1] \
            + lsf[lines] * x[-1] - lsf[lines] * load
        assert np.all(flow[~up] <= rating[lines][~up] + 1e-6)
        assert np.all(flow[~dn] >= -rating[lines][~dn] - 1e-6)


def test_a_screened_schedule_meets_every_line_rating():
    """The built-in day's unconstrained UC, built with the screened rows: the schedule's DC
    flows are within every branch rating in every hour (the dropped rows included)."""
    from fscuc.milp.solve import solve_uc
    from fscuc.system.day import make_day
    from fscuc_mip.plugin import CbcBackend

    system = load_system({"case": "ieee39-wind"})
    day = make_day(system, {})
    sol = solve_uc(system, day, None, {"time_limit_s": 30, "threads": 1, "mip_gap": 0.01},
                   CbcBackend())
    assert sol.status in ("optimal", "feasible")
    sf_g, sf_w, lsf = flow_factors(system)
    served = day.load_mw - sol.shed_mw
    flow = sol.dispatch_mw @ sf_g.T + sol.wind_used_mw @ sf_w.T - served[:, None] * lsf[None, :]
    rating = np.asarray(system.network.branch_rating_mw, float)
    on = rating > 0
    assert np.all(np.abs(flow[:, on]) <= rating[on] + 1e-4)
    assert (np.abs(flow[:, on]) / rating[on]).max() > 0.999  # some rating binds

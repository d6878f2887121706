"""``[uc] backoff_hz``: hour t asks ``prediction >= bound + backoff_hz[t]`` in every MILP path
(iterative back-off, fscuc.milp.backoff)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fscuc.errors import ParamError
from fscuc.milp.settings import UCSettings, check_uc_settings
from fscuc.milp.solve import solve_uc
from fscuc.milp.start import predicted
from fscuc_mip.plugin import CbcBackend

from test_headroom import headroom_net
from test_milp_exact import random_net, small_day, small_system


def _hour_min(net, criterion, day, sol, pmax_mw) -> np.ndarray:
    y = predicted(net, criterion, day, {"commitment": sol.commitment,
                                        "dispatch_mw": sol.dispatch_mw,
                                        "wind_used_mw": sol.wind_used_mw}, pmax_mw)
    y = np.nan_to_num(y, nan=np.inf)
    return y.min(axis=1) if y.ndim == 2 else y


def test_backoff_settings_are_checked_and_written_only_when_set():
    assert "backoff_hz" not in check_uc_settings({})
    assert "backoff_hz" not in check_uc_settings({"backoff_hz": [0, 0.0, 0]})
    assert check_uc_settings({"backoff_hz": [0, 0.05]})["backoff_hz"] == [0.0, 0.05]
    s = UCSettings.of({"backoff_hz": [0.0, 0.25]})
    assert s.backoff_hz == (0.0, 0.25) and s.as_dict()["backoff_hz"] == [0.0, 0.25]
    assert UCSettings.of(s.as_dict()) == s
    for bad in ([-0.1], [11.0], [float("nan")], ["0.1"], [True], 0.1, "0.1"):
        with pytest.raises(ParamError, match="backoff_hz") as err:
            check_uc_settings({"backoff_hz": bad})
        assert "[0, 10] Hz" in str(err.value)


def test_a_bound_floor_raises_only_a_weaker_bound_and_may_close_the_gap():
    from fscuc.milp.solve import with_floor
    from fscuc.types import Solution

    assert "bound_floor" not in check_uc_settings({})
    assert check_uc_settings({"bound_floor": 100})["bound_floor"] == 100.0
    with pytest.raises(ParamError, match="bound_floor"):
        check_uc_settings({"bound_floor": "high"})

    def sol(bound, status="feasible"):
        return Solution(status, 100.0, bound, None if bound is None else (100.0 - bound) / 100,
                        1.0, None, None, None, 0, 0, 0)

    cfg = UCSettings.of({"bound_floor": 99.995, "mip_gap": 1e-4})
    out = with_floor(sol(90.0), cfg)
    assert out.best_bound == 99.995 and out.gap == pytest.approx(5e-5)
    assert out.status == "optimal" and out.info["bound_from_floor"]
    assert with_floor(sol(None), cfg).best_bound == 99.995
    kept = with_floor(sol(99.999), cfg)  # a better bound of its own stays
    assert kept.best_bound == 99.999 and "bound_from_floor" not in kept.info
    over = with_floor(sol(90.0), UCSettings.of({"bound_floor": 120.0}))
    assert over.best_bound == 100.0 and over.gap == 0.0  # never above the objective
    assert with_floor(sol(90.0), UCSettings.of({})).best_bound == 90.0
    none = Solution("infeasible", None, None, None, 1.0, None, None, None, 0, 0, 0)
    assert with_floor(none, cfg).best_bound is None


def test_a_backoff_that_does_not_fit_the_day_or_the_model_is_a_param_error():
    system, day = small_system(), small_day(4)
    G = system.units.count
    net = random_net(2 * G, [5], 0, G)
    with pytest.raises(ParamError, match=r"backoff_hz.*3 values for a day of 4 hours"):
        solve_uc(system, day, net, {"backoff_hz": [0.1, 0.1, 0.1]}, CbcBackend())
    score = dataclasses.replace(net, output="score")
    with pytest.raises(ParamError, match=r"backoff_hz.*'score'"):
        solve_uc(system, day, score, {"backoff_hz": [0.1] * 4}, CbcBackend())
    # zeros are no back-off: fine on a score model and on a day of any length
    assert solve_uc(system, day, score, {"backoff_hz": [0.0] * 3, "time_limit_s": 20},
                    CbcBackend()).status in ("optimal", "feasible")


PATHS = [("random", "tight"), ("random", "paper"), ("random", "check"),
         ("headroom", "check")]  # the last: check-lazy (headroom features)


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
@pytest.mark.parametrize("kind,formulation", PATHS)
def test_each_hour_meets_its_own_backed_off_bound(kind, formulation, criterion):
    """A back-off in one binding hour: the solve secures that hour at bound + back-off (by
    the float64 forward pass), the other hours at the bound; it costs at least the solve
    without; a uniform back-off is the same optimum as the bound raised by it; and zeros are
    the solve without, to the bit."""
    system, day = small_system(), small_day(5)
    G, pmax = system.units.count, system.units.pmax_mw
    net = random_net(2 * G, [6], 7, G) if kind == "random" else headroom_net(G, [6], 3)
    free = solve_uc(system, day, None, {"time_limit_s": 30, "criterion": criterion},
                    CbcBackend())
    y = _hour_min(net, criterion, day, free, pmax)
    net.bound = float(np.quantile(y, 0.3)) + 1e-4
    base = {"criterion": criterion, "time_limit_s": 60, "threads": 1, "mip_gap": 1e-6,
            "formulation": formulation}
    plain = solve_uc(system, day, net, base, CbcBackend())
    assert plain.status == "optimal", plain.message
    m = _hour_min(net, criterion, day, plain, pmax)
    # the hour with the least slack above the bound, asked for 0.02 Hz more than it has
    t = int(np.argmin(np.where(np.isfinite(m), m, np.inf)))
    backoff = [0.0] * day.hours
    backoff[t] = float(m[t] - net.bound) + 0.02
    bo = solve_uc(system, day, net, {**base, "backoff_hz": backoff}, CbcBackend())
    assert bo.status == "optimal", bo.message
    assert bo.info["formulation"] == ("check-lazy" if kind == "headroom" else formulation)
    assert bo.exactness_err is not None and bo.exactness_err <= 1e-6
    mb = _hour_min(net, criterion, day, bo, pmax)
    assert (mb >= net.bound + np.array(backoff)).all()
    assert mb[t] > m[t]  # the hour moved
    assert bo.objective >= plain.objective * (1 - 1e-5)
    assert bo.info["insecure_hours"] == 0

    delta = 0.01  # uniform: the same as the bound raised by it
    uni = solve_uc(system, day, net, {**base, "backoff_hz": [delta] * day.hours},
                   CbcBackend())
    raised = solve_uc(system, day, dataclasses.replace(net, bound=net.bound + delta), base,
                      CbcBackend())
    assert uni.status == raised.status == "optimal"
    assert uni.objective == pytest.approx(raised.objective, rel=1e-5)

    zero = solve_uc(system, day, net, {**base, "backoff_hz": [0.0] * day.hours},
                    CbcBackend())
    assert zero.objective == plain.objective
    assert np.array_equal(zero.commitment, plain.commitment)
    assert np.array_equal(zero.dispatch_mw, plain.dispatch_mw)

"""fscuc.milp.highs_stop: a HiGHS MIP stopped at a bound, at a schedule under it, or on
request; other solvers untouched."""
import mip
import numpy as np
import pytest

from fscuc.milp.highs_stop import stop_at_bound


def knapsack(solver: str = "HIGHS", n: int = 60) -> mip.Model:
    """A 5-row binary knapsack as a minimisation (HiGHS proves it in about a second)."""
    rng = np.random.default_rng(0)
    m = mip.Model(solver_name=solver)
    m.verbose = 0
    x = [m.add_var(var_type=mip.BINARY) for _ in range(n)]
    v = rng.integers(10, 100, n)
    m.objective = mip.minimize(-mip.xsum(int(v[i]) * x[i] for i in range(n)))
    for _ in range(5):
        w = rng.integers(10, 100, n)
        m += mip.xsum(int(w[i]) * x[i] for i in range(n)) <= 1000
    m.max_mip_gap = 1e-9
    return m


@pytest.fixture(scope="module")
def optimum() -> float:
    m = knapsack()
    assert m.optimize() == mip.OptimizationStatus.OPTIMAL
    return float(m.objective_value)


def test_stops_once_the_bound_reaches_the_target(optimum):
    m = knapsack()
    target = optimum - 50.0
    with stop_at_bound(m, target) as stop:
        st = m.optimize()
    assert stop["stopped"] == "bound"
    assert st in (mip.OptimizationStatus.FEASIBLE, mip.OptimizationStatus.NO_SOLUTION_FOUND)
    assert target <= m.objective_bound <= optimum + 1e-6  # reached, and still a bound


def test_stops_at_a_schedule_under_the_target(optimum):
    m = knapsack()
    target = optimum + 50.0  # worse than the optimum: many solutions lie under it
    with stop_at_bound(m, target, below=-np.inf) as stop:
        st = m.optimize()
    assert stop["stopped"] == "below"
    assert st == mip.OptimizationStatus.FEASIBLE
    assert optimum - 1e-6 <= m.objective_value < target


def test_a_schedule_under_the_target_waits_for_the_bound_asked_for(optimum):
    m = knapsack()
    with stop_at_bound(m, optimum + 50.0, below=lambda: optimum) as stop:
        m.optimize()
    # the bound had to reach the optimum itself: the solve is proven then
    assert stop["stopped"] in ("below", None)
    assert m.objective_bound >= optimum - 1e-6


def test_quit_on_request_and_the_model_solves_again_afterwards(optimum):
    m = knapsack()
    with stop_at_bound(m, np.inf, quit=lambda: True) as stop:
        m.optimize()
    assert stop["stopped"] == "quit"
    assert m.optimize() == mip.OptimizationStatus.OPTIMAL  # the callback is gone
    assert m.objective_value == pytest.approx(optimum)


def test_other_solvers_are_left_alone(optimum):
    m = knapsack("CBC")
    with stop_at_bound(m, optimum - 50.0, below=-np.inf, quit=lambda: True) as stop:
        assert m.optimize() == mip.OptimizationStatus.OPTIMAL
    assert stop["stopped"] is None
    assert m.objective_value == pytest.approx(optimum)


def test_an_exception_in_a_check_stops_the_solve_and_is_raised_after_it():
    """Ctrl-C's KeyboardInterrupt lands in the callback's Python code: the solve stops and
    the interrupt reaches the caller (cffi would print and drop it)."""
    m = knapsack()

    def quit():
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        with stop_at_bound(m, np.inf, quit=quit):
            m.optimize()

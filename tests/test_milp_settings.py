"""The objects one UC solve is built from: its settings, its clock, its info record, and the
backend calls beyond ``optimize`` (fscuc.milp.settings, deadline, record, backend)."""
from __future__ import annotations

import dataclasses

import mip
import pytest

from fscuc.errors import ParamError
from fscuc.milp import deadline as dl
from fscuc.milp.record import SolveInfo
from fscuc.milp.settings import UC, UCSettings, check_uc_settings
from fscuc.milp.solve import STRATEGIES, solve_uc
from fscuc.protocols import conformance
from fscuc_mip.plugin import CbcBackend, HighsBackend
from test_milp_exact import random_net, small_day, small_system


@pytest.mark.parametrize("table", [None, {"threads": 1}, {"tie_mw": 1.0},
                                   {"criterion": "every-online-unit", "formulation": "tight"}])
def test_settings_are_the_declared_section_and_keep_the_cache_dict(table):
    assert tuple(f.name for f in dataclasses.fields(UCSettings)) == UC.names
    cfg = UCSettings.of(table)
    assert cfg.as_dict() == check_uc_settings(table)
    assert list(cfg.as_dict()) == list(check_uc_settings(table))  # the key order too
    assert UCSettings.of(cfg) is cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.threads = 3
    assert cfg.replace(criterion="every-online-unit").criterion == "every-online-unit"
    with pytest.raises(ParamError):
        cfg.replace(formulation="check-lazy")


def test_info_keeps_what_was_written_in_order_and_only_declared_keys():
    info = SolveInfo("check", "largest-unit", "cbc")
    info.shed_cap_mwh = None  # a None written is stored
    info.update({"build_s": 1.5, "caps": 3})
    info.start_log = ["x"]
    assert info.as_dict() == {"formulation": "check", "criterion": "largest-unit",
                              "backend": "cbc", "shed_cap_mwh": None, "build_s": 1.5,
                              "caps": 3, "start_log": ["x"]}
    assert list(info.as_dict())[-1] == "start_log"
    assert info.start_objective is None  # unwritten: None, and not stored
    with pytest.raises(AttributeError, match="declare it"):
        info.update({"not_a_key": 1})


def test_deadline_shares_are_named_and_floors_hold():
    d = dl.Deadline(100.0, 60.0)
    assert d.at("cut_build") == 100.0 + 0.4 * 60.0
    assert d.share_s("root_lp") == pytest.approx(6.0)
    assert all(0.0 < v < 1.0 for v in dl.SHARES.values())
    assert dl.Deadline.starting_now(1e-3).lp_s() == dl.FLOORS_S["lp"]  # past it: the floor


class PlainBackend:
    """A third-party style backend: ``new_model`` and ``optimize`` only, no ``relax``."""

    name, version = "plain", "0"

    def __init__(self):
        self.inner = CbcBackend()

    def check_params(self, params):
        return dict(params)

    def new_model(self, name):
        return self.inner.new_model(name)

    def optimize(self, model, **kw):
        return self.inner.optimize(model, **kw)


def test_a_backend_without_relax_conforms_and_solves_the_same():
    assert conformance(PlainBackend(), "backend") is None
    assert not hasattr(PlainBackend(), "relax")
    system, day = small_system(), small_day(4)
    net = random_net(2 * system.units.count, [4], 7, system.units.count)
    cfg = {"criterion": "every-online-unit", "time_limit_s": 20, "threads": 1}
    for form in ("check", "tight"):
        plain = solve_uc(system, day, net, {**cfg, "formulation": form}, PlainBackend())
        own = solve_uc(system, day, net, {**cfg, "formulation": form}, CbcBackend())
        assert plain.status == own.status == "optimal", plain.message
        assert plain.objective == pytest.approx(own.objective, rel=1e-9)
        assert plain.root_lp == pytest.approx(own.root_lp, rel=1e-9)


@pytest.mark.parametrize("backend", [CbcBackend, HighsBackend])
def test_relax_solves_the_lp_in_place_and_leaves_the_model_a_milp(backend):
    be = backend()
    m = be.new_model("t")
    x = m.add_var(var_type=mip.INTEGER, ub=10)
    m.objective = mip.maximize(x)
    m += 2 * x <= 7
    assert be.relax(m, time_limit_s=10, threads=1) == mip.OptimizationStatus.OPTIMAL
    assert m.objective_value == pytest.approx(3.5)
    res = be.optimize(m, time_limit_s=10, mip_gap=1e-6, threads=1)
    assert res["status"] == "optimal" and res["objective"] == pytest.approx(3.0)


def test_every_formulation_has_a_strategy():
    assert set(STRATEGIES) == {"tight", "paper", "check", "check-lazy"}


class _StoppedModel:
    """What python-mip shows after a time-limited stop: an incumbent and a bound."""

    def __init__(self, status, objective: float, bound: float):
        self._st, self.objective_value, self.objective_bound = status, objective, bound
        self.max_mip_gap = self.max_mip_gap_abs = self.threads = None

    def optimize(self, max_seconds: float):  # noqa: ARG002
        return self._st


@pytest.mark.parametrize("bound, kept", [(95.0, 95.0), (100.0, None), (100.0 + 1e-3, None)])
def test_a_stopped_solve_claiming_a_zero_gap_reports_no_bound(bound, kept):
    """CBC stopped by its limit before a bound reports the incumbent as its bound (a 0.65 s
    29-unit master): the backend returns no bound then, never a false proof; an optimal
    solve and a real bound below the incumbent are kept."""
    res = CbcBackend().optimize(_StoppedModel(mip.OptimizationStatus.FEASIBLE, 100.0, bound),
                                time_limit_s=1, mip_gap=1e-4, threads=1)
    assert res["status"] == "feasible" and res["best_bound"] == kept
    done = CbcBackend().optimize(_StoppedModel(mip.OptimizationStatus.OPTIMAL, 100.0, 100.0),
                                 time_limit_s=1, mip_gap=1e-4, threads=1)
    assert done["status"] == "optimal" and done["best_bound"] == 100.0

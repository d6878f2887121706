"""One test per hookspec: an in-process plugin registers a component (or an option) through
the hook and the host uses it (the datasette convention: each hook has a test named after it)."""
from __future__ import annotations

from functools import partial
from pathlib import Path

import click
import numpy as np

import fscuc
from fscuc import hookspecs, plugins
from fscuc.cli import main
from fscuc.errors import ParamError
from fscuc.plugins import load_registry
from fscuc.protocols import conformance, no_progress
from fscuc.study import load_study
from fscuc.types import Layer, TrainedModel

TINY = Path(__file__).parent / "data" / "tiny.toml"


def test_every_hook_has_a_test_here():
    hooks = [n for n in dir(hookspecs) if n.startswith("fscuc_")]
    assert [h for h in hooks if f"test_{h}" not in globals()] == []


def test_fscuc_register_simulators(fscuc_system, fscuc_points):
    class Plugin:
        @fscuc.hookimpl
        def fscuc_register_simulators(self, register):
            class Slow:
                name, version = "swing-slow", "0.1"

                def check_params(self, params):
                    return dict(params)

                def simulate(self, system, points, params, progress=None):
                    base = load_registry().get("simulator", "swing")
                    return base.simulate(system, points, base.check_params({}))
            register(Slow())

    reg = load_registry(extra={"p": Plugin()})
    labels = reg.get("simulator", "swing-slow").simulate(fscuc_system, fscuc_points, {})
    assert labels.nadir_hz.shape == (64,) and np.all(labels.nadir_hz < 50)


def test_fscuc_register_losses():
    import torch

    class Plugin:
        @fscuc.hookimpl
        def fscuc_register_losses(self, register):
            class Cubic:
                name, version = "cubic", "0.1"

                def check_params(self, params):
                    return dict(params)

                def make(self, params):
                    return lambda y, y_hat: ((y_hat - y).abs() ** 3).mean()
            register(Cubic())

    reg = load_registry(extra={"p": Plugin()})
    fn = reg.get("loss", "cubic").make({})
    assert float(fn(torch.zeros(2), torch.tensor([1.0, 2.0]))) == 4.5


def test_fscuc_register_predictors():
    class Plugin:
        @fscuc.hookimpl
        def fscuc_register_predictors(self, register):
            class Mean:
                name, version, uses_loss = "mean", "0.1", False

                def check_params(self, params):
                    return dict(params)

                def fit(self, x_train, y_train, x_val, y_val, *, params, loss, limit_hz, system,
                        seed, progress=None):
                    f = x_train.shape[1]
                    return TrainedModel("mean", [Layer(np.zeros((1, f)),
                                                       np.array([y_train.mean()]))],
                                        "nadir_hz", limit_hz)
            register(Mean())

    reg = load_registry(extra={"p": Plugin()})
    study = load_study(TINY, reg)
    m = reg.get("predictor", "mean").fit(np.ones((4, 20)), np.arange(4.0), None, None,
                                         params={}, loss=None, limit_hz=49.2,
                                         system=study.system, seed=0)
    assert m.forward(np.ones((3, 20))).tolist() == [1.5, 1.5, 1.5]


def test_fscuc_register_backends():
    import mip

    class Plugin:
        @fscuc.hookimpl
        def fscuc_register_backends(self, register):
            cbc = load_registry().get("backend", "cbc")

            class Wrapped:
                name, version = "cbc-wrapped", "0.1"
                calls = 0

                def check_params(self, params):
                    return dict(params)

                def new_model(self, name):
                    return cbc.new_model(name)

                def optimize(self, model, **kw):
                    Wrapped.calls += 1
                    return cbc.optimize(model, **kw)
            register(Wrapped())

    reg = load_registry(extra={"p": Plugin()})
    b = reg.get("backend", "cbc-wrapped")
    m = b.new_model("t")
    x = m.add_var(var_type=mip.INTEGER, ub=10)
    m.objective = mip.maximize(x)
    m += 2 * x <= 7
    res = b.optimize(m, time_limit_s=10, mip_gap=1e-6, threads=1)
    assert res["status"] == "optimal" and abs(res["objective"] - 3) < 1e-9
    assert type(b).calls == 1


def test_fscuc_register_executors():
    class Plugin:
        @fscuc.hookimpl
        def fscuc_register_executors(self, register):
            register(Reversed())

    reg = load_registry(extra={"p": Plugin()})
    executor = reg.get("executor", "reversed")
    assert conformance(executor, "executor") is None  # the Protocol's signature, exactly
    out = dict(executor.map(lambda t: t * t, [1, 2, 3], jobs=1, params={}))
    assert out == {0: 1, 1: 4, 2: 9}


class Reversed:
    """Runs tasks in reverse order: results must not depend on order."""
    name, version = "reversed", "0.1"

    def check_params(self, params):
        return dict(params)

    def map(self, fn, tasks, *, jobs, params=None, progress=no_progress):
        tasks = list(tasks)
        for i in reversed(range(len(tasks))):
            yield i, fn(tasks[i])


def _cli(args: list[str]) -> int:
    try:
        main(args)
    except SystemExit as exc:
        return exc.code
    return 0


def test_fscuc_add_run_options(monkeypatch, capsys, tmp_path):
    seen = []

    class Echo(Reversed):
        name = "echo"

        def check_params(self, params):
            seen.append(dict(params))
            raise ParamError("level", "seen")  # stops before the run: the options are the point

    class Plugin:
        @fscuc.hookimpl
        def fscuc_register_executors(self, register):
            register(Echo())

        @fscuc.hookimpl
        def fscuc_add_run_options(self, register):
            register("--echo-level", "level", type=click.IntRange(0, 9), help="How loud.")

    monkeypatch.setattr(plugins, "load_registry", partial(load_registry, extra={"p": Plugin()}))
    assert _cli(["run", "--help"]) == 0
    assert "--echo-level INTEGER RANGE  How loud." in capsys.readouterr().out
    run = ["run", str(TINY), "--db", str(tmp_path / "s.duckdb"), "--executor", "echo"]
    for extra, params in (([], {}), (["--echo-level", "3"], {"level": 3})):
        assert _cli(run + extra) == 2
        assert capsys.readouterr().err == (
            "fscuc run: error: Invalid value for --executor: level: seen\n")
        assert seen.pop() == params  # only what was given, under the parameter name
    assert _cli(run + ["--echo-level", "12"]) == 2 and not seen  # click checks the type
    assert "'--echo-level': 12 is not in the range 0<=x<=9" in capsys.readouterr().err
    assert not (tmp_path / "s.duckdb").exists()

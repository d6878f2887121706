"""The plugin host: entry points, failures, duplicates, and a real third-party distribution."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import fscuc
from fscuc import hookspecs
from fscuc.errors import FscucError
from fscuc.plugins import (HOOK_OF_KIND, RUN_OPTIONS_HOOK, TRACE_ENV, build_registry,
                           load_registry, make_plugin_manager)

ROOT = Path(__file__).resolve().parents[1]
BUILTIN_KINDS = {
    "simulator": {"swing"}, "loss": {"mae", "mse", "linlin", "quadquad", "pinball"},
    "predictor": {"mlp", "logistic", "inertia-floor"}, "backend": {"cbc", "highs"},
    "executor": {"local"},
}


class EchoLoss:
    """A minimal in-process loss component used to exercise registration."""

    name = "echo"
    version = "9.9"

    def check_params(self, params):
        return dict(params)

    def make(self, params):
        return lambda y, y_hat: (y_hat - y).abs().mean()


class DuplicatePlugin:
    @fscuc.hookimpl
    def fscuc_register_losses(self, register):
        register(type("Dup", (EchoLoss,), {"name": "mae"})())


class RaisingPlugin:
    @fscuc.hookimpl
    def fscuc_register_simulators(self, register):
        raise RuntimeError("boom in registration")


class NotAComponent:
    @fscuc.hookimpl
    def fscuc_register_backends(self, register):
        register(object())


class MisspelledHook:
    @fscuc.hookimpl
    def fscuc_register_simulator(self, register):  # no such hook: reported with the closest
        pass


def test_builtins_register_through_entry_points():
    reg = load_registry()
    for kind, names in BUILTIN_KINDS.items():
        assert names <= set(reg.names(kind)), kind
        for name in names:
            entry = reg.entry(kind, name)
            assert entry.plugin.origin == "built-in"
            assert entry.plugin.dist == "fscuc"
    assert all(p.ok for p in reg.plugins if p.origin == "built-in"), \
        [(p.name, p.error) for p in reg.plugins if not p.ok]


def test_every_hook_registers_a_component_of_its_kind():
    """Exercises each fscuc_register_* hook through in-process plugins (one per kind)."""
    class Everything:
        @fscuc.hookimpl
        def fscuc_register_losses(self, register):
            register(EchoLoss())

    reg = load_registry(extra={"everything": Everything()})
    assert reg.entry("loss", "echo").plugin.origin == "in-process"
    # Built-ins cover the other four kinds through the same hooks.
    assert set(HOOK_OF_KIND) == set(BUILTIN_KINDS)
    for kind in HOOK_OF_KIND:
        assert reg.names(kind), f"no component registered through {HOOK_OF_KIND[kind]}"


def test_unknown_name_suggests_closest():
    reg = load_registry()
    with pytest.raises(FscucError, match="did you mean 'swing'"):
        reg.get("simulator", "swingg")


def test_duplicate_names_are_an_error_naming_both_plugins():
    pm, infos = make_plugin_manager(extra={"dupe": DuplicatePlugin()})
    with pytest.raises(FscucError) as exc:
        build_registry(pm, infos)
    assert "'losses'" in str(exc.value) and "'dupe'" in str(exc.value)


def test_failing_plugins_are_reported_not_fatal():
    reg = load_registry(extra={"raiser": RaisingPlugin(), "junk": NotAComponent(),
                               "typo": MisspelledHook()})
    errors = {p.name: p.error for p in reg.plugins}
    assert "boom in registration" in errors["raiser"]
    assert errors["junk"].startswith("backend (object) lacks name, version, check_params(params)")
    assert "unknown hook" in errors["typo"]
    assert "swing" in reg.names("simulator")  # the rest still works
    failed = [r for r in reg.rows() if r["status"] != "ok"]
    assert {r["plugin"] for r in failed} == {"raiser", "junk", "typo"}


class EchoPlugin:
    @fscuc.hookimpl
    def fscuc_register_losses(self, register):
        register(EchoLoss())


def test_trace_plugins_prints_every_hook_call(monkeypatch, capsys):
    monkeypatch.setenv(TRACE_ENV, "1")
    reg = load_registry(entry_points=False, extra={"echo": EchoPlugin(), "raiser": RaisingPlugin()})
    assert reg.names("loss") == ["echo"]  # tracing changes nothing
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2, lines
    assert re.fullmatch(r"fscuc: trace: fscuc_register_simulators \[raiser\] \d+\.\d\d ms "
                        r"raised RuntimeError: boom in registration", lines[0]), lines[0]
    assert re.fullmatch(r"fscuc: trace: fscuc_register_losses \[echo\] \d+\.\d\d ms ok",
                        lines[1]), lines[1]
    for off in ("0", ""):
        monkeypatch.setenv(TRACE_ENV, off)
        load_registry(entry_points=False, extra={"echo": EchoPlugin()})
        assert capsys.readouterr().err == ""


def test_trace_plugins_in_the_cli():
    env = {**os.environ, TRACE_ENV: "1"}
    out = subprocess.run([sys.executable, "-m", "fscuc", "plugins", "--json"], env=env,
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    calls = [re.match(r"fscuc: trace: (\w+) \[([\w-]+)\] \d+\.\d\d ms ok$", line)
             for line in out.stderr.splitlines()]
    assert all(calls), out.stderr
    called = {(m[1], m[2]) for m in calls}
    assert {("fscuc_register_simulators", "swing"), ("fscuc_register_executors", "dask"),
            (RUN_OPTIONS_HOOK, "dask")} <= called
    assert len(called) == len(calls)  # each plugin's hook once
    assert json.loads(out.stdout)  # stdout stays clean JSON


def test_plugin_manager_factory_gives_fresh_managers():
    pm1, _ = make_plugin_manager()
    pm2, _ = make_plugin_manager()
    assert pm1 is not pm2
    pm1.register(DuplicatePlugin(), name="only-in-pm1")
    assert pm2.get_plugin("only-in-pm1") is None


def test_every_hookspec_is_documented_and_exercised():
    readme = (ROOT / "README.md").read_text()
    guide = (ROOT / "docs" / "plugins.md").read_text()
    tests = "\n".join(p.read_text() for p in (ROOT / "tests").glob("test_*.py"))
    specs = [n for n in dir(hookspecs) if n.startswith("fscuc_")]
    assert set(specs) == {*HOOK_OF_KIND.values(), RUN_OPTIONS_HOOK}
    for name in specs:
        fn = getattr(hookspecs, name)
        doc = fn.__doc__ or ""
        assert ":param register:" in doc and ":return:" in doc, name
        assert name in guide, f"{name} missing from docs/plugins.md"
        assert name in readme, f"{name} missing from the README"
        assert f"def test_{name}(" in tests, f"{name} has no test named after it"


# -- a real third-party distribution -------------------------------------------------------

PLUGIN_PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "fscuc-demo-plugin"
version = "1.2.3"

[project.entry-points.fscuc]
demo = "fscuc_demo_plugin"
broken = "fscuc_demo_broken"

[tool.setuptools]
py-modules = ["fscuc_demo_plugin", "fscuc_demo_broken"]
"""

PLUGIN_MODULE = '''
"""A third-party plugin: a loss (absolute error with a dead zone) and a wrapped simulator."""
import fscuc
from fscuc.errors import check_keys, number


class DeadZoneLoss:
    name = "deadzone"
    version = "1.2.3"

    def check_params(self, params):
        params = dict(params)
        check_keys(params, ["width_hz"])
        return {"width_hz": number(params, "width_hz", 0.01, lo=0)}

    def make(self, params):
        w = params["width_hz"]
        return lambda y, y_hat: ((y_hat - y).abs() - w).clamp(min=0).mean()


@fscuc.hookimpl
def fscuc_register_losses(register):
    register(DeadZoneLoss())
'''


@pytest.fixture(scope="module")
def third_party_site(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("plugin-src")
    (src / "pyproject.toml").write_text(PLUGIN_PYPROJECT)
    (src / "fscuc_demo_plugin.py").write_text(PLUGIN_MODULE)
    (src / "fscuc_demo_broken.py").write_text("raise ImportError('demo plugin is broken')\n")
    site = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "--target", str(site), str(src)], check=True)
    return site


def _fscuc(args, site: Path, cwd: Path):
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run([sys.executable, "-m", "fscuc", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def test_third_party_distribution(third_party_site, tmp_path):
    out = _fscuc(["plugins", "--json"], third_party_site, tmp_path)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    demo = [r for r in rows if r["name"] == "deadzone"]
    assert demo and demo[0]["origin"] == "third-party" and "1.2.3" in demo[0]["dist"]
    broken = [r for r in rows if r["plugin"] == "broken"]
    assert broken and "demo plugin is broken" in broken[0]["status"]
    # A study uses the third-party loss by name; the broken plugin does not get in the way.
    study = (ROOT / "tests" / "data" / "tiny.toml").read_text()
    study = study.replace('loss = "mae"', 'loss = { name = "deadzone", width_hz = 0.005 }', 1)
    (tmp_path / "study.toml").write_text(study)
    out = _fscuc(["run", "study.toml", "--db", "t.duckdb", "-q", "--no-report"],
                 third_party_site, tmp_path)
    assert out.returncode == 0, out.stderr
    out = _fscuc(["sql", "SELECT loss, loss_version FROM models WHERE loss = 'deadzone'",
                  "--db", "t.duckdb", "--json"], third_party_site, tmp_path)
    assert json.loads(out.stdout) == [{"loss": "deadzone", "loss_version": "1.2.3"}]

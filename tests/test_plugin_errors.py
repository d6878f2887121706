"""Plugin errors blame the plugin: its name, its file and line; plugins that register nothing
are listed with the reason; every misspelled hook and every signature mismatch is named.

A real distribution (installed with ``pip --target``, as in ``test_plugins.py``) covers the
import-error path, ``fscuc plugins`` and ``fscuc validate``; in-process plugins the rest.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import fscuc
from fscuc import blame
from fscuc.cli import main
from fscuc.errors import FscucError, PluginError
from fscuc.plugins import HOOK_OF_KIND, load_registry
from fscuc.study import load_study

HERE = Path(__file__)
TINY = (HERE.parent / "data" / "tiny.toml").read_text()
SFR_STUDY = TINY.replace('simulator = "swing"', 'simulator = { name = "sfr", mode = "oops" }')


def _line(marker: str, text: str | None = None) -> int:
    """The one line holding ``marker`` in ``text``, or the ``# marker`` comment of this file."""
    if text is None:
        text, marker = HERE.read_text(), f"# {marker}"
    hits = [i for i, t in enumerate(text.splitlines(), 1) if marker in t]
    assert len(hits) == 1, (marker, hits)
    return hits[0]


# -- a real third-party distribution -------------------------------------------------------

PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "fscuc-author-demo"
version = "0.1"

[project.entry-points.fscuc]
sfr = "fscuc_sfr.plugin"
badimport = "fscuc_badimport"
undecorated = "fscuc_undecorated"

[tool.setuptools]
packages = ["fscuc_sfr"]
py-modules = ["fscuc_badimport", "fscuc_undecorated"]
"""

SFR_PLUGIN = '''
import fscuc
from fscuc_sfr import tables


class Sfr:
    name, version = "sfr", "0.1"

    def check_params(self, params):
        return {"gain": tables.gain(params.get("mode", "default"))}

    def simulate(self, system, points, params, progress=None):
        raise NotImplementedError


@fscuc.hookimpl
def fscuc_register_simulators(register):
    register(Sfr())
'''

SFR_TABLES = '''GAINS = {"default": 1.0}


def gain(mode):
    return GAINS[mode]  # the bug
'''

FILES = {
    "pyproject.toml": PYPROJECT,
    "fscuc_sfr/__init__.py": "",
    "fscuc_sfr/plugin.py": SFR_PLUGIN,
    "fscuc_sfr/tables.py": SFR_TABLES,
    "fscuc_badimport.py": 'CONFIG = {"a": 1}\nVALUE = CONFIG["b"]\n',
    "fscuc_undecorated.py": "def fscuc_register_simulators(register):\n    pass\n",
}


@pytest.fixture(scope="module")
def author_site(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("author-src")
    for name, text in FILES.items():
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        (src / name).write_text(text)
    site = tmp_path_factory.mktemp("author-site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "--target", str(site), str(src)], check=True)
    return site


def _fscuc(args, site: Path, cwd: Path, **env):
    base = {k: v for k, v in os.environ.items() if k != "FSCUC_DEBUG"}
    env = {**base, "PYTHONPATH": str(site), **env}
    return subprocess.run([sys.executable, "-m", "fscuc", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def plugin_rows(author_site, tmp_path_factory) -> dict[str, dict]:
    out = _fscuc(["plugins", "--json"], author_site, tmp_path_factory.mktemp("cwd"))
    assert out.returncode == 0, out.stderr
    return {r["plugin"]: r for r in json.loads(out.stdout)}


def test_import_error_shows_file_and_line(plugin_rows):
    assert plugin_rows["badimport"]["status"] == (
        "failed: cannot import fscuc_badimport (fscuc_badimport.py:2 in <module>): "
        "KeyError: 'b'")
    assert plugin_rows["sfr"]["status"] == "ok" and plugin_rows["sfr"]["name"] == "sfr"


def test_undecorated_module_is_listed(plugin_rows):
    assert plugin_rows["undecorated"]["status"] == (
        "registers nothing: function 'fscuc_register_simulators' lacks @fscuc.hookimpl")


def _sfr_error(study: Path) -> str:
    line = _line('simulator = { name = "sfr"', SFR_STUDY)
    where = f"fscuc_sfr{os.sep}tables.py:{_line('# the bug', SFR_TABLES)} in gain"
    return (f"fscuc: error: {study}:{line}: dataset.simulator: plugin 'sfr' raised inside "
            f"check_params ({where}): KeyError: 'oops'")


def test_check_params_bug_blames_the_plugin(author_site, tmp_path):
    study = tmp_path / "study.toml"
    study.write_text(SFR_STUDY)
    out = _fscuc(["validate", str(study)], author_site, tmp_path)
    assert out.returncode == 2, out.stderr
    assert out.stderr == _sfr_error(study) + "\n"


@pytest.mark.parametrize("args,env", [(["--debug", "validate"], {}),
                                      (["run", "--debug"], {}),
                                      (["validate"], {"FSCUC_DEBUG": "1"})],
                         ids=["--debug", "run --debug", "FSCUC_DEBUG"])
def test_debug_prints_the_plugin_traceback(author_site, tmp_path, args, env):
    study = tmp_path / "study.toml"
    study.write_text(SFR_STUDY)
    out = _fscuc([*args, str(study)], author_site, tmp_path, **env)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.splitlines()
    at = lines.index(_sfr_error(study))  # the one-line message, then the traceback
    assert lines[at + 1] == "Traceback (most recent call last):"
    tables = os.path.join("fscuc_sfr", "tables.py")
    assert any(tables in ln and ", in gain" in ln for ln in lines[at:]), out.stderr
    assert lines[-1] == "KeyError: 'oops'"
    # The plugin that failed to import is shown with its traceback too.
    head = ("fscuc: plugin 'badimport' failed: cannot import fscuc_badimport "
            "(fscuc_badimport.py:2 in <module>): KeyError: 'b'")
    assert lines[lines.index(head) + 1] == "Traceback (most recent call last):"


# -- internal errors: one line, the traceback with --debug / FSCUC_DEBUG --------------------

def _boom():
    raise RuntimeError("boom")  # internal-error marker


@pytest.mark.parametrize("argv,env,debug", [
    (["validate"], {}, False), (["--debug", "validate"], {}, True),
    (["validate"], {"FSCUC_DEBUG": "1"}, True)], ids=["plain", "--debug", "FSCUC_DEBUG"])
def test_internal_error_traceback_only_when_debugging(argv, env, debug, monkeypatch, capsys,
                                                      tmp_path):
    monkeypatch.delenv("FSCUC_DEBUG", raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setattr("fscuc.cli.validate.registry", _boom)
    (tmp_path / "s.toml").write_text(TINY)
    with pytest.raises(SystemExit) as exc:
        main([*argv, str(tmp_path / "s.toml")])
    assert exc.value.code == 1
    lines = capsys.readouterr().err.splitlines()
    if not debug:
        assert lines == ["fscuc: internal error: RuntimeError: boom (run with --debug or set "
                         "FSCUC_DEBUG=1 for the traceback)"]
        return
    assert lines[:2] == ["fscuc: internal error: RuntimeError: boom",
                         "Traceback (most recent call last):"]
    assert f'line {_line("internal-error marker")}, in _boom' in "\n".join(lines)
    assert lines[-1] == "RuntimeError: boom"
    assert blame.debug_enabled() == bool(env)  # main() leaves no --debug state behind


# -- in-process plugins --------------------------------------------------------------------

def _in_process(**plugins):
    return load_registry(entry_points=False, extra=plugins)


class Undecorated:
    def fscuc_register_simulators(self, register):  # no @fscuc.hookimpl
        register(object())


class NoHooks:
    def register_simulators(self, register):
        pass


class RegistersNone:
    @fscuc.hookimpl
    def fscuc_register_simulators(self, register):
        pass


def test_plugins_that_register_nothing_are_listed_and_hinted():
    reg = _in_process(undecorated=Undecorated(), nohooks=NoHooks(), none=RegistersNone())
    status = {r["plugin"]: r["status"] for r in reg.rows()}
    assert status == {
        "undecorated": "registers nothing: function 'fscuc_register_simulators' lacks "
                       "@fscuc.hookimpl",
        "nohooks": "registers nothing: no fscuc_* hook implementations",
        "none": "registers nothing: its hooks called register() for no component"}
    with pytest.raises(FscucError) as exc:
        reg.entry("simulator", "sfr")
    assert str(exc.value) == (
        "unknown simulator 'sfr'; allowed: (none) (plugin 'undecorated' registers nothing: "
        "function 'fscuc_register_simulators' lacks @fscuc.hookimpl; plugin 'nohooks' "
        "registers nothing: no fscuc_* hook implementations; plugin 'none' registers nothing: "
        "its hooks called register() for no component; see `fscuc plugins`)")


class TwoTypos:
    @fscuc.hookimpl
    def fscuc_register_simulator(self, register):
        pass

    @fscuc.hookimpl
    def fscuc_register_loss(self, register):
        pass


def test_every_misspelled_hook_is_reported_with_the_closest_name():
    reg = _in_process(typos=TwoTypos())
    where = {n: f"{HERE.name}:{getattr(TwoTypos, n).__code__.co_firstlineno}"
             for n in ("fscuc_register_simulator", "fscuc_register_loss")}
    assert reg.plugins[0].error == (
        f"unknown hook 'fscuc_register_loss' in plugin 'typos' ({where['fscuc_register_loss']})"
        f"; did you mean 'fscuc_register_losses'?; unknown hook 'fscuc_register_simulator' in "
        f"plugin 'typos' ({where['fscuc_register_simulator']}); did you mean "
        f"'fscuc_register_simulators'?")


class RaisesInHook:
    @fscuc.hookimpl
    def fscuc_register_simulators(self, register):
        raise RuntimeError("boom in registration")  # hook marker


def test_a_raising_hook_shows_file_and_line():
    reg = _in_process(raiser=RaisesInHook())
    assert reg.plugins[0].error == (f"fscuc_register_simulators raised ({HERE.name}:"
                                    f"{_line('hook marker')}): RuntimeError: boom in "
                                    f"registration")


class Huber:
    name, version = "huber", "1.0"

    def check_params(self, params):
        return dict(params)


class NoParamsKeyword:
    name, version = "y", "0.1"

    def check_params(self, params):
        return dict(params)

    def map(self, fn, tasks, *, jobs=1, progress=None):
        yield from enumerate(map(fn, tasks))


class NoSeed:
    name, version, uses_loss = "p", "0.1", False

    def check_params(self, params):
        return dict(params)

    def fit(self, x_train, y_train, x_val, y_val, *, params, loss, limit_hz, system,
            progress=None):
        raise NotImplementedError


class ExtraRequired(NoSeed):
    def fit(self, x_train, y_train, x_val, y_val, window, **kw):
        raise NotImplementedError


class Absorbs(NoSeed):
    name = "absorbs"

    def fit(self, x_train, y_train, x_val, y_val, **kw):
        raise NotImplementedError


class Nameless:
    def check_params(self, params):
        return dict(params)


FIT = "fit(x_train, y_train, x_val, y_val, *, params, loss, limit_hz, system, seed, progress)"


@pytest.mark.parametrize("kind,comp,error", [
    ("loss", Huber(), "loss 'huber' (Huber) lacks make(params)"),
    ("executor", NoParamsKeyword(), "executor 'y' (NoParamsKeyword): map() has no keyword "
                                    "'params' (expected map(fn, tasks, *, jobs, params, "
                                    "progress))"),
    ("predictor", NoSeed(), f"predictor 'p' (NoSeed): fit() has no keyword 'seed' "
                            f"(expected {FIT})"),
    ("predictor", ExtraRequired(), f"predictor 'p' (ExtraRequired): fit() requires 'window', "
                                   f"which fscuc does not always pass (expected {FIT})"),
    ("loss", Nameless(), "loss (Nameless) lacks name, version, make(params)"),
    ("loss", Huber, "loss Huber is a class; register an instance: register(Huber())"),
], ids=["missing-method", "missing-keyword", "missing-seed", "extra-required", "nameless",
        "a-class"])
def test_signature_mismatch_is_named(kind, comp, error):
    hook = HOOK_OF_KIND[kind]
    plugin = type("P", (), {hook: fscuc.hookimpl(lambda self, register: register(comp))})()
    reg = _in_process(x=plugin)
    assert reg.plugins[0].error == error
    assert [r["status"] for r in reg.rows()] == [f"failed: {error}"]


def test_kwargs_absorb_keywords():
    class Plugin:
        @fscuc.hookimpl
        def fscuc_register_predictors(self, register):
            register(Absorbs())

    reg = _in_process(ok=Plugin())
    assert reg.plugins[0].ok and reg.names("predictor") == ["absorbs"]


# -- check_params bugs, in process; blame.describe for the runner -----------------------------

class BuggySim:
    name, version = "buggy", "0.1"

    def check_params(self, params):
        return {"k": params["oops"]}  # check_params marker

    def simulate(self, system, points, params, progress=None):
        return _helper()


def _helper():
    raise ValueError("diverged")  # simulate marker


class BuggyPlugin:
    @fscuc.hookimpl
    def fscuc_register_simulators(self, register):
        register(BuggySim())


def test_check_params_bug_in_process_is_a_plugin_error(tmp_path):
    reg = load_registry(extra={"buggy": BuggyPlugin()})
    study = tmp_path / "s.toml"
    text = TINY.replace('simulator = "swing"', 'simulator = "buggy"')
    study.write_text(text)
    with pytest.raises(PluginError) as exc:
        load_study(study, reg)
    assert str(exc.value) == (
        f"{study}:{_line('simulator = ', text)}: dataset.simulator: plugin 'buggy' raised "
        f"inside check_params ({HERE.name}:{_line('check_params marker')}): KeyError: 'oops'")
    assert exc.value.exit_code == 2 and isinstance(exc.value.original, KeyError)


def test_describe_blames_the_plugin_for_a_runtime_error():
    reg = load_registry(entry_points=False, extra={"buggy": BuggyPlugin()})
    entry = reg.entry("simulator", "buggy")
    with pytest.raises(ValueError) as exc:
        entry.component.simulate(None, None, {})
    line = _line("simulate marker")
    assert blame.describe(exc.value, entry, during="simulate") == (
        f"plugin 'buggy' raised inside simulate ({HERE.name}:{line} in _helper): "
        f"ValueError: diverged")
    assert blame.describe(exc.value, entry) == (
        f"plugin 'buggy' ({HERE.name}:{line} in _helper): ValueError: diverged")


# -- options of fscuc run (fscuc_add_run_options) ---------------------------------------------

class Ray:
    name, version = "ray", "0.1"

    def check_params(self, params):
        return dict(params)

    def map(self, fn, tasks, *, jobs, params=None, progress=None):
        yield from enumerate(map(fn, tasks))


def _options_plugin(add):
    """A plugin with the ``ray`` executor whose options hook adds ``--ray-address``, then
    calls ``add(register)``."""
    def options(self, register):
        register("--ray-address")
        add(register)
    return type("RayPlugin", (), {
        "fscuc_register_executors": fscuc.hookimpl(lambda self, register: register(Ray())),
        "fscuc_add_run_options": fscuc.hookimpl(options)})()


def _raise(register):
    raise RuntimeError("boom in options")  # options marker: raise


def _default(register):
    register("--ray-port", type=int, default=1)  # options marker: default


def _typo(register):
    register("--ray-port", typo=1)  # options marker: typo


RAISED = f"fscuc_add_run_options raised ({HERE.name}:"


@pytest.mark.parametrize("add,error", [
    (_raise, f"{RAISED}{_line('options marker: raise')} in _raise): RuntimeError: boom in "
             f"options"),
    (_default, f"{RAISED}{_line('options marker: default')} in _default): ValueError: run "
               f"option ['--ray-port']: 'default' is not allowed (an option reaches the "
               f"executor only when given, and never stops a run)"),
    (_typo, f"{RAISED}{_line('options marker: typo')} in _typo): TypeError: "
            f"Parameter.__init__() got an unexpected keyword argument 'typo'"),
    (lambda register: register("--address", "dask_address"),
     "fscuc_add_run_options: option '--address' is already added by plugin 'dask'"),
    (lambda register: register("--threads", "jobs"),
     "fscuc_add_run_options: option 'jobs' is one of fscuc run's own"),
    (lambda register: register("-q"), "fscuc_add_run_options: option '-q' is one of fscuc "
                                      "run's own"),
], ids=["raises", "default", "click-refuses", "another-plugins", "run-own-name", "run-own-flag"])
def test_a_broken_run_option_fails_its_plugin_only(add, error, monkeypatch, capsys, tmp_path):
    from functools import partial

    from fscuc import plugins

    monkeypatch.setattr(plugins, "load_registry",
                        partial(load_registry, extra={"ray": _options_plugin(add)}))

    def cli(*args):
        with pytest.raises(SystemExit) as exc:
            main(list(args))
            raise SystemExit(0)
        out = capsys.readouterr()
        return exc.value.code, out.out, out.err

    code, out, _ = cli("plugins", "--json")
    rows = {(r["plugin"], r["kind"]): r["status"] for r in json.loads(out)}
    assert code == 0 and rows[("ray", "-")] == f"failed: {error}"
    assert ("ray", "executor") not in rows and rows[("dask", "executor")] == "ok"
    code, out, _ = cli("run", "--help")
    assert code == 0 and "--ray-address" not in out
    assert out.count("--address") == out.count("--jobs") == out.count("--quiet") == 1
    code, _, err = cli("run", str(HERE.parent / "data" / "tiny.toml"), "--db",
                       str(tmp_path / "s.duckdb"), "--ray-address", "x")
    assert code == 2 and err == ("fscuc run: error: No such option '--ray-address'. Did you "
                                 "mean '--address'? (failed plugins: ray; see `fscuc "
                                 "plugins`)\n")
    assert not (tmp_path / "s.duckdb").exists()


def test_an_unusable_registry_is_reported_not_a_missing_option(monkeypatch, capsys):
    from functools import partial

    from fscuc import plugins

    class Duplicate:
        @fscuc.hookimpl
        def fscuc_register_executors(self, register):
            register(type("Local", (Ray,), {"name": "local"})())

    monkeypatch.setattr(plugins, "load_registry",
                        partial(load_registry, extra={"dup": Duplicate()}))
    with pytest.raises(SystemExit) as exc:
        main(["run", "study.toml", "--address", "tcp://h:8786"])
    assert exc.value.code == 2
    assert capsys.readouterr().err == (
        "fscuc: error: duplicate executor name 'local': registered by plugin 'local' (fscuc) "
        "and by plugin 'dup' (-); disable one with FSCUC_DISABLE_PLUGINS\n")

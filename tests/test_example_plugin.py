"""The example distribution of docs/plugins.md (plugins/example): installed as a third party
would install it, listed, used by a study, its own tests run, and its imports kept to fscuc.api.
"""
from __future__ import annotations

import ast
import inspect
import json
import os
import shutil
import subprocess
import sys
import tomllib
import typing
from pathlib import Path

import pytest

import fscuc.api
from fscuc import protocols

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "plugins" / "example"
COMPONENTS = {("simulator", "sfr"), ("loss", "huber"), ("predictor", "sk-mlp")}

# tests/data/tiny.toml with the example's components: sfr labels the dataset (closed form) and
# re-simulates the schedules (ODE with the governors' headroom), a torch mlp trains with the
# huber loss, and sk-mlp is a second predictor.
STUDY = """
[study]
name = "tiny-example"
seed = 3
limit_hz = 49.2

[system]
case = "ieee39-wind"

[dataset]
samples = 160
simulator = "sfr"

[[predictors]]
name = "mlp-huber"
predictor = "mlp"
hidden = [4]
loss = { name = "huber", delta_hz = 0.02 }
epochs = 40

[[predictors]]
name = "sk"
predictor = "sk-mlp"
hidden = [8]
max_iter = 400

[uc]
backend = "cbc"
time_limit_s = 20

[uc.day]
hours = 6

[[cases]]
name = "a"
predictor = "none"

[[cases]]
name = "b"
predictor = "mlp-huber"

[[cases]]
name = "c"
predictor = "sk"

[validation]
simulators = [{ name = "sfr", method = "ode", headroom = "limit" }]
"""


@pytest.fixture(scope="session")
def example_site(tmp_path_factory) -> Path:
    """plugins/example installed with pip into a private directory (no deps, no isolation).

    pip builds from a copy, so no build/ or egg-info is left in the source tree (a stale
    build/lib could otherwise install a module that no longer exists)."""
    src = tmp_path_factory.mktemp("example-src") / "example"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns(
        "build", "*.egg-info", "__pycache__", ".pytest_cache"))
    site = tmp_path_factory.mktemp("example-site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "--target", str(site), str(src)], check=True,
                   timeout=300)
    return site


def _run(args: list[str], site: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site), "OMP_NUM_THREADS": "1"}
    env.pop("FSCUC_DISABLE_PLUGINS", None)
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


def test_example_is_listed_as_third_party(example_site, tmp_path):
    out = _run(["-m", "fscuc", "plugins", "--json"], example_site, tmp_path)
    assert out.returncode == 0, out.stderr
    rows = {(r["kind"], r["name"]): r for r in json.loads(out.stdout)}
    for key in COMPONENTS:
        row = rows[key]
        assert row["origin"] == "third-party" and row["status"] == "ok", row
        assert row["version"] == "1.0.0" and row["dist"] == "fscuc-example 1.0.0", row
        assert row["plugin"].startswith("example-"), row


def test_example_study_runs_and_stores_versions(example_site, tmp_path):
    (tmp_path / "study.toml").write_text(STUDY)
    out = _run(["-m", "fscuc", "run", "study.toml", "--db", "t.duckdb", "-q", "--no-report"],
               example_site, tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr

    def sql(query: str) -> list[dict]:
        res = _run(["-m", "fscuc", "sql", query, "--db", "t.duckdb", "--json"], example_site,
                   tmp_path)
        assert res.returncode == 0, res.stderr
        return json.loads(res.stdout)

    assert sql("SELECT simulator, simulator_version FROM datasets") == \
        [{"simulator": "sfr", "simulator_version": "1.0.0"}]
    assert sql("SELECT name, predictor, predictor_version, loss, loss_version FROM models "
               "ORDER BY name") == [
        {"name": "mlp-huber", "predictor": "mlp", "predictor_version": "1", "loss": "huber",
         "loss_version": "1.0.0"},
        {"name": "sk", "predictor": "sk-mlp", "predictor_version": "1.0.0", "loss": None,
         "loss_version": None}]
    vals = sql("SELECT DISTINCT simulator, simulator_version FROM validations")
    assert vals == [{"simulator": "sfr", "simulator_version": "1.0.0"}]
    assert sql("SELECT count(*) AS n FROM validations") == [{"n": 3}]
    assert sql("SELECT count(*) AS n FROM failures") == [{"n": 0}]
    # The sk-mlp model reloads from the store as the network scikit-learn trained.
    layers = sql("SELECT layer_idx, len(bias) AS width FROM model_layers JOIN models "
                 "USING (model_key) WHERE predictor = 'sk-mlp' ORDER BY layer_idx")
    assert [r["width"] for r in layers] == [8, 1]


def test_example_own_tests_pass(example_site):
    """plugins/example/tests against the installed copy, fixtures from fscuc.testing."""
    # python -m pytest, then: which fscuc_example did the tests import?
    code = ("import sys, pytest\n"
            f"rc = pytest.main(['-q', '-p', 'no:cacheprovider', {str(EXAMPLE / 'tests')!r}])\n"
            "print('EXAMPLE_FROM', sys.modules['fscuc_example'].__file__)\n"
            "sys.exit(int(rc))\n")
    out = _run(["-c", code], example_site, ROOT)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert " passed" in out.stdout and "failed" not in out.stdout
    # They exercised the installed distribution, not the source tree.
    where = out.stdout.split("EXAMPLE_FROM ")[-1].strip()
    assert where.startswith(str(example_site)), where


def _fscuc_imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import of fscuc or a fscuc submodule in one file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names
                      if a.name == "fscuc" or a.name.startswith("fscuc.")]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and (
                node.module == "fscuc" or node.module.startswith("fscuc.")):
            names = [a.name for a in node.names]
            found.append((node.lineno, node.module if node.module != "fscuc"
                          else f"fscuc:{','.join(names)}"))
    return found


def test_example_imports_only_the_public_api():
    files = sorted(EXAMPLE.rglob("*.py"))
    assert len(files) >= 7  # the package and its tests
    bad, seen = [], set()
    for path in files:
        for line, module in _fscuc_imports(path):
            seen.add(module)
            if module not in ("fscuc.api", "fscuc:hookimpl"):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {module}")
    assert not bad, "the example may import only fscuc.api (and fscuc.hookimpl):\n" + \
        "\n".join(bad)
    assert "fscuc.api" in seen


def test_public_api_reexports_what_the_protocols_need():
    api = fscuc.api
    assert len(set(api.__all__)) == len(api.__all__)
    for name in api.__all__:
        assert hasattr(api, name), name
    assert api.hookimpl is fscuc.hookimpl and api.Labels is fscuc.types.Labels
    # Every fscuc type named in a Protocol signature is public.
    needed = set()
    for proto in protocols.KINDS.values():
        assert proto.__name__ in api.__all__
        for attr in ("check_params", "simulate", "make", "fit", "new_model", "optimize", "map"):
            fn = getattr(proto, attr, None)
            if fn is not None:
                hints = typing.get_type_hints(fn, vars(protocols))
                for hint in hints.values():
                    for obj in (hint, *typing.get_args(hint)):
                        if getattr(obj, "__module__", "").startswith("fscuc"):
                            needed.add(obj.__name__)
                progress = inspect.signature(fn).parameters.get("progress")
                if progress is not None:  # annotated with the Progress alias, default no_progress
                    assert progress.default is api.no_progress
                    needed |= {"Progress", "no_progress"}
    assert needed >= {"System", "OperatingPoints", "Labels", "TrainedModel", "Progress"}
    assert needed <= set(api.__all__), needed - set(api.__all__)


def test_main_run_does_not_collect_the_example_tests():
    """The main suite's testpaths keep plugins/example/tests out: they import fscuc_example,
    which only test_example_own_tests_pass installs."""
    ini = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert ini["testpaths"] == ["tests"]
    own = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())
    assert own["tool"]["pytest"]["ini_options"]["testpaths"] == ["tests"]
    assert own["project"]["version"] == "1.0.0"


def test_guide_shows_the_example_as_it_is():
    """docs/plugins.md: its >>> examples run, and every TOML line it shows is in the example's
    pyproject.toml or in the STUDY above."""
    import doctest

    guide = ROOT / "docs" / "plugins.md"
    result = doctest.testfile(str(guide), module_relative=False, verbose=False)
    assert result.attempted >= 1 and result.failed == 0
    text = guide.read_text()
    sources = (EXAMPLE / "pyproject.toml").read_text() + STUDY
    blocks = [b.split("```", 1)[0] for b in text.split("```toml\n")[1:]]
    assert len(blocks) >= 3
    for block in blocks:
        for line in block.splitlines():
            code = line.split(" #")[0].rstrip()
            if code and not code.lstrip().startswith("#"):
                assert code in sources, f"docs/plugins.md shows {code!r}, not in the example"

"""Faults a plugin author meets (issue 18): a failed item never leaves an older result on
show, a run with failures exits 1, unchecked hours are never counted secure, a NaN nadir
claimed converged is the plugin's error, and ``--recompute`` for plugin development."""
from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import numpy as np
import pytest

from fscuc.checks import PluginOutputError, check_labels
from fscuc.cli import main
from fscuc.plugins import load_registry
from fscuc.report.data import collect
from fscuc.report.figures import tradeoff_points
from fscuc.report.tables import SECURITY_COLUMNS, contradictions, security_rows, tradeoff_rows
from fscuc.runner import RunOptions, run_study
from fscuc.study import load_study
from fscuc.types import Labels

TINY = Path(__file__).parent / "data" / "tiny.toml"
ENV = "FSCUC_TEST_FAULTS"  # the plugin's version: 1.0 works, 1.1 raises

# A third-party distribution, installed by writing its files (no pip): its version comes from
# the environment so one module is both the working and the broken release.
PLUGIN = '''
"""sfr: swing with a nadir 1 Hz deeper; flaky: the inertia floor.  Version 1.1 of both
raises.  hide: unconverged (NaN) wherever swing sees a violation.  nan-conv: NaN nadirs at
samples 1 and 4 claimed converged."""
import os

import numpy as np

import fscuc

_SWING = []


def _version():
    return os.environ.get("FSCUC_TEST_FAULTS", "1.0")


def _get(kind, name):
    if not _SWING:
        from fscuc.plugins import load_registry
        _SWING.append(load_registry(entry_points=True))
    return _SWING[0].get(kind, name)


def _swing(system, points):
    swing = _get("simulator", "swing")
    return swing.simulate(system, points, swing.check_params({}))


class Sfr:
    name = "sfr"

    def __init__(self):
        self.version = _version()

    def check_params(self, params):
        return dict(params)

    def simulate(self, system, points, params, progress=None):
        if self.version == "1.1":
            raise RuntimeError("sfr 1.1: re-simulation diverged")
        labels = _swing(system, points)
        labels.nadir_hz = labels.nadir_hz - 1.0
        labels.simulator, labels.simulator_version = self.name, self.version
        return labels


class Hide:
    name, version = "hide", "1.0"

    def check_params(self, params):
        return {"below_hz": float(params.get("below_hz", 49.2))}

    def simulate(self, system, points, params, progress=None):
        labels = _swing(system, points)
        hidden = labels.nadir_hz < params["below_hz"]
        labels.converged = labels.converged & ~hidden
        labels.nadir_hz = np.where(hidden, np.nan, labels.nadir_hz)
        labels.simulator, labels.simulator_version = self.name, self.version
        return labels


class NanConverged:
    name, version = "nan-conv", "1.0"

    def check_params(self, params):
        return dict(params)

    def simulate(self, system, points, params, progress=None):
        labels = _swing(system, points)
        labels.nadir_hz[[1, 4]] = np.nan  # converged stays True: a plugin bug
        return labels


class Flaky:
    name, uses_loss = "flaky", False

    def __init__(self):
        self.version = _version()

    def check_params(self, params):
        return _get("predictor", "inertia-floor").check_params(params)

    def fit(self, x_train, y_train, x_val, y_val, *, params, loss, limit_hz, system, seed,
            progress=None):
        if self.version == "1.1":
            raise ValueError("flaky 1.1: training blew up")
        return _get("predictor", "inertia-floor").fit(
            x_train, y_train, x_val, y_val, params=params, loss=loss, limit_hz=limit_hz,
            system=system, seed=seed)


@fscuc.hookimpl
def fscuc_register_simulators(register):
    for sim in (Sfr(), Hide(), NanConverged()):
        register(sim)


@fscuc.hookimpl
def fscuc_register_predictors(register):
    register(Flaky())
'''

STUDY = TINY.read_text().replace('name = "tiny"', 'name = "faults"') + '''
[[predictors]]
name = "p-flaky"
predictor = "flaky"

[[cases]]
name = "c"
predictor = "p-flaky"

[validation]
simulators = ["swing", "sfr"]
'''


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    site = tmp_path_factory.mktemp("site")
    (site / "fscuc_faults_demo.py").write_text(PLUGIN)
    info = site / "fscuc_faults_demo-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fscuc-faults-demo\n"
                                   "Version: 1.0\n")
    (info / "entry_points.txt").write_text("[fscuc]\nfaults = fscuc_faults_demo\n")
    return site


def _fscuc(args, site: Path, cwd: Path, version: str):
    """``python -m fscuc`` with the plugin installed; stdout and stderr as one stream, in the
    order a terminal shows them."""
    env = {**os.environ, "PYTHONPATH": str(site), ENV: version, "COLUMNS": "200",
           "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "fscuc", *args], cwd=cwd, env=env, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=600)


@pytest.fixture(scope="module")
def base(site, tmp_path_factory) -> Path:
    """The study run with the plugin's 1.0: every item computed."""
    d = tmp_path_factory.mktemp("base")
    (d / "study.toml").write_text(STUDY)
    p = _fscuc(["run", "study.toml", "--db", "s.duckdb", "-q", "--no-report"], site, d, "1.0")
    assert p.returncode == 0, p.stdout
    return d


@pytest.fixture
def work(base, tmp_path) -> Path:
    """A copy of the 1.0 store and study in this test's own directory."""
    shutil.copy(base / "s.duckdb", tmp_path / "s.duckdb")
    (tmp_path / "study.toml").write_text(STUDY)
    return tmp_path


def _registry(site: Path):
    """The plugin's 1.0 in this process (keys equal the subprocess's)."""
    spec = importlib.util.spec_from_file_location("fscuc_faults_demo",
                                                  site / "fscuc_faults_demo.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return load_registry(extra={"faults": mod})


def _study_hash(db: Path, name: str) -> str:
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute("SELECT study_hash FROM studies WHERE name = ?", [name]).fetchone()[0]
    finally:
        con.close()


def _sql(db: Path, query: str, params=()):
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute(query, list(params)).fetchall()
    finally:
        con.close()


# -- point 1 and 2: a failing plugin release on a store holding the older result -------------

def test_a_failing_release_shows_no_older_result_and_exits_1(site, work):
    db = work / "s.duckdb"
    before = collect(str(db), _study_hash(db, "faults"))
    # The 1.0 results are there (sfr sorts first, so it is the trade-off's risk), else this
    # test could not see them go.
    assert [c["item"] for c in before.cases] == ["a", "b", "floor", "c"]
    assert [v["simulator"] for v in before.cases[0]["validations"]] == ["sfr", "swing"]
    assert [p[3] for p in tradeoff_points(before)] == [6.0, 6.0]

    run = _fscuc(["run", "study.toml", "--db", "s.duckdb", "-q"], site, work, "1.1")
    lines = run.stdout.strip().splitlines()
    assert run.returncode == 1, run.stdout
    assert lines[-1] == ("fscuc: 4 item(s) failed: train 'p-flaky', solve 'c', "
                         "validate 'a@sfr', validate 'b@sfr'; exit status 1")
    assert any(line.startswith("study 'faults'") for line in lines[:-1])  # the report, first

    report = _fscuc(["report", "faults", "--db", "s.duckdb", "--png", "png"], site, work, "1.1")
    assert report.returncode == 0, report.stdout
    assert "(sfr)" not in report.stdout and "(swing)" in report.stdout
    failed = [line for line in report.stdout.splitlines() if line.startswith("failed:")]
    assert failed == [
        # the component, then the plugin module and line that raised (fscuc.blame)
        "failed: train 'p-flaky' in plugin 'flaky': plugin 'faults' raised inside fit "
        "(fscuc_faults_demo.py:87): ValueError: flaky 1.1: training blew up",
        "failed: validate 'a@sfr' in plugin 'sfr': plugin 'faults' raised inside simulate "
        "(fscuc_faults_demo.py:41): RuntimeError: sfr 1.1: re-simulation diverged",
        "failed: validate 'b@sfr' in plugin 'sfr': plugin 'faults' raised inside simulate "
        "(fscuc_faults_demo.py:41): RuntimeError: sfr 1.1: re-simulation diverged"]
    assert "missing: solve 'c' (skipped: predictor 'p-flaky' has no trained model)" \
        in report.stdout
    assert sorted(p.name for p in (work / "png").glob("*.png")) == [
        "faults-commitment.png", "faults-nadir.png", "faults-tradeoff.png"]

    after = collect(str(db), _study_hash(db, "faults"))
    assert [c["item"] for c in after.cases] == ["a", "b", "floor"]
    assert [m["item"] for m in after.models] == ["floor", "mlp-mae"]
    assert all([v["simulator"] for v in c["validations"]] in ([], ["swing"]) for c in after.cases)
    swing = dict(_sql(db, "SELECT item, violations FROM current_validations WHERE study = "
                          "'faults'"))
    assert swing == {"a@swing": 5, "b@swing": 5}
    assert tradeoff_points(after) == [(c["item"], c["objective"] / 1e3, c["wall_s"],
                                       float(swing[f"{c['item']}@swing"]))
                                      for c in after.cases if c["objective"] is not None]

    sql = _fscuc(["sql", "SELECT stage, item, status, key IS NULL AS cleared FROM study_items "
                  "JOIN studies USING (study_hash) WHERE name = 'faults' AND status <> 'done' "
                  "ORDER BY stage, item", "--db", "s.duckdb", "--json"], site, work, "1.1")
    assert json.loads(sql.stdout) == [
        {"stage": "model", "item": "p-flaky", "status": "failed", "cleared": True},
        {"stage": "solve", "item": "c", "status": "skipped", "cleared": True},
        {"stage": "validation", "item": "a@sfr", "status": "failed", "cleared": True},
        {"stage": "validation", "item": "b@sfr", "status": "failed", "cleared": True},
        {"stage": "validation", "item": "c@sfr", "status": "skipped", "cleared": True},
        {"stage": "validation", "item": "c@swing", "status": "skipped", "cleared": True},
        {"stage": "validation", "item": "floor@sfr", "status": "skipped", "cleared": True},
        {"stage": "validation", "item": "floor@swing", "status": "skipped", "cleared": True}]
    sql = _fscuc(["sql", "SELECT count(*) AS n FROM current_validations WHERE simulator = 'sfr'",
                  "--db", "s.duckdb", "--json"], site, work, "1.1")
    assert json.loads(sql.stdout) == [{"n": 0}]


# -- point 3: NaN claimed converged; unconverged hours are unchecked --------------------------

def _labels(nadir: np.ndarray, converged: np.ndarray) -> Labels:
    n = len(nadir)
    z = np.zeros(n)
    return Labels(nadir_hz=nadir, coi_nadir_hz=z, rocof_hz_s=z, qss_hz=z, t_nadir_s=z,
                  nadir_bus=np.zeros(n, dtype=np.int64), converged=converged, wall_s=z)


def test_a_nan_nadir_claimed_converged_is_the_plugins_error():
    nadir = np.full(24, 49.5)
    nadir[[4, 7, 9]] = [np.nan, np.inf, np.nan]
    with pytest.raises(PluginOutputError) as err:
        check_labels(_labels(nadir, np.ones(24, dtype=bool)), 24, "sfr")
    assert str(err.value) == ("simulator 'sfr' returned converged=True with a non-finite "
                              "nadir_hz at 3 of 24 samples (indices 4, 7, 9)")
    unconverged = np.ones(24, dtype=bool)
    unconverged[[4, 7, 9]] = False  # allowed: an unconverged sample has no nadir
    assert check_labels(_labels(nadir, unconverged), 24, "sfr").converged.sum() == 21


def _run(work: Path, site: Path, text: str, **options):
    (work / "other.toml").write_text(text)
    reg = _registry(site)
    return run_study(load_study(work / "other.toml", reg), reg, work / "s.duckdb",
                     options=RunOptions(**options))


def test_a_nan_nadir_claimed_converged_fails_the_validation_naming_the_plugin(site, work):
    text = STUDY.replace('name = "faults"', 'name = "nan"').replace('"swing", "sfr"',
                                                                     '"nan-conv"')
    summary = _run(work, site, text)
    assert summary.failed == ["validate:a@nan-conv", "validate:b@nan-conv"]
    error = ("PluginOutputError: simulator 'nan-conv' returned converged=True with a "
             "non-finite nadir_hz at 2 of 6 samples (indices 1, 4)")
    assert _sql(work / "s.duckdb", "SELECT item, plugin, error FROM failures WHERE run_id = ? "
                "ORDER BY item", [summary.run_id]) == [("a@nan-conv", "nan-conv", error),
                                                       ("b@nan-conv", "nan-conv", error)]
    d = collect(str(work / "s.duckdb"), summary.study_hash)
    assert [(f["stage"], f["item"], f["error"]) for f in d.failures] == [
        ("validate", "a@nan-conv", error), ("validate", "b@nan-conv", error)]
    assert all(not c["validations"] for c in d.cases)


def test_unconverged_hours_are_unchecked_and_never_counted_secure(site, work):
    db = work / "s.duckdb"
    # hide turns every hour swing sees violated into an unconverged one: all that is left
    # checked is secure, which is exactly what must not read as a secure schedule.
    hidden = _sql(db, "SELECT violation_hours FROM current_validations WHERE study = 'faults' "
                      "AND item = 'a@swing'")[0][0]
    assert hidden == 5
    text = STUDY.replace('name = "faults"', 'name = "hide"').replace('"swing", "sfr"',
                                                                      '"hide"')
    summary = _run(work, site, text)
    assert summary.failed == []
    assert _sql(db, "SELECT count(*) FILTER (WHERE NOT converged), count(*) FILTER (WHERE "
                    "violation IS NULL), count(*) FILTER (WHERE violation) FROM "
                    "validation_checks JOIN current_validations USING (validation_key) WHERE "
                    "study = 'hide' AND item = 'a@hide'") == [(hidden, hidden, 0)]
    d = collect(str(db), summary.study_hash)
    rows = {r[0]: dict(zip(SECURITY_COLUMNS, r)) for r in security_rows(d)}
    assert [rows["a"]["viol. hours (sim)"], rows["a"]["violations (sim)"]] == \
        [f"0/6, {hidden} unchecked (hide)", f"0/6, {hidden} unchecked"]
    notes = contradictions(d)
    assert not [n for n in notes if "not binding" in n]
    assert (f"case 'a': {hidden} of 6 hour(s) unchecked by hide (unconverged): counted "
            f"neither secure nor violated; its violations are a lower bound") in notes
    cols, trade = tradeoff_rows(d)
    risk = {r[0]: r[cols.index("simulated violations")] for r in trade}
    assert risk["a"] == f"0 + {hidden} unchecked"


# -- point 4: --recompute ------------------------------------------------------------------

def _computed(db: Path, run_id: str) -> list[str]:
    return _sql(db, "SELECT computed FROM runs WHERE run_id = ?", [run_id])[0][0]


def test_recompute_a_case_reruns_it_and_its_validations_only(site, work):
    summary = _run(work, site, STUDY, recompute=("solve:a",))
    db = work / "s.duckdb"
    assert _computed(db, summary.run_id) == ["solve:a", "validation:a@swing", "validation:a@sfr"]
    assert not summary.failed
    # The same key, its rows replaced (not added to): this run wrote them.
    assert _sql(db, "SELECT count(*), min(s.run_id) FROM solves s JOIN current_solves c "
                    "USING (solve_key) WHERE c.study = 'faults' AND c.item = 'a'") == [
        (1, summary.run_id)]
    assert _sql(db, "SELECT count(*) FROM schedules JOIN current_solves USING (solve_key) "
                    "WHERE study = 'faults' AND item = 'a'") == [(60,)]


def test_recompute_the_dataset_replaces_it_and_reruns_what_depends_on_it(site, work):
    summary = _run(work, site, STUDY, recompute=("dataset",))
    db = work / "s.duckdb"
    assert _computed(db, summary.run_id) == [
        "dataset:dataset", "model:mlp-mae", "model:floor", "model:p-flaky", "solve:b",
        "solve:floor", "solve:c", "validation:b@swing", "validation:b@sfr"]
    assert summary.reused == ["solve:a", "validation:a@swing", "validation:a@sfr"]
    assert _sql(db, "SELECT count(*), count(DISTINCT dataset_key) FROM samples") == [(160, 1)]
    assert _sql(db, "SELECT run_id FROM datasets") == [(summary.run_id,)]


@pytest.mark.parametrize("flag,message", [
    ("trian", "unknown stage 'trian'; did you mean 'train'? (allowed: dataset, loop, solve, "
              "train, validate)"),
    ("solve:z", "'solve:z': no solve item 'z' in the study; allowed: a, b, floor"),
    ("validate:c@swing", "'validate:c@swing': no validate item 'c@swing' in the study; did "
                         "you mean 'b@swing'? (allowed: a@swing, b@swing, floor@swing)"),
])
def test_recompute_rejects_bad_names_with_exit_2_and_the_store_untouched(base, tmp_path, capsys,
                                                                        flag, message):
    db = tmp_path / "s.duckdb"
    shutil.copy(base / "s.duckdb", db)
    before = db.read_bytes()
    try:
        main(["run", str(TINY), "--db", str(db), "-q", "--recompute", "train",
              "--recompute", flag])
        code = 0
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert err.splitlines() == [f"fscuc run: error: Invalid value for --recompute: {message}"]
    assert db.read_bytes() == before

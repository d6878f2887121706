"""The store: ordered named migrations, array inserts, read-only access, fidelity stage."""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import duckdb
import numpy as np
import pytest

from fscuc.cli import main
from fscuc.store import Store, insert_columns, migrate
from fscuc.store import records
from fscuc.store.records import fidelity_stats
from fscuc.store.schema import LATEST, MIGRATIONS

DATA = Path(__file__).parent / "data"


def test_migrations_are_ordered_named_and_recorded(tmp_path):
    store = Store(tmp_path / "s.duckdb")
    store.open_for_run()
    store.close()
    con = duckdb.connect(str(tmp_path / "s.duckdb"))
    steps = con.execute("SELECT step, name FROM schema_migrations ORDER BY step").fetchall()
    assert steps == [(i + 1, name) for i, (name, _) in enumerate(MIGRATIONS)]
    assert len(steps) == LATEST
    assert migrate(con, tmp_path / "s.duckdb") == []  # idempotent
    con.close()


def test_old_store_is_upgraded_in_place_keeping_data(tmp_path):
    path = tmp_path / "old.duckdb"
    con = duckdb.connect(str(path))
    con.execute("CREATE TABLE schema_migrations (step INTEGER PRIMARY KEY, name VARCHAR, "
                "applied_at TIMESTAMP DEFAULT current_timestamp)")
    con.execute(MIGRATIONS[0][1])
    con.execute("INSERT INTO schema_migrations (step, name) VALUES (1, ?)", [MIGRATIONS[0][0]])
    con.execute("INSERT INTO studies (study_hash, name) VALUES ('h', 'old study')")
    con.close()
    store = Store(path)
    store.open_for_run()
    store.close()
    con = duckdb.connect(str(path), read_only=True)
    assert con.execute("SELECT name FROM studies").fetchall() == [("old study",)]
    assert con.execute("SELECT max(step) FROM schema_migrations").fetchone()[0] == LATEST
    assert con.execute("SELECT count(*) FROM fidelity").fetchone()[0] == 0
    con.close()


def test_a_solve_without_a_model_keeps_no_study_seed_after_the_upgrade(tmp_path):
    """Step 0006: a model-less solve (and its validations) is shared by studies of any
    seed, so the seed of whichever came first goes; a learned one keeps its study's."""
    path = tmp_path / "old.duckdb"
    con = duckdb.connect(str(path))
    con.execute("CREATE TABLE schema_migrations (step INTEGER PRIMARY KEY, name VARCHAR, "
                "applied_at TIMESTAMP DEFAULT current_timestamp)")
    step = [name for name, _ in MIGRATIONS].index("0006_solve_seed_of_its_model")
    for i, (name, sql) in enumerate(MIGRATIONS[:step], start=1):
        con.execute(sql)
        con.execute("INSERT INTO schema_migrations (step, name) VALUES (?, ?)", [i, name])
    con.execute("INSERT INTO solves (solve_key, model_key, seed) VALUES ('s0', NULL, 7), "
                "('s1', 'm', 7)")
    con.execute("INSERT INTO validations (validation_key, solve_key, seed) VALUES "
                "('v0', 's0', 7), ('v1', 's1', 7)")
    con.close()
    store = Store(path)
    store.open_for_run()
    store.close()
    con = duckdb.connect(str(path), read_only=True)
    assert con.execute("SELECT solve_key, seed FROM solves ORDER BY 1").fetchall() == [
        ("s0", None), ("s1", 7)]
    assert con.execute("SELECT validation_key, seed FROM validations ORDER BY 1").fetchall() \
        == [("v0", None), ("v1", 7)]
    con.close()


def test_a_meta_record_is_checked_where_it_is_built(tmp_path):
    fields = dict(run_id="r", model_key=None, backend="cbc", backend_version="1",
                  formulation="check", criterion="largest-unit", settings={}, seed=None)
    records.SolveMeta(**fields)
    with pytest.raises(TypeError, match="sed"):  # misspelt
        records.SolveMeta(**{k: v for k, v in fields.items() if k != "seed"}, sed=1)
    with pytest.raises(TypeError, match="solve_key"):  # missing
        records.ValidationMeta(run_id="r", simulator="swing", simulator_version="1",
                               criterion="largest-unit", wall_s=0.0, seed=None)
    store = Store(tmp_path / "s.duckdb")
    store.open_for_run()
    with pytest.raises(TypeError, match="meta must be a SolveMeta, got dict"):
        records.write_solve(store, key="k", meta=fields, sol=None, day=None, unit_names=[],
                            kinetic_energy=None, study_hash="h", item="a")
    with store.reader() as con:
        assert con.execute("SELECT count(*) FROM study_items").fetchone()[0] == 0
    store.close()


def test_insert_columns_round_trips_lists(tmp_path):
    store = Store(tmp_path / "s.duckdb")
    store.open_for_run()
    x = np.random.default_rng(0).normal(size=(5, 3))
    with store.transaction() as con:
        insert_columns(con, "model_layers", {"model_key": "k", "layer_idx": np.arange(5),
                                             "n_out": np.ones(5, int), "n_in": np.ones(5, int),
                                             "weight": x, "bias": x[:, :1]})
    with store.reader() as con:
        rows = con.execute("SELECT weight FROM model_layers ORDER BY layer_idx").fetchall()
    store.close()
    assert np.array_equal(np.array([r[0] for r in rows]), x)  # float64 exactly


def test_transaction_rolls_back_on_error(tmp_path):
    store = Store(tmp_path / "s.duckdb")
    store.open_for_run()
    try:
        with store.transaction() as con:
            con.execute("INSERT INTO studies (study_hash, name) VALUES ('a', 'x')")
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    with store.reader() as con:
        assert con.execute("SELECT count(*) FROM studies").fetchone()[0] == 0
    store.close()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_inside_a_transaction_waits_for_its_commit(tmp_path, signum):
    """The CLI turns SIGTERM into KeyboardInterrupt; raised inside a DuckDB call it came back
    as DuckDB's "Query interrupted" RuntimeError.  Held, it arrives after the commit."""
    def interrupt(_signum, _frame):
        raise KeyboardInterrupt

    store = Store(tmp_path / "s.duckdb")
    store.open_for_run()
    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        with pytest.raises(KeyboardInterrupt):
            with store.transaction() as con:
                con.execute("INSERT INTO studies (study_hash, name) VALUES ('a', 'x')")
                os.kill(os.getpid(), signum)
                time.sleep(0.05)  # the handler runs here without the hold
                con.execute("INSERT INTO studies (study_hash, name) VALUES ('b', 'y')")
        assert signal.getsignal(signal.SIGTERM) is interrupt  # the handlers are restored
        with store.reader() as con:
            assert con.execute("SELECT count(*) FROM studies").fetchone()[0] == 2
    finally:
        signal.signal(signal.SIGTERM, old)
        store.close()


def test_fidelity_stats():
    a = np.array([49.0, 49.5, 48.8, np.nan])
    b = np.array([49.1, 49.4, 48.8, 49.0])
    s = fidelity_stats(a, b, np.isfinite(a))
    assert np.isclose(s["mae_hz"], 0.2 / 3) and np.isclose(s["bias_hz"], 0.0)
    assert np.isclose(s["max_abs_err_hz"], 0.1)


def test_fidelity_stage_stores_and_reports(tmp_path, capsys):
    db = tmp_path / "f.duckdb"
    main(["run", str(DATA / "fidelity.toml"), "--db", str(db), "-q"])
    out = capsys.readouterr().out
    assert "Simulator fidelity" in out and "dataset points" in out and "schedule hours" in out
    con = duckdb.connect(str(db), read_only=True)
    n, mae = con.execute("SELECT n_points, mae_hz FROM fidelity").fetchone()
    assert n == 40 and 0 <= mae < 0.01  # two step sizes of one model agree closely
    assert con.execute("SELECT count(*) FROM fidelity_points").fetchone()[0] == 40
    con.close()


def test_report_says_when_the_asymmetric_loss_is_not_the_more_secure():
    """Fig. 5's claim, checked between cases whose predictors differ in the loss alone."""
    from fscuc.report.data import ReportData
    from fscuc.report.tables import contradictions

    def model(key, loss, params="{}", margin="none", hidden=(8,)):
        return {"model_key": key, "predictor": "mlp", "loss": loss, "loss_params": params,
                "hidden": list(hidden), "margin_kind": margin}

    def case(item, key, hours, unchecked=0):
        return {"item": item, "model_key": key, "mean_ke_gws": 30.0,
                "validations": [{"violation_hours": hours, "unchecked_hours": unchecked,
                                 "n_hours": 24, "simulator": "swing"}]}

    models = [model("kb", "mae"), model("kc", "linlin", '{"c_plus": 5.0, "c_minus": 1.0}'),
              model("ke", "linlin", '{"c_plus": 5.0, "c_minus": 1.0}', margin="conformal"),
              model("kw", "linlin", '{"c_plus": 5.0, "c_minus": 1.0}', hidden=(32,))]

    def notes(c_hours, b_unchecked=0):
        cases = [case("a", None, 21), case("b", "kb", 15, b_unchecked), case("c", "kc", c_hours),
                 case("e", "ke", 20), case("w", "kw", 20)]
        cases[0]["mean_ke_gws"] = 27.0
        d = ReportData(study={}, run=None, dataset=None, models=models, cases=cases,
                       schedules={}, fidelity=[], failures=[], baseline_case="a")
        return contradictions(d)

    assert notes(15) == []  # no more hours than the symmetric case: as the paper has it
    (msg,) = notes(16)  # e and w differ in more than the loss: not compared
    assert "'c' (asymmetric loss, linlin C+/C-=5) has more simulated violation hours (16) " \
           "than 'b' (mae, 15)" in msg
    # b's unchecked hour may be a violation: 16 > 15 is no longer sure, so nothing is claimed
    assert [n for n in notes(16, b_unchecked=1) if "more simulated violation" in n] == []

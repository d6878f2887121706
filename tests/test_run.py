"""End to end through the CLI: run, cache reuse, partial recomputation, reproducibility,
reports from the store alone."""
from __future__ import annotations

import json
from pathlib import Path

import duckdb
import pytest

from fscuc.cli import main

TINY = Path(__file__).parent / "data" / "tiny.toml"
TABLES = ["studies", "runs", "study_items", "datasets", "samples", "models", "model_layers",
          "metrics", "solves", "schedules", "solve_hours", "validations", "validation_checks"]


def cli(argv, capsys) -> tuple[int, str, str]:
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = exc.code or 0
    out = capsys.readouterr()
    return code, out.out, out.err


def content(db: Path) -> dict[str, list]:
    """What the tiny study produced in a store, independent of run ids and timestamps."""
    con = duckdb.connect(str(db), read_only=True)
    try:
        keys = con.execute("SELECT stage, item, key FROM study_items JOIN studies USING "
                           "(study_hash) WHERE path = ? ORDER BY ALL", [str(TINY)]).fetchall()
        solves = [k for stage, _, k in keys if stage == "solve"]
        return {
            "samples": con.execute("SELECT * EXCLUDE (wall_s) FROM samples ORDER BY ALL"
                                   ).fetchall(),
            "layers": con.execute("SELECT * FROM model_layers ORDER BY ALL").fetchall(),
            "schedules": con.execute("SELECT * FROM schedules WHERE list_contains(?, solve_key)"
                                     " ORDER BY ALL", [solves]).fetchall(),
            "keys": keys,
        }
    finally:
        con.close()


@pytest.fixture(scope="module")
def tiny_store(tmp_path_factory) -> Path:
    db = tmp_path_factory.mktemp("run") / "tiny.duckdb"
    main(["run", str(TINY), "--db", str(db), "-q", "--no-report"])
    return db


def test_run_fills_the_store(tiny_store):
    con = duckdb.connect(str(tiny_store), read_only=True)
    for table in TABLES:
        assert con.execute(f"SELECT count(*) FROM {table}").fetchone()[0] > 0, table
    run = con.execute("SELECT status, plugin_versions['simulator:swing'], computed "
                      "FROM runs").fetchone()
    assert run[0] == "done" and run[1] and len(run[2]) >= 6
    # Every stored result names the study hash and seed it came from; a solve without a
    # model (and its validation) comes from no seed.
    for table in ("datasets", "models", "solves", "validations"):
        assert con.execute(f"SELECT count(*) FROM {table} WHERE study_hash IS NULL"
                           ).fetchone()[0] == 0, table
    for table in ("datasets", "models"):
        assert con.execute(f"SELECT count(*) FROM {table} WHERE seed IS NULL").fetchone()[0] \
            == 0, table
    assert con.execute("SELECT count(*) FROM solves WHERE (seed IS NULL) <> (model_key IS NULL)"
                       ).fetchone()[0] == 0
    assert con.execute("SELECT count(*) FROM validations v JOIN solves s USING (solve_key) "
                       "WHERE v.seed IS DISTINCT FROM s.seed").fetchone()[0] == 0
    con.close()


def test_rerun_recomputes_nothing(tiny_store, capsys):
    before = content(tiny_store)
    code, _, err = cli(["run", str(TINY), "--db", str(tiny_store), "--no-report"], capsys)
    assert code == 0
    assert "nothing to recompute" in err
    assert content(tiny_store) == before
    con = duckdb.connect(str(tiny_store), read_only=True)
    computed = con.execute("SELECT computed FROM runs ORDER BY started_at DESC LIMIT 1"
                           ).fetchone()[0]
    con.close()
    assert computed == []


def test_editing_uc_resolves_only(tiny_store, tmp_path, capsys):
    edited = tmp_path / "tiny.toml"
    edited.write_text(TINY.read_text().replace("time_limit_s = 20", "time_limit_s = 21"))
    code, _, err = cli(["run", str(edited), "--db", str(tiny_store), "--no-report", "-q"], capsys)
    assert code == 0, err
    con = duckdb.connect(str(tiny_store), read_only=True)
    computed, reused = con.execute("SELECT computed, reused FROM runs ORDER BY started_at DESC "
                                   "LIMIT 1").fetchone()
    con.close()
    assert not [c for c in computed if c.startswith(("dataset", "model"))]
    assert "dataset:dataset" in reused and {"model:mlp-mae", "model:floor"} <= set(reused)
    assert {c for c in computed if c.startswith("solve:")} == {"solve:a", "solve:b",
                                                                "solve:floor"}


def test_same_study_and_seed_reproduce(tiny_store, tmp_path, capsys):
    other = tmp_path / "again.duckdb"
    code, _, err = cli(["run", str(TINY), "--db", str(other), "-q", "--no-report"], capsys)
    assert code == 0, err
    a, b = content(tiny_store), content(other)
    assert a == b
    assert a["schedules"]


def test_report_from_store_alone(tiny_store, tmp_path, capsys):
    md = tmp_path / "r.md"
    png = tmp_path / "png"
    code, out, err = cli(["report", "tiny", "--db", str(tiny_store), "--markdown", str(md),
                          "--png", str(png)], capsys)
    assert code == 0, err
    assert "Predictors" in out and "UC cases" in out
    text = md.read_text()
    assert "| case |" in text and "hash" in text
    pngs = sorted(png.glob("*.png"))
    # commitment grid, trade-off, simulated nadir per hour (no closed loop: no convergence)
    assert len(pngs) == 3 and all(p.stat().st_size > 5000 for p in pngs)


def test_sql_is_read_only_and_formats(tiny_store, capsys):
    code, out, _ = cli(["sql", "SELECT count(*) AS n FROM samples", "--db", str(tiny_store),
                        "--json"], capsys)
    assert code == 0 and json.loads(out) == [{"n": 160}]
    code, out, _ = cli(["sql", "SELECT 1 AS a, 'x' AS b", "--db", str(tiny_store), "--csv"],
                       capsys)
    assert out.splitlines() == ["a,b", "1,x"]
    code, _, err = cli(["sql", "DROP TABLE samples", "--db", str(tiny_store)], capsys)
    assert code == 2 and "read-only" in err


def test_incomplete_study_reports_what_is_missing(tmp_path, capsys):
    db = tmp_path / "partial.duckdb"
    study = tmp_path / "partial.toml"
    # An impossible time limit leaves solves without schedules: validations are missing.
    study.write_text(TINY.read_text().replace("time_limit_s = 20", "time_limit_s = 0.001"))
    code, _, err = cli(["run", str(study), "--db", str(db), "-q", "--no-report"], capsys)
    assert code == 0, err
    code, out, err = cli(["report", "--db", str(db)], capsys)
    assert code == 0, err
    assert "missing: validation" in out


def test_export_writes_mps_and_lp(tiny_store, tmp_path, capsys):
    for suffix, head in ((".mps", "NAME"), (".lp", "\\Problem")):
        out = tmp_path / f"b{suffix}"
        code, _, err = cli(["export", str(TINY), "b", str(out), "--db", str(tiny_store)], capsys)
        assert code == 0, err
        assert out.read_text().startswith(head)
    code, _, err = cli(["export", str(TINY), "b", str(tmp_path / "b.txt"), "--db",
                        str(tiny_store)], capsys)
    assert code == 2 and ".mps or .lp" in err


def test_every_online_unit_case_runs_validates_and_reports(tmp_path, capsys):
    """An every-online-unit case: solved, every online unit's trip re-simulated per hour,
    and the report renders it (an offline unit's stored prediction is NULL)."""
    study = tmp_path / "eou.toml"
    study.write_text(TINY.read_text() + '\n[[cases]]\nname = "b-eou"\npredictor = "mlp-mae"\n'
                     'uc = { criterion = "every-online-unit" }\n')
    db = tmp_path / "eou.duckdb"
    code, _, err = cli(["run", str(study), "--db", str(db), "-q", "--no-report"], capsys)
    assert code == 0, err
    con = duckdb.connect(str(db), read_only=True)
    try:
        online, checks = con.execute(
            "SELECT (SELECT sum(commitment) FROM schedules JOIN solves USING (solve_key) "
            "        WHERE solves.case_name = 'b-eou'), "
            "       (SELECT count(*) FROM validation_checks JOIN validations v "
            "        USING (validation_key) JOIN solves USING (solve_key) "
            "        WHERE solves.case_name = 'b-eou')").fetchone()
    finally:
        con.close()
    assert checks == online > 0  # one simulated trip per online (unit, hour)
    code, out, err = cli(["report", "--db", str(db)], capsys)
    assert code == 0, err
    assert "b-eou" in out


def test_a_solve_shared_by_studies_of_two_seeds_records_no_seed(tmp_path, capsys):
    """A case without a model has no seed in its key: studies of any seed share its solve
    and validation, which record no seed (not the first study's); learned ones keep theirs."""
    db = tmp_path / "seeds.duckdb"
    for seed in (3, 4):
        study = tmp_path / f"seed{seed}.toml"
        study.write_text(TINY.read_text().replace('name = "tiny"', f'name = "seeds-{seed}"')
                         .replace("seed = 3", f"seed = {seed}").replace("hours = 6", "hours = 2"))
        code, _, err = cli(["run", str(study), "--db", str(db), "-q", "--no-report"], capsys)
        assert code == 0, err
    con = duckdb.connect(str(db), read_only=True)
    try:
        current = con.execute("SELECT study, item, seed FROM current_solves ORDER BY ALL"
                              ).fetchall()
        shared = con.execute("SELECT count(*), count(seed) FROM solves WHERE case_name = 'a'"
                             ).fetchone()
        checks = con.execute("SELECT DISTINCT v.seed FROM validations v JOIN solves s "
                             "USING (solve_key) WHERE s.case_name = 'a'").fetchall()
    finally:
        con.close()
    assert current == [(f"seeds-{seed}", item, None if item == "a" else seed)
                       for seed in (3, 4) for item in ("a", "b", "floor")]
    assert shared == (1, 0) and checks == [(None,)]

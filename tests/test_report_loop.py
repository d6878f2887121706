"""The report of a closed-loop case: one case row at its final round, a per-round table, how
the loop ended, the loop's figures; and collect() on a loop that converged."""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import duckdb
import pytest
from rich.cells import cell_len

from fscuc.cli import main
from fscuc.report import render_markdown, resolve_study
from fscuc.report.data import collect
from fscuc.report.tables import case_rows, loop_cases, loop_rows, loop_summary
from fscuc.store import Store, records

TINY = Path(__file__).parent / "data" / "tiny.toml"
CASE_B = '[[cases]]\nname = "b"\npredictor = "mlp-mae"\n'
SUMMARY = re.compile(r"converged: round \d+'s schedule has no violation by swing \(\d+ rounds?, "
                     r"[\d.]+ s in all\)|not converged after \d+ (of 2 )?rounds?(: |, but ).* "
                     r"[\d.]+ s in all\)?")


def run_cli(argv, capsys) -> str:
    try:
        main(argv)
    except SystemExit as exc:
        assert not exc.code, capsys.readouterr().err
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def loop_db(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("loop")
    text = TINY.read_text()
    assert CASE_B in text
    study = tmp / "tiny.toml"
    study.write_text(text.replace(CASE_B, CASE_B + "closed_loop = { rounds = 2 }\n"))
    db = tmp / "tiny.duckdb"
    main(["run", str(study), "--db", str(db), "-q", "--no-report", "--time-limit", "5"])
    return db


def words(text: str) -> str:
    return " ".join(text.split())


def data(db: Path):
    return collect(str(db), resolve_study(str(db), None))


def stored(db: Path, sql: str) -> list[tuple]:
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


def test_one_case_row_per_study_case_at_its_final_round(loop_db):
    d = data(loop_db)
    rows = case_rows(d)
    assert [r[0] for r in rows] == ["a", "b", "floor"]  # no 'b#1' row
    solved = [int(item.partition("#")[2] or 0) for (item,) in stored(
        loop_db, "SELECT item FROM study_items WHERE stage = 'solve' AND key IS NOT NULL "
                 "AND (item = 'b' OR item LIKE 'b#%')")]
    b = next(c for c in d.cases if c["item"] == "b")
    assert b["round"] == max(solved) and b["rounds_planned"] == 2
    assert {r[0]: r[1] for r in rows} == {"a": "-", "b": f"{b['round']}/2", "floor": "-"}
    assert b["predictor_name"] == "mlp-mae"
    assert "#" not in "".join(m["item"] for m in d.models)  # rounds' models are no predictors
    trained = stored(loop_db, "SELECT item FROM study_items WHERE stage = 'model' AND item "
                              "LIKE 'b#%' AND key IS NOT NULL ORDER BY item")
    assert sorted(m["item"] for m in d.round_models) == [i for (i,) in trained]


def test_per_round_table_and_how_the_loop_ended(loop_db, capsys):
    d = data(loop_db)
    assert [c["item"] for c in loop_cases(d)] == ["b"]
    b = loop_cases(d)[0]
    points = dict(stored(loop_db, "SELECT round, n_points FROM loop_rounds"))
    rows = loop_rows(d, b)
    assert [r[0] for r in rows] == [str(r) for r in range(b["round"] + 1)]
    assert [r[1] for r in rows] == ["-"] + [str(points[r]) for r in range(1, b["round"] + 1)]
    line = loop_summary(b)
    assert SUMMARY.fullmatch(line), line
    assert line.startswith("converged") == b["loop_converged"]
    out = run_cli(["report", "--db", str(loop_db)], capsys)
    assert words(line) in words(out)
    md = render_markdown(str(loop_db), resolve_study(str(loop_db), None))
    assert "## Closed loop 'b' by round" in md and f"\n{line}\n" in md
    assert "| b#1 |" not in md


def test_pngs_exist(loop_db, tmp_path, capsys):
    run_cli(["report", "--db", str(loop_db), "--png", str(tmp_path)], capsys)
    for name in ("commitment", "tradeoff", "nadir", "convergence"):
        png = tmp_path / f"tiny-{name}.png"
        assert png.exists() and png.stat().st_size > 5000, name


def test_grid_marks_the_violating_hours(loop_db):
    d = data(loop_db)
    a = next(c for c in d.cases if c["item"] == "a")
    md = render_markdown(str(loop_db), resolve_study(str(loop_db), None))
    grid = md.split("### a\n", 1)[1].split("```")[1]
    assert grid.count("✗") == a["validations"][0]["violation_hours"] > 0


def test_readable_at_80_columns(loop_db, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    out = run_cli(["report", "--db", str(loop_db)], capsys)
    assert "…" not in out
    assert max(cell_len(line) for line in out.splitlines()) <= 80
    b = loop_cases(data(loop_db))[0]
    table = out[out.index("Closed loop 'b' by round"):]
    first = [line.split("│")[1].strip() for line in table.splitlines() if line.startswith("│")]
    assert first[:len(b["rounds"])] == [str(r["round"]) for r in b["rounds"]]
    assert words(loop_summary(b)) in words(out)


def test_collect_a_loop_that_converged(loop_db, tmp_path):
    """Round 1's check found round 0's schedule secure: rounds 1 and 2 are unneeded, the case
    is round 0 with its check row, and nothing is missing of the loop."""
    db = tmp_path / "converged.duckdb"
    shutil.copy(loop_db, db)
    study_hash = resolve_study(str(db), None)
    with Store(db).transaction() as con:
        key = con.execute("SELECT key FROM study_items WHERE stage = 'loop' AND item = 'b#1'"
                          ).fetchone()[0]
        con.execute("UPDATE loop_rounds SET converged = true, violation_hours = 0, "
                    "unchecked_hours = 0, n_points = 0, n_hours_of_interest = 0, "
                    "prev_mae_hz = NULL, prev_bias_hz = NULL WHERE loop_key = ?", [key])
        con.execute("DELETE FROM loop_points WHERE loop_key = ?", [key])
        records.mark_unneeded(con, study_hash, [
            ("model", "b#1"), ("solve", "b#1"), ("validation", "b#1@swing"), ("loop", "b#2"),
            ("model", "b#2"), ("solve", "b#2"), ("validation", "b#2@swing")], "test",
            "round 0 had no violation (swing)")
    d = collect(str(db), study_hash)
    b = next(c for c in d.cases if c["item"] == "b")
    assert (b["round"], b["rounds_planned"], b["loop_converged"]) == (0, 2, True)
    assert b["loop_check"]["round"] == 1 and [r["round"] for r in b["rounds"]] == [0]
    assert b["rounds"][0]["loop"] is None
    assert "b" in d.schedules and d.round_models == []
    assert not [m for m in d.missing if "b#" in m]
    assert [r[1] for r in case_rows(d) if r[0] == "b"] == ["0/2"]
    assert loop_summary(b).startswith("converged: round 0's schedule has no violation by "
                                      "swing (0 rounds, ")
    # a check that aimed above the limit says so (its params hold target_margin_hz)
    with Store(db).transaction() as con:
        con.execute("UPDATE loop_rounds SET params = '{\"target_margin_hz\": 0.02}' "
                    "WHERE loop_key = ?", [key])
    b = next(c for c in collect(str(db), study_hash).cases if c["item"] == "b")
    assert loop_summary(b).startswith("converged: round 0's schedule has no trip below the "
                                      "limit + 0.02 Hz by swing (0 rounds, ")

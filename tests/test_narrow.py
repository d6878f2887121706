"""Readable at 80 columns (issue 18, point 7): at any width from 60 on, no number or name of the
report or of ``fscuc plugins`` is cut or ellipsised; --wide shows every column."""
from __future__ import annotations

import io
import re
from pathlib import Path

import pytest
from rich.cells import cell_len
from rich.console import Console

from fscuc.cli import main
from fscuc.cli.plugins import print_plugins
from fscuc.report import resolve_study
from fscuc.report.data import collect
from fscuc.report.layout import Spec, print_table
from fscuc.report.tables import (CASE_COLUMNS, FIDELITY_COLUMNS, PREDICTOR_COLUMNS,
                                 SECURITY_COLUMNS, case_rows, predictor_rows, tradeoff_rows)

TINY = Path(__file__).parent / "data" / "tiny.toml"


@pytest.fixture(scope="module")
def tiny_db(tmp_path_factory) -> Path:
    db = tmp_path_factory.mktemp("narrow") / "tiny.duckdb"
    main(["run", str(TINY), "--db", str(db), "-q", "--no-report"])
    return db


def cli(argv, capsys, monkeypatch, columns: int | None) -> str:
    if columns is None:
        monkeypatch.delenv("COLUMNS", raising=False)
    else:
        monkeypatch.setenv("COLUMNS", str(columns))
    try:
        main(argv)
    except SystemExit as exc:
        assert not exc.code, capsys.readouterr().err
    return capsys.readouterr().out


def cells(text: str) -> set[str]:
    """Every table cell and every stacked ``label: value`` value of a rendered text."""
    out = set()
    for line in text.splitlines():
        out.update(c.strip() for c in line.split("│"))
        label, sep, value = line.partition(": ")
        if sep:
            out.add(value.strip())
    return out


def expected(db: Path) -> list[str]:
    """The names and costs a reader must find whole: as the tables' own rows format them."""
    d = collect(str(db), resolve_study(str(db), None))
    cost = CASE_COLUMNS.index("UC cost $")
    rows = case_rows(d)
    assert rows and predictor_rows(d)
    return ([r[0] for r in rows] + [r[0] for r in predictor_rows(d)] + [r[cost] for r in rows]
            + [r[1] for r in tradeoff_rows(d)[1]])


def assert_readable(text: str, width: int, wanted: list[str]) -> None:
    assert "…" not in text
    assert max(cell_len(line) for line in text.splitlines()) <= width
    found = cells(text)
    assert [w for w in wanted if w not in found] == []


@pytest.mark.parametrize("width", [80, 60])
def test_report_cuts_no_name_or_cost(tiny_db, capsys, monkeypatch, width):
    out = cli(["report", "--db", str(tiny_db)], capsys, monkeypatch, width)
    assert_readable(out, width, expected(tiny_db))
    assert "UC cases: cost and computation" in out
    assert "--wide shows every column" in out  # the hidden columns are named, not lost


def test_report_wide_shows_every_column_whole(tiny_db, capsys, monkeypatch):
    out = cli(["report", "--db", str(tiny_db), "--wide"], capsys, monkeypatch, 80)
    assert_readable(out, 80, expected(tiny_db))
    # At 80 columns every column of the big tables is there, one `column: value` line per row.
    for header in PREDICTOR_COLUMNS + CASE_COLUMNS + SECURITY_COLUMNS:
        assert f"{header}:" in out
    assert "not shown" not in out


def test_report_wide_into_a_pipe_is_one_table_per_table(tiny_db, capsys, monkeypatch):
    out = cli(["report", "--db", str(tiny_db), "--wide"], capsys, monkeypatch, None)
    header_rows = [line for line in out.splitlines() if line.startswith("┃")]
    for columns in (PREDICTOR_COLUMNS, CASE_COLUMNS, SECURITY_COLUMNS):
        assert any(all(f" {h} " in line for h in columns) for line in header_rows), columns
    assert "…" not in out


@pytest.mark.parametrize("width", [80, 60])
def test_commitment_grid_hours_are_zero_based_and_fit(tiny_db, capsys, monkeypatch, width):
    out = cli(["report", "--db", str(tiny_db)], capsys, monkeypatch, width)
    grid = out[out.index("Commitment"):]
    labels = {line.split("│")[1].split()[0] for line in grid.splitlines()
              if line.startswith("│") and line.split("│")[1].strip()}
    assert {"hour", "0", "5"} <= labels and "6" not in labels  # tiny.toml: 6 hours
    assert "0-based" in grid
    assert max(cell_len(line) for line in grid.splitlines()) <= width


def test_plugins_cut_no_name_or_version(capsys, monkeypatch):
    from fscuc.cli.common import registry

    rows = registry().rows()
    for width in (80, 60):
        out = cli(["plugins"], capsys, monkeypatch, width)
        wanted = [r[k] for r in rows for k in ("name", "version", "plugin")]
        assert_readable(out, width, wanted)


def render(width: int, fn, *args, **kwargs) -> str:
    con = Console(width=width, file=io.StringIO(), record=True)
    fn(con, *args, **kwargs)
    return con.export_text()


def test_plugin_error_folds_and_long_names_stack():
    error = ("failed: ImportError: cannot import name 'simulate_day' from 'sfr.core' "
             "(/home/someone/src/sfr/src/sfr/core/__init__.py), line 12 in fscuc_register")
    ok = {"kind": "loss", "name": "huber", "version": "1.2.0", "plugin": "sfr",
          "origin": "third-party", "dist": "sfr 1.2.0", "status": "ok"}
    failed = dict(ok, kind="-", name="-", status=error)
    out = render(80, print_plugins, [ok, failed])
    assert "…" not in out
    status = [line.split("│")[-2].strip() for line in out.splitlines()
              if line.startswith("│")]
    assert "".join(status).replace(" ", "") == ("ok" + error).replace(" ", "")
    long = dict(ok, name="a-component-name-of-forty-characters-long")
    out = render(60, print_plugins, [long])
    assert re.search(rf"name: +{long['name']}", out) and "…" not in out


def test_a_column_unknown_to_the_spec_is_shown_and_rows_stack_when_nothing_fits():
    spec = Spec(essential=("case",), optional=("cost",))
    cols, rows = ["case", "cost", "unchecked"], [["b-symmetric", "1,406,802", "3"]]
    out = render(80, print_table, "t", cols, rows, spec)
    assert {"b-symmetric", "1,406,802", "3"} <= cells(out) and "┃ unchecked" in out
    name = "a-case-whose-name-is-much-longer-than-sixty-columns-of-terminal"
    out = render(60, print_table, "t", cols, [[name, "1,406,802", "3"]], spec)
    assert "case:" in out and "unchecked: 3" in out and "…" not in out
    assert name in out.replace("\n", "").replace(" ", "")  # folded, every character kept


def test_every_spec_names_columns_of_its_table(tiny_db):
    # Columns added to tables.py are shown anyway; a renamed one would silently leave the
    # compact choice, so a name here that no table has is an error.
    from fscuc.report import (CASE_SPEC, FIDELITY_SPEC, PREDICTOR_SPEC, SECURITY_SPEC,
                              TRADEOFF_SPEC)

    tradeoff = tradeoff_rows(collect(str(tiny_db), resolve_study(str(tiny_db), None)))[0]
    for spec, columns in ((PREDICTOR_SPEC, PREDICTOR_COLUMNS), (CASE_SPEC, CASE_COLUMNS),
                          (SECURITY_SPEC, SECURITY_COLUMNS), (FIDELITY_SPEC, FIDELITY_COLUMNS),
                          (TRADEOFF_SPEC, tradeoff)):
        assert set(spec.essential + spec.optional) - set(columns) == set()

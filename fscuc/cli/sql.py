"""``fscuc sql QUERY``: query the store read-only (rich table, --csv or --json)."""
from __future__ import annotations

import csv
import json
import sys

import click

from fscuc.cli.common import db_option
from fscuc.errors import FscucError


@click.command("sql")
@click.argument("query")
@db_option
@click.option("--csv", "as_csv", is_flag=True, help="Write CSV to stdout.")
@click.option("--json", "as_json", is_flag=True, help="Write a JSON array of objects.")
def command(query: str, db_path: str, as_csv: bool, as_json: bool) -> None:
    """Run QUERY against the store, opened read-only (it cannot be modified)."""
    import duckdb

    from fscuc.store import Store

    with Store(db_path).reader() as con:
        try:
            cur = con.execute(query)
        except duckdb.Error as exc:
            raise FscucError(f"sql: {str(exc).splitlines()[0]}") from None
        if cur.description is None:
            return
        cols = [d[0] for d in cur.description]
        rows = cur.fetchall()
    if as_json:
        click.echo(json.dumps([dict(zip(cols, r)) for r in rows], default=str, indent=1))
    elif as_csv:
        w = csv.writer(sys.stdout)
        w.writerow(cols)
        w.writerows(rows)
    else:
        from rich.console import Console
        from rich.table import Table

        table = Table(*cols, show_lines=False)
        for r in rows:
            table.add_row(*["" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v))
                            for v in r])
        Console().print(table)
        click.echo(f"{len(rows)} row(s)", err=True)

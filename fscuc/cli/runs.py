"""``fscuc runs``: what the store holds — studies, runs and item counts."""
from __future__ import annotations

import json

import click

from fscuc.cli.common import db_option


@click.command("runs")
@db_option
@click.option("--json", "as_json", is_flag=True, help="JSON for scripts.")
def command(db_path: str, as_json: bool) -> None:
    """List the runs in the store, newest first."""
    from fscuc.store import Store

    with Store(db_path).reader() as con:
        cur = con.execute(
            "SELECT r.run_id, s.name AS study, r.study_hash, r.started_at, r.status, "
            "len(r.computed) AS computed, len(r.reused) AS reused, len(r.failed) AS failed, "
            "r.fscuc_version FROM runs r LEFT JOIN studies s USING (study_hash) "
            "ORDER BY r.started_at DESC")
        cols = [d[0] for d in cur.description]
        rows = cur.fetchall()
        counts = {t: con.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
                  for t in ("datasets", "samples", "models", "solves", "validations",
                            "failures")}
    if as_json:
        click.echo(json.dumps({"runs": [dict(zip(cols, r)) for r in rows], "counts": counts},
                              default=str, indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(*cols, title=f"runs in {db_path}")
    for r in rows:
        table.add_row(*["" if v is None else str(v) for v in r])
    console = Console()
    console.print(table)
    console.print("  ".join(f"{k}: {v}" for k, v in counts.items()))

"""``fscuc plugins``: every component with kind, name, version and origin."""
from __future__ import annotations

import json

import click

from fscuc.cli.common import registry


@click.command("plugins")
@click.option("--json", "as_json", is_flag=True, help="JSON for scripts.")
def command(as_json: bool) -> None:
    """List plugins and their components; failed plugins show their error."""
    rows = registry().rows()
    if as_json:
        click.echo(json.dumps(rows, indent=1))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table("kind", "name", "version", "plugin", "origin", "distribution", "status")
    for r in rows:
        status = r["status"] if r["status"] == "ok" else f"[red]{r['status']}[/]"
        table.add_row(r["kind"], r["name"], r["version"], r["plugin"], r["origin"], r["dist"],
                      status)
    Console().print(table)

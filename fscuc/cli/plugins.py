"""``fscuc plugins``: every component with kind, name, version and origin."""
from __future__ import annotations

import json
from typing import Any

import click

from fscuc.cli.common import registry

COLUMNS = ["kind", "name", "version", "plugin", "origin", "distribution", "status"]


def print_plugins(console, rows: list[dict[str, Any]], *, wide: bool = False) -> None:
    """The registry's rows as a table that never cuts a name or version; a failed plugin's
    error folds onto as many lines as it needs."""
    from rich.text import Text

    from fscuc.report.layout import Spec, print_table

    spec = Spec(essential=("kind", "name", "version", "plugin", "status"),
                optional=("origin", "distribution"), fold=("status",))
    cells = [[r["kind"], r["name"], r["version"], r["plugin"], r["origin"], r["dist"],
              Text(r["status"], style="" if r["status"] == "ok" else "red")] for r in rows]
    print_table(console, "", COLUMNS, cells, spec, wide=wide, hint="--wide shows them")


@click.command("plugins")
@click.option("--json", "as_json", is_flag=True, help="JSON for scripts.")
@click.option("--wide", is_flag=True, help="Every column; rows that do not fit the terminal are printed as "
                                          "blocks.")
def command(as_json: bool, wide: bool) -> None:
    """List plugins and their components; failed plugins show their error."""
    from fscuc.cli.run import run_options

    reg = registry()
    run_options(reg)  # a plugin whose fscuc run option clashes is failed, as fscuc run sees it
    rows = reg.rows()
    if as_json:
        click.echo(json.dumps(rows, indent=1))
        return
    from fscuc.report.layout import make_console

    print_plugins(make_console(wide), rows, wide=wide)

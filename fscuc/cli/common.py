"""Options and helpers shared by commands."""
from __future__ import annotations

import click

from fscuc.store import DEFAULT_DB

db_option = click.option("--db", "db_path", default=DEFAULT_DB, show_default=True,
                         type=click.Path(dir_okay=False),
                         help="The DuckDB store file.")


def registry():
    from fscuc.plugins import load_registry

    return load_registry()

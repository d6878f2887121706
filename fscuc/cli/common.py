"""Options and helpers shared by commands."""
from __future__ import annotations

import click

from fscuc.store import DEFAULT_DB

db_option = click.option("--db", "db_path", default=DEFAULT_DB, show_default=True,
                         type=click.Path(dir_okay=False),
                         help="The DuckDB store file.")

_REGISTRY = "fscuc.registry"


def registry():
    """The component registry, loaded once per command line: ``fscuc run`` needs it for its
    options before it parses them and again for the study.  ``ctx.meta`` is shared by the
    whole invocation and gone after it (tests run several in one process)."""
    from fscuc.plugins import load_registry

    ctx = click.get_current_context(silent=True)
    if ctx is None:
        return load_registry()
    if _REGISTRY not in ctx.meta:
        ctx.meta[_REGISTRY] = load_registry()
    return ctx.meta[_REGISTRY]

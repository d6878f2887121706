"""``fscuc report [STUDY.toml]``: tables and figures from the store alone."""
from __future__ import annotations

import click

from fscuc.cli.common import db_option
from fscuc.errors import FscucError


@click.command("report")
@click.argument("study", required=False, metavar="[STUDY.toml|STUDY_HASH|NAME]")
@db_option
@click.option("--markdown", "markdown_path", type=click.Path(dir_okay=False),
              help="Also write the report as Markdown to this file ('-' for stdout).")
@click.option("--wide", is_flag=True,
              help="Every column of every table (a narrow terminal shows the most important "
                   "ones; rows that still do not fit are printed as blocks).")
@click.option("--png", "png_dir", type=click.Path(file_okay=False),
              help="Also write figures as PNG into this directory.")
def command(study, db_path, markdown_path, wide, png_dir):
    """Report a stored study (default: the most recent run) without re-running anything."""
    from fscuc.report import render_markdown, render_pngs, render_terminal, resolve_study

    study_hash = resolve_study(db_path, study)
    if study_hash is None:
        raise FscucError(f"{db_path}: no study {study!r} in the store; see `fscuc runs`")
    render_terminal(db_path, study_hash, wide=wide)
    if markdown_path:
        text = render_markdown(db_path, study_hash)
        if markdown_path == "-":
            click.echo(text)
        else:
            with open(markdown_path, "w") as fh:
                fh.write(text)
            click.echo(f"wrote {markdown_path}", err=True)
    if png_dir:
        for p in render_pngs(db_path, study_hash, png_dir):
            click.echo(f"wrote {p}", err=True)

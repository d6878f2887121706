"""``fscuc case import FILE... -o CASE.toml``: a case file from PSS/E, MATPOWER or ANDES files."""
from __future__ import annotations

import click


@click.group("case", short_help="Import a PSS/E, MATPOWER or ANDES grid as a case file.")
def command() -> None:
    """Case files: `fscuc case import` writes one, for a study's `[system] case_file`, from
    PSS/E, MATPOWER or ANDES grid files."""


@command.command("import",
                 short_help="Write a case file from .raw [+ .dyr], .m or .xlsx files.")
@click.argument("files", metavar="FILE...", nargs=-1, required=True)
@click.option("-o", "--output", "out", metavar="CASE.toml", required=True,
              type=click.Path(dir_okay=False), help="The case file to write.")
@click.option("--force", is_flag=True, help="Overwrite CASE.toml if it exists.")
@click.option("--name", default=None, help="The case's name (default: the grid file's stem).")
def import_command(files: tuple[str, ...], out: str, force: bool, name: str | None) -> None:
    """Read a grid (.raw [+ .dyr], .m or .xlsx, through ANDES' parsers) and write CASE.toml:
    every value commented with its source, what the files lack filled from documented
    defaults and listed under '# Assumptions'."""
    from fscuc.system.imports.importer import import_case

    system, done = import_case(list(files), out, force=force, name=name)
    assumed = sum(len(v) for k, v in done.assumptions.items() if k[0] != "rating_mw")
    click.echo(f"wrote {out}: {len(system.network.bus)} buses, "
               f"{len(system.network.branch_from)} branches, {system.units.count} units, "
               f"{len(system.wind.name)} wind farms; {assumed} assumed values and "
               f"{len(done.grid.changes)} changes listed in its header")

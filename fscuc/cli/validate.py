"""``fscuc validate STUDY.toml``: check a study against the plugins without running it."""
from __future__ import annotations

import click

from fscuc.cli.common import registry


@click.command("validate")
@click.argument("study_path", metavar="STUDY.toml", type=click.Path(dir_okay=False))
def command(study_path: str) -> None:
    """Check STUDY.toml without running anything."""
    from fscuc.study import load_study

    study = load_study(study_path, registry())
    click.echo(f"{study_path}: ok — study {study.name!r} ({study.hash}), "
               f"{study.samples} samples with {study.simulator.name}, "
               f"{len(study.predictors)} predictors, {len(study.cases)} cases")

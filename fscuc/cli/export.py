"""``fscuc export STUDY.toml CASE OUT``: write one case's UC MILP as MPS or LP."""
from __future__ import annotations

import click

from fscuc.cli.common import db_option, registry
from fscuc.errors import FscucError, closest


@click.command("export")
@click.argument("study_path", metavar="STUDY.toml", type=click.Path(dir_okay=False))
@click.argument("case_name", metavar="CASE")
@click.argument("out", type=click.Path(dir_okay=False))
@db_option
def command(study_path: str, case_name: str, out: str, db_path: str) -> None:
    """Write CASE's MILP to OUT (.mps or .lp), using the model trained by `fscuc run`."""
    from fscuc.milp.solve import export_model
    from fscuc.runner import dataset_key, model_key
    from fscuc.store import Store
    from fscuc.store.records import read_model
    from fscuc.study import load_study
    from fscuc.system.day import make_day

    if not out.endswith((".mps", ".lp")):
        raise FscucError(f"{out}: OUT must end in .mps or .lp")
    reg = registry()
    study = load_study(study_path, reg)
    case = next((c for c in study.cases if c.name == case_name), None)
    if case is None:
        raise FscucError(f"{study_path}: no case {case_name!r}; "
                         f"{closest(case_name, [c.name for c in study.cases])}")
    model = None
    if case.predictor:
        key = model_key(study, reg, dataset_key(study, reg), study.predictor(case.predictor))
        with Store(db_path).reader() as con:
            try:
                model = read_model(con, key)
            except KeyError:
                raise FscucError(f"{db_path}: predictor {case.predictor!r} is not trained yet; "
                                 f"run `fscuc run {study_path}` first") from None
    export_model(study.system, make_day(study.system, study.day), model, case.uc,
                 reg.get("backend", case.backend.name), out)
    click.echo(f"wrote {out}")

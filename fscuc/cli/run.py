"""``fscuc run STUDY.toml``: run every stage that is not already in the store."""
from __future__ import annotations

import shlex
import sys

import click
from click.core import ParameterSource

from fscuc.cli.common import db_option, registry
from fscuc.errors import FscucError

_OPTIONS = "fscuc.run_options"
_REGISTRY_ERROR = "fscuc.registry_error"


class RunCommand(click.Command):
    """``fscuc run`` with the options plugins add (hook ``fscuc_add_run_options``), after
    ``--executor``.  They come from the registry, so ``fscuc run --help`` lists them; a plugin
    that failed adds none, and its options are then unknown with a hint naming it."""

    def get_params(self, ctx: click.Context) -> list[click.Parameter]:
        own = super().get_params(ctx)
        at = [p.name for p in own].index("executor") + 1
        return own[:at] + _plugin_options(ctx) + own[at:]

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        try:
            return super().parse_args(ctx, args)
        except click.NoSuchOption as exc:
            error = ctx.meta.get(_REGISTRY_ERROR)
            if error is not None:  # why the plugins' options are missing, not "no such option"
                raise error from None
            hint = registry().hint()  # " (failed plugins: dask; see `fscuc plugins`)"
            if hint:  # after click's "Did you mean ...?", which is folded into the message
                text = exc.format_message()
                exc.message, exc.possibilities = text.removesuffix(".") + hint, None
            raise


def _plugin_options(ctx: click.Context) -> list[click.Option]:
    """The plugins' run options, made once per invocation (click asks for its parameters
    several times).  A registry that cannot load (duplicate component names) adds none here:
    the command reports that error itself."""
    if _OPTIONS not in ctx.meta:
        try:
            reg = registry()
        except FscucError as exc:
            ctx.meta[_REGISTRY_ERROR] = exc
            ctx.meta[_OPTIONS] = []
        else:
            ctx.meta[_OPTIONS] = run_options(reg)
    return ctx.meta[_OPTIONS]


def run_options(reg) -> list[click.Option]:
    """``click.Option``s of the registry's run options; a plugin whose option takes a flag or
    name of ``fscuc run``'s own is recorded as failed (``fscuc plugins`` calls this too, to
    list it so) and adds none."""
    own = {name for p in command.params for name in (p.name, *p.opts, *p.secondary_opts)}
    own |= {"help", "--help", "-h"}
    for opt in list(reg.run_options):  # reg.fail drops a plugin's options
        clash = sorted({opt.name, *opt.flags} & own)
        if clash and opt.plugin.ok:
            reg.fail(opt.plugin, f"fscuc_add_run_options: option {clash[0]!r} is one of "
                                 f"fscuc run's own")
    return [opt.click_option() for opt in reg.run_options]


def given(ctx: click.Context, values: dict) -> dict:
    """The plugin options the user gave (command line or environment), by parameter name."""
    return {k: v for k, v in values.items()
            if ctx.get_parameter_source(k) not in (None, ParameterSource.DEFAULT)}


@click.command("run", cls=RunCommand)
@click.argument("study_path", metavar="STUDY.toml", type=click.Path(dir_okay=False))
@db_option
@click.option("--jobs", "-j", default=None, type=click.IntRange(1, 4096),
              help="Parallel units of work (default 1 with the local executor, else the "
                   "number of workers).")
@click.option("--executor", default="local", show_default=True,
              help="Executor plugin that runs units of work.")
@click.option("--time-limit", "time_limit_s", type=click.FloatRange(min=0, min_open=True),
              default=None, help="Override every case's UC time limit (seconds).")
@click.option("--recompute", "recompute", multiple=True, metavar="STAGE[:ITEM]",
              help="Recompute a stage (dataset, train, solve, validate), or one item of it "
                   "(a predictor, case or CASE@SIMULATOR), and what depends on it, even if "
                   "stored: its rows are replaced.  Repeatable.  For plugin development.")
@click.option("--no-report", is_flag=True, help="Do not print the report at the end.")
@click.option("--wide", is_flag=True, help="The report with every column of every table.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
@click.option("--debug", is_flag=True, help="Print tracebacks of failing components.")
def command(study_path, db_path, jobs, executor, time_limit_s, recompute, no_report, wide,
            quiet, debug, **plugin_options):
    """Run STUDY.toml: dataset → train → solve → validate, reusing stored results.

    Exit status 0 when every item was computed or reused, 1 when any failed (the rest still
    runs; the last line names them), 2 for bad input, 130 when interrupted."""
    from fscuc.errors import ParamError
    from fscuc.runner import RunOptions, plan, recompute_slots, run_study
    from fscuc.study import load_study
    from fscuc.ui import UI

    reg = registry()
    study = load_study(study_path, reg, time_limit_s=time_limit_s)

    raw = given(click.get_current_context(), plugin_options)  # e.g. dask's --address
    try:  # unknown executor or bad options: one line before anything runs
        executor_params = reg.get("executor", executor).check_params(raw)
    except ParamError as exc:
        raise click.BadParameter(str(exc), param_hint="--executor") from None
    except FscucError:
        raise
    except Exception as exc:  # a bug in the executor plugin's check_params
        from fscuc import blame
        from fscuc.errors import PluginError

        raise PluginError(blame.describe(exc, reg.entry("executor", executor),
                                         during="check_params"), original=exc) from exc
    try:  # before the store is opened: a bad name leaves it untouched
        recompute_slots(plan(study, reg), recompute)
    except FscucError as exc:
        raise click.BadParameter(str(exc), param_hint="--recompute") from None
    if jobs is None:
        jobs = 1 if executor == "local" else (executor_params.get("n_workers") or 2)
    ui = UI(quiet=quiet, debug=debug)
    summary = run_study(study, reg, db_path, ui=ui, argv=shlex.join(sys.argv),
                        options=RunOptions(jobs=jobs, executor=executor,
                                           executor_params=executor_params,
                                           recompute=tuple(recompute)))
    if summary.computed:
        ui.info(f"computed {len(summary.computed)} item(s), reused {len(summary.reused)} "
                f"from {db_path} in {summary.wall_s:.1f} s")
    else:
        ui.info(f"nothing to recompute: all {len(summary.reused)} item(s) reused from {db_path} "
                f"({summary.wall_s:.1f} s)")
    if not no_report:
        from fscuc.report import render_terminal

        render_terminal(db_path, study.hash, wide=wide)
    if summary.failed:
        sys.stdout.flush()  # the report first: this stays the last line
        click.echo(f"fscuc: {failed_line(summary.failed)}; exit status 1", err=True)
        # SystemExit, not click's Exit: main() runs click with standalone_mode=False, where
        # an Exit's status is returned and lost.
        sys.exit(1)


def failed_line(failed: list[str]) -> str:
    """``2 item(s) failed: validate 'c@sfr', solve 'b'`` from the runner's ``stage:item``."""
    names = [f"{stage} {item!r}" for stage, _, item in (f.partition(":") for f in failed)]
    return f"{len(failed)} item(s) failed: {', '.join(names)}"

"""The ``fscuc`` command line: one click command per module."""
from __future__ import annotations

import os
import signal
import sys

import click

import fscuc
from fscuc import blame, interrupt
from fscuc.errors import FscucError, PluginError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(fscuc.__version__, prog_name="fscuc")
@click.option("--debug", is_flag=True, expose_value=False,
              help="After a plugin or internal error, print its traceback (or set FSCUC_DEBUG=1).")
def cli() -> None:
    """Frequency-security-constrained unit commitment with neural-network constraints.

    Declare a study in TOML, `fscuc run` it, then query the DuckDB store with `fscuc sql`
    or `fscuc report`.
    """


def _register_commands() -> None:
    from fscuc.cli import (case, export, plugins, report, run, runs, securable, security_cost,
                           sql, validate)

    for mod in (run, validate, report, sql, plugins, runs, export, case, securable,
                security_cost):
        cli.add_command(mod.command)


_register_commands()


def _interrupted(message: str) -> None:
    # A solver's own SIGINT handler can pass the signal on a second time; one arriving while
    # SystemExit unwinds would end the process by the signal (status -2, not 130).
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    click.echo(message, err=True)
    sys.exit(130)


def entry() -> None:
    """The console script and ``python -m fscuc``: :func:`main`, then SIGINT/SIGTERM are
    ignored on the way out.  Everything is stored by then; a signal arriving during the
    interpreter's teardown would otherwise end a finished run with status -2."""
    try:
        main()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)


def _debug_requested(argv: list[str] | None) -> bool:
    """``--debug`` anywhere before ``--``: the group's option or ``run --debug`` (whose own
    flag also makes the runner print tracebacks of failing components)."""
    args = sys.argv[1:] if argv is None else argv
    return "--debug" in args[:args.index("--")] if "--" in args else "--debug" in args


def main(argv: list[str] | None = None) -> None:
    """Entry point: every user error is one line on stderr and exit status 2."""
    interrupt.install()
    blame.set_debug(_debug_requested(argv))
    try:
        _main(argv)
    finally:  # main() is also called in-process (tests): leave no debug state behind
        blame.set_debug(False)


def _main(argv: list[str] | None) -> None:
    try:
        cli.main(args=argv, prog_name="fscuc", standalone_mode=False)
    except FscucError as exc:
        click.echo(f"fscuc: error: {exc}", err=True)
        if isinstance(exc, PluginError) and exc.original is not None and blame.debug_enabled():
            click.echo(blame.traceback_text(exc.original), err=True, nl=False)
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:  # bad flags and arguments
        ctx = getattr(exc, "ctx", None)
        cmd = ctx.command_path if ctx is not None else "fscuc"
        click.echo(f"{cmd}: error: {exc.format_message()}", err=True)
        sys.exit(2)
    except click.exceptions.Abort:
        _interrupted("fscuc: interrupted")
    except KeyboardInterrupt:
        _interrupted("fscuc: interrupted; stored results are complete, rerun to resume")
    except BrokenPipeError:
        os._exit(0)
    except Exception as exc:  # a bug, not bad input: one line, the traceback only if asked
        if blame.debug_enabled():
            click.echo(f"fscuc: internal error: {blame.exc_text(exc)}", err=True)
            click.echo(blame.traceback_text(exc), err=True, nl=False)
        else:
            click.echo(f"fscuc: internal error: {blame.exc_text(exc)} (run with --debug or "
                       f"set FSCUC_DEBUG=1 for the traceback)", err=True)
        sys.exit(1)

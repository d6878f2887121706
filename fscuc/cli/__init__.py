"""The ``fscuc`` command line: one click command per module."""
from __future__ import annotations

import os
import signal
import sys

import click

import fscuc
from fscuc.errors import FscucError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(fscuc.__version__, prog_name="fscuc")
def cli() -> None:
    """Frequency-security-constrained unit commitment with neural-network constraints.

    Declare a study in TOML, `fscuc run` it, then query the DuckDB store with `fscuc sql`
    or `fscuc report`.
    """


def _register_commands() -> None:
    from fscuc.cli import export, plugins, report, run, runs, sql, validate

    for mod in (run, validate, report, sql, plugins, runs, export):
        cli.add_command(mod.command)


_register_commands()


def _sigterm(_signum, _frame):
    raise KeyboardInterrupt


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


def main(argv: list[str] | None = None) -> None:
    """Entry point: every user error is one line on stderr and exit status 2."""
    signal.signal(signal.SIGTERM, _sigterm)
    try:
        cli.main(args=argv, prog_name="fscuc", standalone_mode=False)
    except FscucError as exc:
        click.echo(f"fscuc: error: {exc}", err=True)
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
    except Exception as exc:  # a bug, not bad input: still one line unless debugging
        if os.environ.get("FSCUC_DEBUG"):
            raise
        click.echo(f"fscuc: internal error: {type(exc).__name__}: {exc} (set FSCUC_DEBUG=1 "
                   f"for the traceback)", err=True)
        sys.exit(1)

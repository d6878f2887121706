"""Terminal output for long stages: rich progress bars, warnings, and a quiet mode."""
from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn,
                           TimeElapsedColumn)


class UI:
    def __init__(self, console: Console | None = None, *, quiet: bool = False,
                 debug: bool = False):
        self.console = console or Console(stderr=True)
        self.quiet, self.debug = quiet, debug

    def info(self, msg: str) -> None:
        if not self.quiet:
            self.console.print(msg, highlight=False)

    def warn(self, msg: str) -> None:
        self.console.print(f"[yellow]warning:[/] {msg}", highlight=False)

    @contextmanager
    def task(self, label: str, total: float | None, *, transient: bool = False
             ) -> Iterator[Callable[..., None]]:
        """A progress bar; yields ``advance(n=1, total=None, **fields)``.  ``transient``:
        the bar is removed when done (the many small steps of a search)."""
        if self.quiet:
            yield lambda *a, **k: None
            return
        columns = [SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
                   MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("{task.fields[extra]}")]
        with Progress(*columns, console=self.console, transient=transient) as bar:
            tid = bar.add_task(label, total=total, extra="")

            def advance(n: float = 1, total: float | None = None, **fields: Any) -> None:
                if total is not None:
                    bar.update(tid, total=total)
                extra = "  ".join(f"{k}={_fmt(v)}" for k, v in fields.items())
                bar.update(tid, advance=n, **({"extra": extra} if extra else {}))

            yield advance
            task = bar.tasks[0]
            if task.total is None:
                bar.update(tid, total=max(task.completed, 1), completed=max(task.completed, 1))

    def progress_fn(self, advance: Callable[..., None]) -> Callable[..., None]:
        """Adapt ``advance`` to the component Progress signature, never raising."""
        def progress(n: float = 1, total: float | None = None, **fields: Any) -> None:
            try:
                advance(n, total=total, **fields)
            except Exception:
                pass
        return progress


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)

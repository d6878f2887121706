"""Whether this process was asked to stop (SIGINT or SIGTERM).

The handler raises KeyboardInterrupt as Python's default does, and also remembers the
request: a library can swallow the KeyboardInterrupt and fail later with another exception
(a signal during torch's lazy import of sympy leaves ``sympy.printing`` half-imported and
training fails with AttributeError).  The runner asks :func:`requested` before it stores such
a failure, so an interrupted run always ends as interrupted (status 130), never as a
plugin failure.
"""
from __future__ import annotations

import signal
import warnings
from contextlib import contextmanager

_requested = False
_deferring = 0  # > 0 inside deferred(): a signal is remembered, raised when it ends
_pending = False
_filters: list | None = None  # the warning filters before a stop request silenced them


def _on_signal(_signum, _frame):
    global _requested, _filters, _pending
    _requested = True
    if _filters is None:
        _filters = warnings.filters[:]
    # what follows a stop request is the one-line "interrupted": a library whose import the
    # signal cut short warns when it is imported again (torch: "previous kernel registered",
    # 10 lines, seen when SIGTERM landed in torch's import on a loaded machine)
    warnings.simplefilter("ignore")
    if _deferring:
        _pending = True
        return
    raise KeyboardInterrupt


@contextmanager
def deferred():
    """A stop request inside the block is raised when the block ends, not in it.

    For the few steps that must not be cut in half: starting a spawned child writes its
    pickled task down a pipe, and a KeyboardInterrupt in that write leaves the child reading a
    truncated pipe, which prints ``EOFError: Ran out of input`` with a traceback on our
    stderr before any of our code runs in it (seen in CI: SIGINT 3.5 s into the tiny study,
    during the isolated solve's start)."""
    global _deferring, _pending
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
        if not _deferring and _pending:
            _pending = False
            raise KeyboardInterrupt


def install() -> None:
    """Handle SIGINT and SIGTERM in this process (the CLI's main thread)."""
    reset()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)


def requested() -> bool:
    return _requested


def reset() -> None:
    """Forget a request (each CLI invocation starts afresh; ``main`` also runs in-process)."""
    global _requested, _filters, _pending
    _requested = False
    _pending = False
    if _filters is not None:
        warnings.filters[:] = _filters
        _filters = None

"""Run one call in a child process, so a native crash (a solver's abort or segfault) becomes
an error the caller can store instead of the end of the whole study.

The bundled CBC has aborted mid-solve ("double free or corruption", SIGABRT; see
docs/milp.md): in-process that kills the run, in a process pool it breaks the pool.  Here the
child is started with ``spawn`` (a fresh interpreter: no torch or HiGHS threads inherited),
its progress calls come back through a pipe, and its stderr goes to a file whose last lines
explain a crash.  A child still alive well past its time limit is killed (a hung solver).
CBC's own crash handler can hang after the abort (it calls ``malloc`` inside a ``free`` that
failed: a deadlock, seen in session 14), so a child whose error output shows a crash
handler's message is killed a few seconds later instead of at its time limit.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

from fscuc import interrupt
from fscuc.protocols import Progress, no_progress


#: What a native crash handler writes before it may hang (CBC: "ERROR while running Cbc.
#: Signal SIGABRT caught. Getting stack trace.").
CRASH_MARKERS = ("Signal SIGABRT caught", "Signal SIGSEGV caught", "Signal SIGBUS caught",
                 "Signal SIGFPE caught", "Signal SIGILL caught")
#: Seconds a child that wrote a crash marker gets to end by itself before it is killed.
CRASH_GRACE_S = 3.0


class ChildDied(RuntimeError):
    """The child process ended without a result: killed by a signal, exited, or hung.
    ``crashed``: it died of (or hung in) a native crash, not of its time limit."""

    def __init__(self, how: str, stderr_tail: str, crashed: bool = True):
        text = how + (f" (its last error output: {stderr_tail})" if stderr_tail else "")
        super().__init__(text)
        self.how, self.stderr_tail, self.crashed = how, stderr_tail, crashed


def can_isolate() -> bool:
    """False inside a daemonic process (e.g. some pool workers), which may not have children."""
    return not mp.current_process().daemon


def _die_with_parent(parent_pid: int) -> None:
    """Linux: the kernel kills this child when the parent dies (a killed study must not
    leave solvers running); elsewhere the child ends with its own time limit."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except Exception:
        return
    if os.getppid() != parent_pid:  # the parent died before the request took effect
        os._exit(1)


def _child(conn, fn, arg, err_path: str, parent_pid: int) -> None:
    _die_with_parent(parent_pid)
    fd = os.open(err_path, os.O_WRONLY | os.O_APPEND)
    os.dup2(fd, 2)  # native libraries write to fd 2: keep it for the crash message
    os.close(fd)

    def progress(*args, **kw):
        try:
            conn.send(("progress", args, kw))
        except Exception:
            pass

    try:
        out = ("result", fn(arg, progress))
    except BaseException as exc:  # everything goes back to the parent, which decides
        out = ("raised", exc)
    try:
        conn.send(out)
    except Exception as exc:  # an unpicklable result or exception
        conn.send(("raised", RuntimeError(f"{type(exc).__name__}: {exc}")))
    conn.close()


def _tail(path: str, lines: int = 3, chars: int = 400) -> str:
    try:
        with open(path, errors="replace") as fh:
            text = fh.read()
    except OSError:
        return ""
    tail = " | ".join(s.strip() for s in text.strip().splitlines()[-lines:] if s.strip())
    return tail[-chars:]


def _how(code: int | None) -> str:
    if code is None:
        return "did not end"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"was killed by {name}"
    return f"exited with status {code} without a result"


def call(fn: Callable[[Any, Progress], Any], arg: Any, *, progress: Progress = no_progress,
         timeout_s: float | None = None, what: str = "the child process") -> Any:
    """``fn(arg, progress)`` in a spawned child; its result, or its exception re-raised.

    ``fn`` must be importable by name (module level) and ``arg`` picklable.  Raises
    :class:`ChildDied` if the child dies without a result or runs past ``timeout_s``."""
    ctx = mp.get_context("spawn")
    fd, err_path = tempfile.mkstemp(prefix="fscuc-child-", suffix=".err")
    os.close(fd)
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, fn, arg, err_path, os.getpid()),
                       daemon=True)
    try:
        with interrupt.deferred():  # a start cut in half makes the child print a traceback
            proc.start()
        child.close()
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        watch = _CrashWatch(err_path)
        while True:
            msg = None
            try:
                if parent.poll(0.2):
                    msg = parent.recv()
            except (EOFError, OSError):
                proc.join(5.0)
                raise ChildDied(f"{what} {_how(proc.exitcode)}", _tail(err_path)) from None
            if msg is not None:
                if msg[0] == "progress":
                    try:
                        progress(*msg[1], **msg[2])
                    except Exception:
                        pass
                    continue
                proc.join(30.0)
                _forward(err_path)
                if msg[0] == "raised":
                    raise msg[1]
                return msg[1]
            if not proc.is_alive() and not parent.poll(0):
                proc.join()
                raise ChildDied(f"{what} {_how(proc.exitcode)}", _tail(err_path))
            if watch.hung():
                proc.kill()
                proc.join(5.0)
                raise ChildDied(f"{what} crashed and hung in its crash handler, and was "
                                "killed", _tail(err_path))
            if deadline is not None and time.monotonic() > deadline:
                proc.kill()
                proc.join(5.0)
                raise ChildDied(f"{what} ran {timeout_s:.0f} s, past its time limit, and "
                                "was killed", _tail(err_path), crashed=False)
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
        parent.close()
        try:
            os.unlink(err_path)
        except OSError:
            pass


class _CrashWatch:
    """Reads the child's error output when it grows (at most once a second) for a crash
    marker; :meth:`hung` is true once one has been there for :data:`CRASH_GRACE_S`."""

    def __init__(self, path: str):
        self.path, self.size, self.next_s, self.seen_s = path, 0, 0.0, None

    def hung(self) -> bool:
        now = time.monotonic()
        if self.seen_s is not None:
            return now - self.seen_s > CRASH_GRACE_S
        if now < self.next_s:
            return False
        self.next_s = now + 1.0
        try:
            size = os.path.getsize(self.path)
            if size == self.size:
                return False
            with open(self.path, errors="replace") as fh:
                fh.seek(max(0, self.size - 64))  # a marker may straddle two reads
                text = fh.read()
            self.size = size
        except OSError:
            return False
        if any(m in text for m in CRASH_MARKERS):
            self.seen_s = now
        return False


def _forward(err_path: str) -> None:
    """Copy a successful child's error output (warnings) to ours, so nothing is hidden."""
    try:
        with open(err_path, errors="replace") as fh:
            text = fh.read()
    except OSError:
        return
    if text:
        sys.stderr.write(text)
        sys.stderr.flush()

"""The DuckDB store: opening, migrating, locking, and fast array inserts.

The runner writes in short transactions through :meth:`Store.transaction` (a connection per
transaction, so readers in other processes get in between); ``fscuc sql`` and ``fscuc report``
open it read-only and retry briefly while a writer holds the file.  A run holds an advisory
lock file beside the store so a second ``fscuc run`` on it refuses instead of interleaving.
"""
from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import duckdb
import numpy as np

from fscuc.errors import StoreError
from fscuc.store.schema import LATEST, MIGRATIONS

DEFAULT_DB = "fscuc.duckdb"
BUSY_WAIT_S = 5.0


@contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT/SIGTERM for the duration and raise KeyboardInterrupt after it.  An
    interrupt raised inside a DuckDB call comes back as DuckDB's own "Query interrupted"
    RuntimeError (seen in ``con.register``), not as KeyboardInterrupt; held, it arrives
    after the commit, where the runner expects it."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    sigs = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.signal(s, lambda signum, _frame: got.append(signum)) for s in sigs}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    if got:
        raise KeyboardInterrupt


def _classify(path: Path, exc: Exception) -> StoreError:
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    low = text.lower()
    if "lock" in low or "conflicting" in low or "already open" in low:
        return StoreError(f"{path}: the store is busy (another fscuc process has it open); "
                          f"try again when it finishes")
    if "not a valid duckdb" in low or "invalid" in low or "corrupt" in low or "magic" in low:
        return StoreError(f"{path}: not a DuckDB database written by fscuc ({text}); "
                          f"pass another --db PATH")
    return StoreError(f"{path}: cannot open the store: {text}")


def _connect(path: Path, read_only: bool, wait_s: float) -> duckdb.DuckDBPyConnection:
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return duckdb.connect(str(path), read_only=read_only)
        except (duckdb.Error, OSError) as exc:
            err = _classify(path, exc)
            if "busy" in str(err) and time.monotonic() < deadline:
                time.sleep(0.1)
                continue
            raise err from None


def _applied(con: duckdb.DuckDBPyConnection) -> list[tuple[int, str]]:
    has = con.execute("SELECT count(*) FROM information_schema.tables "
                      "WHERE table_name = 'schema_migrations'").fetchone()[0]
    if not has:
        return []
    return con.execute("SELECT step, name FROM schema_migrations ORDER BY step").fetchall()


def _check_version(path: Path, applied: list[tuple[int, str]]) -> None:
    known = {i + 1: name for i, (name, _) in enumerate(MIGRATIONS)}
    for step, name in applied:
        if known.get(step) != name:
            raise StoreError(f"{path}: written by a newer fscuc (schema step {step} {name!r}; "
                             f"this version knows steps 1-{LATEST}); upgrade fscuc or pass "
                             f"another --db PATH")


def migrate(con: duckdb.DuckDBPyConnection, path: Path) -> list[str]:
    """Apply every missing migration step in order; return the names applied."""
    applied = _applied(con)
    _check_version(path, applied)
    done = {s for s, _ in applied}
    ran = []
    for i, (name, sql) in enumerate(MIGRATIONS, start=1):
        if i in done:
            continue
        con.execute("BEGIN")
        try:
            con.execute("CREATE TABLE IF NOT EXISTS schema_migrations (step INTEGER PRIMARY KEY,"
                        " name VARCHAR, applied_at TIMESTAMP DEFAULT current_timestamp)")
            con.execute(sql)
            con.execute("INSERT INTO schema_migrations (step, name) VALUES (?, ?)", [i, name])
            con.execute("COMMIT")
        except Exception:
            con.execute("ROLLBACK")
            raise
        ran.append(name)
    return ran


class Store:
    def __init__(self, path: str | os.PathLike = DEFAULT_DB):
        self.path = Path(path)
        self._lock_fd: int | None = None

    # -- writer side (the runner only) -----------------------------------------------------
    def open_for_run(self) -> None:
        """Take the run lock and make sure the schema is current."""
        if self.path.exists() and self.path.is_dir():
            raise StoreError(f"{self.path}: is a directory, not a store file")
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if not parent.exists():
            raise StoreError(f"{self.path}: directory {parent} does not exist")
        lock = Path(str(self.path) + ".lock")
        fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StoreError(f"{self.path}: another `fscuc run` is writing this store; wait for "
                             f"it to finish or pass another --db PATH") from None
        self._lock_fd = fd
        try:
            con = _connect(self.path, read_only=False, wait_s=BUSY_WAIT_S)
            try:
                migrate(con, self.path)
            finally:
                con.close()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    @contextmanager
    def transaction(self) -> Iterator[duckdb.DuckDBPyConnection]:
        """One short write transaction; everything in it lands or nothing does.  SIGINT and
        SIGTERM wait until it ends (see :func:`_signals_held`)."""
        with _signals_held():
            with self._transaction() as con:
                yield con

    @contextmanager
    def _transaction(self) -> Iterator[duckdb.DuckDBPyConnection]:
        con = _connect(self.path, read_only=False, wait_s=BUSY_WAIT_S)
        try:
            con.execute("BEGIN")
            try:
                yield con
                con.execute("COMMIT")
            except BaseException:
                con.execute("ROLLBACK")
                raise
        finally:
            con.close()

    # -- reader side -----------------------------------------------------------------------
    @contextmanager
    def reader(self, wait_s: float = BUSY_WAIT_S) -> Iterator[duckdb.DuckDBPyConnection]:
        """A read-only connection (``fscuc sql``, ``fscuc report``, cache look-ups)."""
        if not self.path.exists():
            raise StoreError(f"{self.path}: no store here yet; run `fscuc run STUDY.toml "
                             f"--db {self.path}` first")
        con = _connect(self.path, read_only=True, wait_s=wait_s)
        try:
            _check_version(self.path, _applied(con))
            yield con
        finally:
            con.close()


def insert_columns(con: duckdb.DuckDBPyConnection, table: str,
                   columns: Mapping[str, Any]) -> None:
    """Insert many rows from arrays: 1-D arrays are columns, 2-D arrays become LIST columns.

    Far faster than ``executemany`` (a registered dict of numpy arrays is scanned natively).
    """
    flat: dict[str, np.ndarray] = {}
    select = []
    n = None
    for name, value in columns.items():
        arr = np.asarray(value)
        if arr.ndim == 0:
            continue
        n = arr.shape[0] if n is None else n
        if arr.shape[0] != n:
            raise ValueError(f"column {name} has {arr.shape[0]} rows, expected {n}")
        if arr.ndim == 2:
            parts = []
            for j in range(arr.shape[1]):
                flat[f"{name}__{j}"] = np.ascontiguousarray(arr[:, j])
                parts.append(f'"{name}__{j}"')
            select.append(f"list_value({', '.join(parts)}) AS \"{name}\"" if parts
                          else f"[]::DOUBLE[] AS \"{name}\"")
        else:
            flat[name] = arr if arr.dtype != object else arr.astype(str)
            select.append(f'"{name}"')
    scalars = {k: v for k, v in columns.items() if np.asarray(v).ndim == 0}
    if n is None:
        return
    view = f"_fscuc_insert_{table}"
    con.register(view, flat)
    try:
        names = [*[k for k in columns if k not in scalars], *scalars]
        exprs = [*select, *["?" for _ in scalars]]
        con.execute(f"INSERT INTO {table} ({', '.join(names)}) SELECT {', '.join(exprs)} "
                    f"FROM {view}", list(scalars.values()))
    finally:
        con.unregister(view)

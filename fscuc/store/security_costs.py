"""Rows of ``fscuc security-cost``: one ``security_costs`` row per computation and one
``security_cost_hours`` row per hour (schema step 0009)."""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import duckdb
import numpy as np


def _has_tables(con: duckdb.DuckDBPyConnection) -> bool:
    """A store from before schema step 0009 (opened read-only: not migrated) has none."""
    return con.execute("SELECT count(*) FROM information_schema.tables "
                       "WHERE table_name = 'security_costs'").fetchone()[0] > 0


def find(con: duckdb.DuckDBPyConnection, cost_key: str) -> dict[str, Any] | None:
    """The stored computation under ``cost_key`` with its hours, or None."""
    if not _has_tables(con):
        return None
    cur = con.execute("SELECT * FROM security_costs WHERE cost_key = ?", [cost_key])
    row = cur.fetchone()
    if row is None:
        return None
    out = dict(zip([d[0] for d in cur.description], row))
    cur = con.execute("SELECT * FROM security_cost_hours WHERE cost_key = ? ORDER BY hour",
                      [cost_key])
    cols = [d[0] for d in cur.description]
    out["hours"] = [dict(zip(cols, r)) for r in cur.fetchall()]
    return out


def latest_for_study(con: duckdb.DuckDBPyConnection, study_hash: str) -> list[dict[str, Any]]:
    """The newest computation per (simulator, criterion) of a study, for the report."""
    if not _has_tables(con):
        return []
    cur = con.execute(
        "SELECT simulator, criterion, target_hz, baseline, bound, extra_frac, day_status, "
        "other_hours FROM security_costs WHERE study_hash = ? QUALIFY row_number() OVER "
        "(PARTITION BY simulator, criterion ORDER BY created_at DESC) = 1 "
        "ORDER BY simulator, criterion", [study_hash])
    cols = [d[0] for d in cur.description]
    return [dict(zip(cols, r)) for r in cur.fetchall()]


def write(con: duckdb.DuckDBPyConnection, row: Mapping[str, Any],
          hours: list[Mapping[str, Any]]) -> None:
    """Replace the computation under ``row["cost_key"]`` (inside the caller's transaction)."""
    key = row["cost_key"]
    con.execute("DELETE FROM security_cost_hours WHERE cost_key = ?", [key])
    con.execute("DELETE FROM security_costs WHERE cost_key = ?", [key])
    pv = dict(row["plugin_versions"])
    cols = [c for c in row if c != "plugin_versions"]
    con.execute(f"INSERT INTO security_costs ({', '.join(cols)}, plugin_versions) VALUES "
                f"({', '.join('?' for _ in cols)}, MAP(?, ?))",
                [row[c] for c in cols] + [list(pv), list(pv.values())])
    for h in hours:
        names = list(h)
        con.execute(f"INSERT INTO security_cost_hours (cost_key, {', '.join(names)}) VALUES "
                    f"(?, {', '.join('?' for _ in names)})",
                    [key] + [_plain(h[n]) for n in names])


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v

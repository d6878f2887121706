"""Reading and writing each stage's results.  Every ``write_*`` runs in ONE transaction.

What the runner hands over besides the arrays is a typed, frozen record per table
(:class:`DatasetMeta`, :class:`ModelMeta`, ...): a missing or misspelt field is a TypeError
where the record is built, not a KeyError in the middle of a write.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import duckdb
import numpy as np

from fscuc.store import Store, insert_columns
from fscuc.types import Labels, Layer, OperatingPoints, Solution, TrainedModel

KEY_COLUMN = {"datasets": "dataset_key", "models": "model_key", "solves": "solve_key",
              "validations": "validation_key", "fidelity": "fidelity_key",
              "loop_rounds": "loop_key"}
#: The rows stored under an item's key besides its own row (same key column).
CHILD_TABLES = {"datasets": ("samples",), "models": ("model_layers", "metrics"),
                "solves": ("schedules", "solve_hours"), "validations": ("validation_checks",),
                "fidelity": ("fidelity_points",),
                "loop_rounds": ("loop_points", "loop_checks", "loop_pins")}
#: The ``study_items`` stage of each runner stage (``failures`` uses the runner's names).
SLOT_STAGE = {"dataset": "dataset", "train": "model", "solve": "solve", "validate": "validation",
              "fidelity": "fidelity", "loop": "loop"}
RUN_STAGE = {v: k for k, v in SLOT_STAGE.items()}


# -- what the runner records with each item ------------------------------------------------
# kw_only: a field is always named at the call, so two swapped values cannot pass unseen.

@dataclass(frozen=True, kw_only=True)
class StudyMeta:
    """A ``studies`` row: the normalised study, its TOML text kept."""
    study_hash: str
    name: str
    path: str
    toml: str
    seed: int
    limit_hz: float


@dataclass(frozen=True, kw_only=True)
class RunMeta:
    """A ``runs`` row as the run starts (its outcome is added by :func:`finish_run`)."""
    run_id: str
    study_hash: str
    fscuc_version: str
    plugin_versions: Mapping[str, str]
    argv: str


@dataclass(frozen=True, kw_only=True)
class DatasetMeta:
    run_id: str
    system_hash: str
    system_name: str
    simulator: str  # used where the labels do not name their simulator
    simulator_version: str
    simulator_params: Mapping[str, Any]
    sampler_params: Mapping[str, Any]
    contingencies: str
    seed: int
    wall_s: float
    unit_names: Sequence[str]


@dataclass(frozen=True, kw_only=True)
class ModelMeta:
    run_id: str
    dataset_key: str
    predictor_version: str
    loss: str | None
    loss_version: str | None
    loss_params: Mapping[str, Any]
    limit_hz: float
    margin_kind: str
    seed: int  # the seed the predictor's fit was given


@dataclass(frozen=True, kw_only=True)
class SolveMeta:
    run_id: str
    model_key: str | None
    backend: str
    backend_version: str
    formulation: str | None  # what ran ("check" falls back to "tight" where not exact)
    criterion: str | None
    settings: Mapping[str, Any]
    #: The study seed the schedule derives from (through its model's key); None for a case
    #: without a model, whose solve no seed enters and studies of any seed share.
    seed: int | None
    coverage: float | None = None
    #: Why the solve ran in this process, not in a child (kept in the stored ``info``).
    not_isolated: str | None = None


@dataclass(frozen=True, kw_only=True)
class ValidationMeta:
    run_id: str
    solve_key: str
    simulator: str
    simulator_version: str
    criterion: str
    wall_s: float
    seed: int | None  # its solve's (see SolveMeta.seed)


@dataclass(frozen=True, kw_only=True)
class FidelityMeta:
    run_id: str
    dataset_key: str
    simulator: str
    simulator_version: str
    wall_s: float
    seed: int


@dataclass(frozen=True, kw_only=True)
class LoopRoundMeta:
    run_id: str
    case_name: str
    round: int
    parent_solve_key: str
    prev_model_key: str
    simulator: str
    simulator_version: str
    params: Mapping[str, Any]
    n_checks: int
    violation_hours: int
    unchecked_hours: int
    converged: bool
    n_hours_of_interest: int
    prev_mae_hz: float | None
    prev_bias_hz: float | None
    wall_s: float
    seed: int
    #: every simulator that checked the schedule, the loop's own first
    check_simulators: Sequence[str] = ()
    #: hours redispatched by simulation and pinned (None: the loop does not pin)
    pinned_hours: int | None = None


#: The record each item table is written from.
META_OF = {"datasets": DatasetMeta, "models": ModelMeta, "solves": SolveMeta,
           "validations": ValidationMeta, "fidelity": FidelityMeta,
           "loop_rounds": LoopRoundMeta}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _json(obj: Any) -> str:
    from fscuc.study import canonical

    return canonical(obj)


def exists(con: duckdb.DuckDBPyConnection, table: str, key: str) -> bool:
    col = KEY_COLUMN[table]
    return con.execute(f"SELECT count(*) FROM {table} WHERE {col} = ?", [key]).fetchone()[0] > 0


def _set_slot(con, study_hash: str, stage: str, item: str, key: str | None, status: str,
              run_id: str | None, plugin: str | None = None, error: str | None = None) -> None:
    con.execute("INSERT OR REPLACE INTO study_items (study_hash, stage, item, key, status, "
                "plugin, error, run_id) VALUES (?,?,?,?,?,?,?,?)",
                [study_hash, stage, item, key, status, plugin, error, run_id])


def link(con: duckdb.DuckDBPyConnection, study_hash: str, stage: str, item: str, key: str,
         run_id: str | None = None) -> None:
    """The slot now holds ``key``: this study's current result of it."""
    _set_slot(con, study_hash, stage, item, key, "done", run_id)


def mark(con: duckdb.DuckDBPyConnection, study_hash: str, stage: str, item: str, status: str,
         run_id: str, *, plugin: str | None = None, error: str | None = None) -> None:
    """The slot holds no result (``failed``, ``skipped``, ``pending`` or ``unneeded``: a
    closed-loop round after the loop stopped): its key is cleared,
    so no report shows what an earlier run stored there."""
    _set_slot(con, study_hash, stage, item, None, status, run_id, plugin, error)


def start_slots(con: duckdb.DuckDBPyConnection, study_hash: str, expected: dict, run_id: str
                ) -> None:
    """Every slot the study expects, ``{(stage, item): key}``.  A slot holding another key
    than the one expected now (a plugin version changed) is cleared to ``pending``: its
    result is not this study's any more, even if this run never reaches it."""
    held = dict(((r[0], r[1]), r[2]) for r in con.execute(
        "SELECT stage, item, key FROM study_items WHERE study_hash = ?", [study_hash]).fetchall())
    for (stage, item), key in expected.items():
        # new, or holding another key (a slot without a key keeps its failed/skipped status)
        if (stage, item) not in held or held[(stage, item)] not in (None, key):
            mark(con, study_hash, stage, item, "pending", run_id)


def start_run(store: Store, *, study: StudyMeta, run: RunMeta,
              expected: Mapping[tuple[str, str], str]) -> None:
    """The study's row (replaced: same hash, same content), the run's row (``running``) and
    every slot the study expects (see :func:`start_slots`), in one transaction."""
    with store.transaction() as con:
        con.execute("INSERT OR REPLACE INTO studies (study_hash, name, path, toml, seed, "
                    "limit_hz) VALUES (?,?,?,?,?,?)",
                    [study.study_hash, study.name, study.path, study.toml, study.seed,
                     study.limit_hz])
        pv = dict(run.plugin_versions)
        con.execute("INSERT INTO runs (run_id, study_hash, started_at, status, fscuc_version, "
                    "plugin_versions, argv) VALUES (?,?,now(),'running',?,MAP(?, ?),?)",
                    [run.run_id, run.study_hash, run.fscuc_version, list(pv),
                     list(pv.values()), run.argv])
        # A report can say what is still missing; a slot holding an older key is cleared
        # now, not when (or if) this run reaches it.
        start_slots(con, study.study_hash, dict(expected), run.run_id)


def finish_run(store: Store, *, run_id: str, status: str, computed: Sequence[str],
               reused: Sequence[str], failed: Sequence[str]) -> None:
    """The run's outcome: ``done``, ``failed`` or ``interrupted``, and its items."""
    with store.transaction() as con:
        con.execute("UPDATE runs SET finished_at = now(), status = ?, computed = ?, "
                    "reused = ?, failed = ? WHERE run_id = ?",
                    [status, list(computed), list(reused), list(failed), run_id])


def _delete_item(con: duckdb.DuckDBPyConnection, table: str, key: str) -> None:
    col = KEY_COLUMN[table]
    for t in (table, *CHILD_TABLES[table]):
        con.execute(f"DELETE FROM {t} WHERE {col} = ?", [key])


@contextmanager
def _new_item(store: Store, table: str, stage: str, key: str, study_hash: str, item: str,
              meta: Any, replace: bool = False):
    """One transaction that writes an item once: yields a connection to insert it with
    (and links it to the study after), or None when the key is stored already (then it is
    only linked).  ``replace`` (``--recompute``) deletes the rows stored under the key first,
    in the same transaction: a reader sees the old rows or the new ones, never neither.
    Every ``write_*`` goes through here."""
    want = META_OF[table]
    if not isinstance(meta, want):  # e.g. a dict: the contract is the record's fields
        raise TypeError(f"{table}: meta must be a {want.__name__}, got "
                        f"{type(meta).__name__}")
    with store.transaction() as con:
        if replace:
            _delete_item(con, table, key)
        elif exists(con, table, key):
            link(con, study_hash, stage, item, key, meta.run_id)
            yield None
            return
        yield con
        link(con, study_hash, stage, item, key, meta.run_id)


# -- datasets ------------------------------------------------------------------------------

def write_dataset(store: Store, *, key: str, meta: DatasetMeta, points: OperatingPoints,
                  labels: Labels, study_hash: str, item: str, replace: bool = False) -> None:
    n = len(points)
    group = points.group if points.group is not None else np.arange(n)
    lost = points.dispatch_mw[np.arange(n), points.tripped]
    with _new_item(store, "datasets", "dataset", key, study_hash, item, meta,
                   replace) as con:
        if con is None:  # stored already (another study): just linked
            return
        con.execute(
            "INSERT INTO datasets (dataset_key, study_hash, run_id, system_hash, system_name, "
            "simulator, simulator_version, simulator_params, sampler_params, contingencies, seed,"
            " n_points, n_samples, n_converged, wall_s, unit_names) VALUES "
            "(?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            [key, study_hash, meta.run_id, meta.system_hash, meta.system_name,
             labels.simulator or meta.simulator, labels.simulator_version or
             meta.simulator_version, _json(meta.simulator_params),
             _json(meta.sampler_params), meta.contingencies, meta.seed,
             int(len(np.unique(group))), n, int(np.sum(labels.converged)), meta.wall_s,
             list(meta.unit_names)])
        insert_columns(con, "samples", {
            "dataset_key": key, "sample_idx": np.arange(n, dtype=np.int64),
            "point_idx": np.asarray(group, dtype=np.int64),
            "commitment": points.commitment.astype(np.int8), "dispatch_mw": points.dispatch_mw,
            "wind_mw": points.wind_mw, "load_mw": points.load_mw,
            "tripped": points.tripped.astype(np.int64), "lost_mw": lost,
            "nadir_hz": labels.nadir_hz, "coi_nadir_hz": labels.coi_nadir_hz,
            "rocof_hz_s": labels.rocof_hz_s, "qss_hz": labels.qss_hz,
            "t_nadir_s": labels.t_nadir_s, "nadir_bus": labels.nadir_bus.astype(np.int64),
            "converged": labels.converged.astype(bool), "wall_s": labels.wall_s})


def _stack(col: np.ndarray, dtype) -> np.ndarray:
    if len(col) == 0:
        return np.zeros((0, 0), dtype=dtype)
    return np.stack([np.asarray(v, dtype=dtype) for v in col])


def read_dataset(con: duckdb.DuckDBPyConnection, key: str) -> tuple[OperatingPoints, Labels]:
    r = con.execute("SELECT * FROM samples WHERE dataset_key = ? ORDER BY sample_idx",
                    [key]).fetchnumpy()
    meta = con.execute("SELECT simulator, simulator_version FROM datasets WHERE dataset_key=?",
                       [key]).fetchone()
    points = OperatingPoints(
        commitment=_stack(r["commitment"], np.int8), dispatch_mw=_stack(r["dispatch_mw"], float),
        wind_mw=_stack(r["wind_mw"], float), load_mw=np.asarray(r["load_mw"], dtype=float),
        tripped=np.asarray(r["tripped"], dtype=np.int64),
        group=np.asarray(r["point_idx"], dtype=np.int64))
    f = lambda c: np.asarray(r[c], dtype=float)  # noqa: E731
    labels = Labels(nadir_hz=f("nadir_hz"), coi_nadir_hz=f("coi_nadir_hz"),
                    rocof_hz_s=f("rocof_hz_s"), qss_hz=f("qss_hz"), t_nadir_s=f("t_nadir_s"),
                    nadir_bus=np.asarray(r["nadir_bus"], dtype=np.int64),
                    converged=np.asarray(r["converged"], dtype=bool), wall_s=f("wall_s"),
                    simulator=meta[0], simulator_version=meta[1])
    return points, labels


# -- models --------------------------------------------------------------------------------

def write_model(store: Store, *, key: str, meta: ModelMeta, model: TrainedModel,
                metrics: dict[str, dict[str, float]], study_hash: str, item: str,
                replace: bool = False) -> None:
    with _new_item(store, "models", "model", key, study_hash, item, meta,
                   replace) as con:
        if con is None:  # stored already (another study): just linked
            return
        con.execute(
            "INSERT INTO models (model_key, dataset_key, study_hash, run_id, name, predictor, "
            "predictor_version, loss, loss_version, params, loss_params, feature_set, output, "
            "bound, limit_hz, margin_kind, margin_hz, hidden, n_parameters, train_s, info, seed)"
            " VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            [key, meta.dataset_key, study_hash, meta.run_id, item, model.predictor,
             meta.predictor_version, meta.loss, meta.loss_version,
             _json(model.params), _json(meta.loss_params), model.feature_set, model.output,
             float(model.bound), meta.limit_hz, meta.margin_kind, float(model.margin_hz),
             model.hidden, model.n_parameters, float(model.info.get("train_s", float("nan"))),
             _json(model.info), meta.seed])
        for i, layer in enumerate(model.layers):
            con.execute("INSERT INTO model_layers VALUES (?,?,?,?,?,?)",
                        [key, i, int(layer.weight.shape[0]), int(layer.weight.shape[1]),
                         layer.weight.ravel().tolist(), layer.bias.tolist()])
        for split, m in metrics.items():
            con.execute(
                "INSERT INTO metrics VALUES (?,?,?,?,?,?,?,?,?,?)",
                [key, split, int(m.get("n", 0)), m.get("mae_hz"), m.get("rmse_hz"), m.get("r2"),
                 m.get("conservative_share"), m.get("max_over_prediction_hz"),
                 m.get("false_secure_rate"), m.get("false_alarm_rate")])


def read_model(con: duckdb.DuckDBPyConnection, key: str) -> TrainedModel:
    row = con.execute("SELECT predictor, output, bound, feature_set, margin_hz, params, info "
                      "FROM models WHERE model_key = ?", [key]).fetchone()
    if row is None:
        raise KeyError(key)
    layers = []
    for n_out, n_in, w, b in con.execute(
            "SELECT n_out, n_in, weight, bias FROM model_layers WHERE model_key = ? "
            "ORDER BY layer_idx", [key]).fetchall():
        layers.append(Layer(np.asarray(w, dtype=np.float64).reshape(n_out, n_in),
                            np.asarray(b, dtype=np.float64)))
    return TrainedModel(predictor=row[0], layers=layers, output=row[1], bound=row[2],
                        feature_set=row[3], margin_hz=row[4], params=json.loads(row[5]),
                        info=json.loads(row[6]))


# -- solves --------------------------------------------------------------------------------

def write_solve(store: Store, *, key: str, meta: SolveMeta, sol: Solution, day,
                unit_names, kinetic_energy, study_hash: str, item: str,
                replace: bool = False) -> None:
    def num(v):
        return None if v is None or (isinstance(v, float) and not np.isfinite(v)) else float(v)

    with _new_item(store, "solves", "solve", key, study_hash, item, meta,
                   replace) as con:
        if con is None:  # stored already (another study): just linked
            return
        con.execute(
            "INSERT INTO solves (solve_key, study_hash, run_id, case_name, model_key, backend, "
            "backend_version, formulation, criterion, settings, status, objective, best_bound, "
            "gap, wall_s, first_incumbent_s, nodes, root_lp, n_vars, n_binaries, n_constraints,"
            " neurons_total, neurons_folded, exactness_err, kinetic_energy_mws, message, seed, "
            "info, coverage) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            [key, study_hash, meta.run_id, item, meta.model_key, meta.backend,
             meta.backend_version, meta.formulation, meta.criterion,
             _json(meta.settings), sol.status, num(sol.objective), num(sol.best_bound),
             num(sol.gap), num(sol.wall_s), num(sol.first_incumbent_s),
             None if sol.nodes is None else int(sol.nodes), num(sol.root_lp), int(sol.n_vars),
             int(sol.n_binaries), int(sol.n_constraints), int(sol.neurons_total),
             int(sol.neurons_folded), num(sol.exactness_err),
             None if kinetic_energy is None else [float(v) for v in kinetic_energy],
             sol.message, meta.seed, _json(_solve_info(sol, meta)), num(meta.coverage)])
        if sol.commitment is not None:
            t_n, g_n = sol.commitment.shape
            hours = np.repeat(np.arange(t_n), g_n)
            units = np.tile(np.arange(g_n), t_n)
            insert_columns(con, "schedules", {
                "solve_key": key, "hour": hours, "unit": units,
                "unit_name": np.asarray(unit_names, dtype=object)[units].astype(str),
                "commitment": sol.commitment.ravel().astype(np.int8),
                "dispatch_mw": sol.dispatch_mw.ravel()})
            pred = sol.predicted_nadir
            cols = {"solve_key": key, "hour": np.arange(t_n), "load_mw": day.load_mw,
                    "wind_available_mw": day.wind_mw.sum(axis=1),
                    "wind_used_mw": (sol.wind_used_mw.sum(axis=1) if sol.wind_used_mw is not None
                                     else day.wind_mw.sum(axis=1)),
                    "shed_mw": sol.shed_mw if sol.shed_mw is not None else np.zeros(t_n)}
            if pred is not None:
                cols["predicted"] = np.asarray(pred, dtype=float).reshape(t_n, -1)
            if sol.wind_used_mw is not None:
                cols["wind_farm_mw"] = np.asarray(sol.wind_used_mw, dtype=float).reshape(t_n, -1)
            insert_columns(con, "solve_hours", cols)


def _solve_info(sol: Solution, meta: SolveMeta) -> dict[str, Any]:
    """The solve's info, and why it was not isolated where that was the runner's choice."""
    if meta.not_isolated is None:
        return sol.info
    return {**(sol.info or {}), "isolated": False, "not_isolated": meta.not_isolated}


def read_solve_bound(con: duckdb.DuckDBPyConnection, key: str) -> float | None:
    """The proven lower bound of a solve that found a schedule (None without one)."""
    row = con.execute("SELECT best_bound, status FROM solves WHERE solve_key = ?",
                      [key]).fetchone()
    if row is None or row[0] is None or row[1] not in ("optimal", "feasible"):
        return None
    return float(row[0])


def read_solve_pins(con: duckdb.DuckDBPyConnection, key: str) -> list[dict[str, Any]]:
    """The ``[uc] pinned`` hours a stored solve was solved with (none: [])."""
    row = con.execute("SELECT settings FROM solves WHERE solve_key = ?", [key]).fetchone()
    return list(json.loads(row[0]).get("pinned") or []) if row and row[0] else []


def read_schedule(con: duckdb.DuckDBPyConnection, key: str):
    """(commitment [T,G], dispatch_mw [T,G], shed_mw [T], wind_used_mw) of a solve; the wind
    per farm [T,W] as dispatched, or per hour [T] for solves stored before it was kept."""
    r = con.execute("SELECT hour, unit, commitment, dispatch_mw FROM schedules WHERE "
                    "solve_key = ? ORDER BY hour, unit", [key]).fetchnumpy()
    if len(r["hour"]) == 0:
        return None
    t_n, g_n = int(r["hour"].max()) + 1, int(r["unit"].max()) + 1
    h = con.execute("SELECT shed_mw, wind_used_mw, wind_farm_mw FROM solve_hours WHERE "
                    "solve_key = ? ORDER BY hour", [key]).fetchnumpy()
    farms = h["wind_farm_mw"]  # NULL (masked) in solves stored before migration 0004
    wind = np.asarray(h["wind_used_mw"], dtype=float)
    if len(farms) and not np.ma.is_masked(farms) and all(f is not None for f in farms):
        wind = _stack(np.asarray(farms, dtype=object), float)
    return (np.asarray(r["commitment"]).reshape(t_n, g_n),
            np.asarray(r["dispatch_mw"], dtype=float).reshape(t_n, g_n),
            np.asarray(h["shed_mw"], dtype=float), wind)


# -- validations ---------------------------------------------------------------------------

def write_validation(store: Store, *, key: str, meta: ValidationMeta, hour: np.ndarray,
                     points: OperatingPoints, labels: Labels, limit_hz: float,
                     study_hash: str, item: str, replace: bool = False) -> None:
    n = len(points)
    lost = points.dispatch_mw[np.arange(n), points.tripped]
    margin = labels.nadir_hz - limit_hz
    # An unconverged check is unchecked, not secure: stored with violation NULL below.
    violation = labels.converged & (labels.nadir_hz < limit_hz)
    with _new_item(store, "validations", "validation", key, study_hash, item, meta,
                   replace) as con:
        if con is None:  # stored already (another study): just linked
            return
        conv = labels.converged
        con.execute(
            "INSERT INTO validations (validation_key, solve_key, study_hash, run_id, simulator, "
            "simulator_version, criterion, limit_hz, n_checks, violations, violation_hours, "
            "min_nadir_hz, n_unconverged, wall_s, seed) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            [key, meta.solve_key, study_hash, meta.run_id, labels.simulator or
             meta.simulator, labels.simulator_version or meta.simulator_version,
             meta.criterion, limit_hz, n, int(violation.sum()),
             int(len(np.unique(hour[violation]))),
             float(np.min(labels.nadir_hz[conv])) if conv.any() else None,
             int((~conv).sum()), meta.wall_s, meta.seed])
        insert_columns(con, "validation_checks", {
            "validation_key": key, "hour": hour.astype(np.int64),
            "tripped": points.tripped.astype(np.int64), "lost_mw": lost,
            "nadir_hz": labels.nadir_hz, "margin_hz": margin, "violation": violation,
            "converged": conv.astype(bool)})
        con.execute("UPDATE validation_checks SET violation = NULL WHERE validation_key = ? "
                    "AND NOT converged", [key])


def read_validation_checks(con: duckdb.DuckDBPyConnection, key: str
                           ) -> tuple[str, dict[tuple[int, int], tuple[float, bool]]] | None:
    """``(simulator_version, {(hour, tripped): (nadir_hz, converged)})`` of a stored
    validation, or None."""
    row = con.execute("SELECT simulator_version FROM validations WHERE validation_key = ?",
                      [key]).fetchone()
    if row is None:
        return None
    r = con.execute("SELECT hour, tripped, nadir_hz, converged FROM validation_checks WHERE "
                    "validation_key = ?", [key]).fetchall()
    return row[0], {(int(h), int(g)): (float("nan") if n is None else float(n), bool(c))
                    for h, g, n, c in r}


def write_failure(store: Store, *, run_id: str, study_hash: str, stage: str, item: str,
                  key: str, plugin: str, error: str, below: Iterable[tuple[str, str]] = ()
                  ) -> None:
    """The failure row, the failed slot and the slots computed from it (``below``: skipped)
    in one transaction, keys cleared: no report ever shows an older result for an item
    whose latest attempt failed, nor one computed from its older result."""
    with store.transaction() as con:
        con.execute("INSERT INTO failures (run_id, study_hash, stage, item, key, plugin, error) "
                    "VALUES (?,?,?,?,?,?,?)", [run_id, study_hash, stage, item, key, plugin,
                                                error])
        mark(con, study_hash, SLOT_STAGE[stage], item, "failed", run_id, plugin=plugin,
             error=error)
        mark_skipped(con, study_hash, below, run_id, f"{stage} {item!r} failed")


def mark_unneeded(con: duckdb.DuckDBPyConnection, study_hash: str,
                  slots: Iterable[tuple[str, str]], run_id: str, reason: str) -> None:
    """Closed-loop rounds after the loop stopped: no result, and none missing."""
    for stage, item in sorted(slots):
        mark(con, study_hash, stage, item, "unneeded", run_id, error=reason)


def mark_skipped(con: duckdb.DuckDBPyConnection, study_hash: str,
                 slots: Iterable[tuple[str, str]], run_id: str, reason: str) -> None:
    for stage, item in sorted(slots):
        mark(con, study_hash, stage, item, "skipped", run_id, error=reason)


# -- simulator fidelity --------------------------------------------------------------------

def fidelity_stats(nadir_hz: np.ndarray, reference_hz: np.ndarray, ok: np.ndarray
                   ) -> dict[str, float | None]:
    """MAE, bias (simulator - reference), max |error| and correlation over points both
    simulators converged on."""
    if not ok.any():
        return {"mae_hz": None, "bias_hz": None, "max_abs_err_hz": None, "corr": None}
    err = nadir_hz[ok] - reference_hz[ok]
    corr = float(np.corrcoef(nadir_hz[ok], reference_hz[ok])[0, 1]) if ok.sum() > 2 else None
    return {"mae_hz": float(np.mean(np.abs(err))), "bias_hz": float(np.mean(err)),
            "max_abs_err_hz": float(np.max(np.abs(err))), "corr": corr}


def write_fidelity(store: Store, *, key: str, meta: FidelityMeta, sample_idx: np.ndarray,
                   labels: Labels, reference: Labels, study_hash: str, item: str,
                   replace: bool = False) -> None:
    ok = labels.converged & reference.converged
    stats = fidelity_stats(labels.nadir_hz, reference.nadir_hz, ok)
    with _new_item(store, "fidelity", "fidelity", key, study_hash, item, meta,
                   replace) as con:
        if con is None:  # stored already (another study): just linked
            return
        con.execute(
            "INSERT INTO fidelity (fidelity_key, dataset_key, study_hash, run_id, reference, "
            "reference_version, simulator, simulator_version, n_points, n_both_converged, "
            "mae_hz, bias_hz, max_abs_err_hz, corr, wall_s, seed) VALUES "
            "(?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            [key, meta.dataset_key, study_hash, meta.run_id, reference.simulator,
             reference.simulator_version, labels.simulator or meta.simulator,
             labels.simulator_version or meta.simulator_version, int(len(sample_idx)),
             int(ok.sum()), stats["mae_hz"], stats["bias_hz"], stats["max_abs_err_hz"],
             stats["corr"], meta.wall_s, meta.seed])
        insert_columns(con, "fidelity_points", {
            "fidelity_key": key, "sample_idx": sample_idx.astype(np.int64),
            "nadir_hz": labels.nadir_hz, "reference_nadir_hz": reference.nadir_hz,
            "converged": labels.converged.astype(bool)})


# -- closed-loop rounds --------------------------------------------------------------------

def write_loop_round(store: Store, *, key: str, meta: LoopRoundMeta, hour: np.ndarray,
                     kind: np.ndarray, points: OperatingPoints, labels: Labels,
                     prev_predicted: np.ndarray | None, study_hash: str, item: str,
                     checks: Sequence[tuple[str, str, Labels]] = (),
                     fixes: Sequence[Any] = (), replace: bool = False) -> None:
    """A round's check of the previous schedule and its added points (none when converged).
    ``checks``: ``(simulator, version, labels)`` of the other check simulators on the
    schedule's trips (the first ``meta.n_checks`` points); ``fixes``: the
    :class:`fscuc.redispatch.HourFix` of each hour redispatched."""
    from fscuc.loop import KINDS

    n = len(points)
    with _new_item(store, "loop_rounds", "loop", key, study_hash, item, meta,
                   replace) as con:
        if con is None:
            return
        con.execute(
            "INSERT INTO loop_rounds (loop_key, study_hash, run_id, case_name, round, "
            "parent_solve_key, prev_model_key, simulator, simulator_version, params, n_checks,"
            " violation_hours, unchecked_hours, converged, n_hours_of_interest, n_points, "
            "prev_mae_hz, prev_bias_hz, wall_s, seed, check_simulators, pinned_hours) VALUES "
            "(?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            [key, study_hash, meta.run_id, meta.case_name, meta.round,
             meta.parent_solve_key, meta.prev_model_key,
             labels.simulator or meta.simulator,
             labels.simulator_version or meta.simulator_version, _json(meta.params),
             meta.n_checks, meta.violation_hours, meta.unchecked_hours,
             meta.converged, meta.n_hours_of_interest, n, meta.prev_mae_hz,
             meta.prev_bias_hz, meta.wall_s, meta.seed,
             list(meta.check_simulators) or None, meta.pinned_hours])
        for f in fixes:
            con.execute("INSERT INTO loop_pins VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                        [key, f.hour, f.status, _finite(f.start_nadir_hz),
                         _finite(f.nadir_hz), f.cost_delta, f.iterations, f.simulations,
                         list(f.commitment) or None, list(f.dispatch_mw) or None,
                         list(f.wind_mw) or None])
        if n == 0:
            return
        for name, version, lab in checks:
            m = len(lab.nadir_hz)
            insert_columns(con, "loop_checks", {
                "loop_key": key, "simulator": name, "simulator_version": version,
                "sample_idx": np.arange(m, dtype=np.int64), "hour": hour[:m].astype(np.int64),
                "tripped": points.tripped[:m].astype(np.int64), "nadir_hz": lab.nadir_hz,
                "converged": np.asarray(lab.converged, dtype=bool)})
        insert_columns(con, "loop_points", {
            "loop_key": key, "sample_idx": np.arange(n, dtype=np.int64),
            "hour": hour.astype(np.int64),
            "kind": np.asarray(KINDS, dtype=object)[kind].astype(str),
            "commitment": points.commitment.astype(np.int8), "dispatch_mw": points.dispatch_mw,
            "wind_mw": points.wind_mw, "load_mw": points.load_mw,
            "tripped": points.tripped.astype(np.int64),
            "lost_mw": points.dispatch_mw[np.arange(n), points.tripped],
            "nadir_hz": labels.nadir_hz, "converged": labels.converged.astype(bool),
            "prev_predicted_hz": (np.full(n, np.nan) if prev_predicted is None
                                  else np.asarray(prev_predicted, dtype=float))})


def read_loop_checks(con: duckdb.DuckDBPyConnection, key: str
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(hour, nadir_hz, converged, prev_predicted_hz)`` of a stored round's check of its
    schedule (its ``schedule`` points, every trip the criterion secures, unconverged kept),
    trip by trip the worst of its check simulators (:func:`fscuc.loop.worst_labels`)."""
    r = con.execute("SELECT hour, nadir_hz, converged, prev_predicted_hz FROM loop_points "
                    "WHERE loop_key = ? AND kind = 'schedule' ORDER BY sample_idx",
                    [key]).fetchnumpy()
    from fscuc.loop import worst_of

    nadirs, conv = [np.asarray(r["nadir_hz"], dtype=float)], [np.asarray(r["converged"])]
    for (sim,) in con.execute("SELECT DISTINCT simulator FROM loop_checks WHERE loop_key = ? "
                              "ORDER BY simulator", [key]).fetchall():
        o = con.execute("SELECT nadir_hz, converged FROM loop_checks WHERE loop_key = ? AND "
                        "simulator = ? ORDER BY sample_idx", [key, sim]).fetchnumpy()
        nadirs.append(np.asarray(o["nadir_hz"], dtype=float))
        conv.append(np.asarray(o["converged"]))
    nadir, ok = worst_of(nadirs, conv)
    return (np.asarray(r["hour"], dtype=np.int64), nadir, ok,
            np.asarray(r["prev_predicted_hz"], dtype=float))


def read_loop_pins(con: duckdb.DuckDBPyConnection, key: str) -> list[dict[str, Any]]:
    """The ``[uc] pinned`` entries of a stored round's secure redispatched hours."""
    rows = con.execute("SELECT hour, commitment, dispatch_mw, wind_mw FROM loop_pins "
                       "WHERE loop_key = ? AND status = 'secure' ORDER BY hour",
                       [key]).fetchall()
    return [{"hour": int(h), "commitment": [int(x) for x in u],
             "dispatch_mw": [float(x) for x in p], "wind_mw": [float(x) for x in w],
             "shed_mw": 0.0} for h, u, p, w in rows]


def read_loop_round(con: duckdb.DuckDBPyConnection, key: str
                    ) -> tuple[dict[str, Any], OperatingPoints, np.ndarray, np.ndarray]:
    """``(row, points, nadir_hz, converged)`` of a stored round (points ordered as added)."""
    cur = con.execute("SELECT * FROM loop_rounds WHERE loop_key = ?", [key])
    cols = [d[0] for d in cur.description]
    row = dict(zip(cols, cur.fetchone()))
    r = con.execute("SELECT * FROM loop_points WHERE loop_key = ? ORDER BY sample_idx",
                    [key]).fetchnumpy()
    n = len(r["sample_idx"])
    if n == 0:
        g = 0
        empty = OperatingPoints(np.zeros((0, g), np.int8), np.zeros((0, g)), np.zeros((0, g)),
                                np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64))
        return row, empty, np.zeros(0), np.zeros(0, bool)
    points = OperatingPoints(
        commitment=_stack(r["commitment"], np.int8), dispatch_mw=_stack(r["dispatch_mw"], float),
        wind_mw=_stack(r["wind_mw"], float), load_mw=np.asarray(r["load_mw"], dtype=float),
        tripped=np.asarray(r["tripped"], dtype=np.int64),
        group=np.asarray(r["hour"], dtype=np.int64))
    return (row, points, np.asarray(r["nadir_hz"], dtype=float),
            np.asarray(r["converged"], dtype=bool))

"""The runner: dataset → train → solve → validate, each result keyed by what it depends on.

Every stored item has a content key: the hash of exactly the study sections, plugin names and
versions, and seed it depends on.  A rerun looks each key up and recomputes only what is
missing, so editing the ``[uc]`` section re-solves without re-simulating or re-training.
Only this process writes the store, one short transaction per item; executors hand results
back here.  A failing item is recorded in ``failures`` and the study goes on.
"""
from __future__ import annotations

import dataclasses
import functools
import time
import traceback
import uuid
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

import fscuc
from fscuc import blame, interrupt, isolate
from fscuc.checks import PluginOutputError, check_labels, check_model, check_solution
from fscuc.errors import FscucError, PluginError, closest
from fscuc.plugins import Registry
from fscuc.protocols import Progress
from fscuc.store import Store
from fscuc.store import records
from fscuc.study import ComponentRef, Study, content_hash, unique_labels
from fscuc.system.features import features, largest_unit
from fscuc.types import Day, Labels, OperatingPoints, Solution, System, TrainedModel

# -- keys ----------------------------------------------------------------------------------


def system_hash(system: System) -> str:
    d = asdict(system)
    d.pop("source", None)
    return content_hash(d)


def derive_seed(*parts: Any) -> int:
    """A task seed from its content, so results do not depend on execution order."""
    return int(content_hash(list(parts))[:8], 16)


def _ref(registry: Registry, kind: str, ref) -> dict[str, Any]:
    return {"name": ref.name, "version": registry.entry(kind, ref.name).version,
            "params": ref.params}


def dataset_key(study: Study, registry: Registry) -> str:
    return content_hash({"stage": "dataset", "system": system_hash(study.system),
                         "samples": study.samples, "sampler": study.sampler,
                         "contingencies": study.contingencies,
                         "simulator": _ref(registry, "simulator", study.simulator),
                         "seed": study.seed})


def model_key(study: Study, registry: Registry, ds_key: str, spec) -> str:
    return content_hash({"stage": "model", "dataset": ds_key, "split": study.split,
                         "limit_hz": study.limit_hz, "seed": study.seed,
                         "predictor": _ref(registry, "predictor", spec.predictor),
                         "loss": _ref(registry, "loss", spec.loss) if spec.loss else None,
                         "feature_set": spec.feature_set, "margin": spec.margin})


def solve_key(study: Study, registry: Registry, case, m_key: str | None,
              backoff_loops: list[str] | None = None) -> str:
    """``backoff_loops``: a closed-loop round with ``backoff``: the rounds whose checks set
    its per-hour bounds (left out otherwise, so other solves keep their keys)."""
    doc = {"stage": "solve", "system": system_hash(study.system), "day": study.day,
           "uc": case.uc, "model": m_key, "backend": _ref(registry, "backend", case.backend),
           "limit_hz": study.limit_hz}
    if backoff_loops:
        doc["backoff_loops"] = backoff_loops
    return content_hash(doc)


def fidelity_key(registry: Registry, ds_key: str, sim, n_points: int, seed: int) -> str:
    return content_hash({"stage": "fidelity", "dataset": ds_key, "n_points": n_points,
                         "simulator": _ref(registry, "simulator", sim), "seed": seed})


def validation_key(registry: Registry, s_key: str, sim, criterion: str, limit_hz: float,
                   tie_mw: float) -> str:
    # near-tie trips (largest-unit only): the trips simulated depend on tie_mw
    return content_hash({"stage": "validation", "solve": s_key, "criterion": criterion,
                         "simulator": _ref(registry, "simulator", sim), "limit_hz": limit_hz,
                         "tie_mw": tie_mw if criterion == "largest-unit" else None})


def loop_key(registry: Registry, case, parent_solve_key: str, round_: int, criterion: str,
             tie_mw: float, limit_hz: float, seed: int) -> str:
    """A closed-loop round's points: computed from the previous round's schedule (its solve
    key) by the loop's settings; ``rounds`` is not among them, so a longer loop reuses the
    rounds it shares with a shorter one."""
    cl = case.closed_loop
    sim = ComponentRef(**cl["simulator"])
    params = {k: cl[k] for k in ("neighbours", "band_hz", "commitment_share")}
    if cl.get("backoff"):  # only when set: loops without it keep their keys
        params["backoff_step_hz"] = cl["backoff_step_hz"]
    if cl.get("target_margin_hz"):
        params["target_margin_hz"] = cl["target_margin_hz"]
    if cl.get("pin"):  # only when set
        params["pin"] = True
        params["pin_units"] = cl["pin_units"]
    if cl.get("check_simulators"):  # only when some: loops checked by their own keep keys
        params["check_simulators"] = [_ref(registry, "simulator", ComponentRef(**c))
                                      for c in cl["check_simulators"]]
    return content_hash({"stage": "loop", "solve": parent_solve_key, "round": round_,
                         "params": params,
                         "simulator": _ref(registry, "simulator", sim), "criterion": criterion,
                         "tie_mw": tie_mw if criterion == "largest-unit" else None,
                         "limit_hz": limit_hz, "seed": seed})


def round_model_key(base_model_key: str, loop_keys: list[str], weight: int,
                    margin: dict | None) -> str:
    """The predictor retrained on its dataset plus every round's points so far (and its
    margin recalibrated on those points, with ``[closed_loop] margin``)."""
    return content_hash({"stage": "model", "base": base_model_key, "loops": loop_keys,
                         "weight": weight, "margin": margin})


def round_item(case_name: str, round_: int) -> str:
    """The study item of a case's closed-loop round (round 0 is the case itself)."""
    return case_name if round_ == 0 else f"{case_name}#{round_}"


# -- the study's slots ----------------------------------------------------------------------

Slot = tuple[str, str]  # (stage, item) of ``study_items``

#: ``--recompute`` stage names (the runner's) and the ``study_items`` stage of each.
RECOMPUTE_STAGES = {k: v for k, v in records.SLOT_STAGE.items() if k != "fidelity"}


@dataclass
class Plan:
    """Every slot of a study with the key it expects, and which slots take another's result
    as input: computable up front, since keys are hashes of inputs, not of results."""
    keys: dict[Slot, str]
    downstream: dict[Slot, list[Slot]]

    def closure(self, slots: Iterable[Slot]) -> set[Slot]:
        """The slots and everything computed from them."""
        out: set[Slot] = set()
        todo = list(slots)
        while todo:
            slot = todo.pop()
            if slot not in out:
                out.add(slot)
                todo += self.downstream.get(slot, [])
        return out

    def add(self, slot: Slot, key: str, upstream: Slot | None) -> None:
        self.keys[slot] = key
        if upstream is not None:
            self.downstream.setdefault(upstream, []).append(slot)


def _fidelity_simulators(s: Study) -> list[tuple[Any, str]]:
    """Validation simulators other than the dataset's: their fidelity items."""
    if not s.validation_enabled or s.fidelity_points <= 0:
        return []
    return [(v, label) for v, label in zip(s.validation_simulators, s.validation_labels)
            if (v.name, v.params) != (s.simulator.name, s.simulator.params)]


def plan(s: Study, registry: Registry) -> Plan:
    """The slots of ``s`` in study order (the report's order), each with its key."""
    p = Plan({}, {})
    ds = ("dataset", "dataset")
    ds_key = dataset_key(s, registry)
    p.add(ds, ds_key, None)
    m_keys = {spec.name: model_key(s, registry, ds_key, spec) for spec in s.predictors}
    for name, key in m_keys.items():
        p.add(("model", name), key, ds)
    sims = list(zip(s.validation_simulators, s.validation_labels)) if s.validation_enabled \
        else []
    for case in s.cases:
        s_key = solve_key(s, registry, case, m_keys.get(case.predictor))
        crit = case.uc.get("criterion", "largest-unit")
        p.add(("solve", case.name), s_key, ("model", case.predictor) if case.predictor else None)
        for sim, label in sims:
            p.add(("validation", f"{case.name}@{label}"),
                  validation_key(registry, s_key, sim, crit, s.limit_hz, s.tie_mw),
                  ("solve", case.name))
        loops: list[str] = []
        for r in range(1, case.rounds + 1):  # the closed loop: a chain of rounds
            item, prev = round_item(case.name, r), round_item(case.name, r - 1)
            loops.append(loop_key(registry, case, s_key, r, crit, s.tie_mw, s.limit_hz, s.seed))
            p.add(("loop", item), loops[-1], ("solve", prev))
            cl = case.closed_loop
            # without retraining every round keeps the case's model (its bounds move instead)
            m_key = round_model_key(m_keys[case.predictor], list(loops), cl["weight"],
                                    cl["margin"]) if cl["retrain"] else m_keys[case.predictor]
            p.add(("model", item), m_key, ("loop", item))
            s_key = solve_key(s, registry, case, m_key,
                              list(loops) if cl["backoff"] or cl["pin"] else None)
            p.add(("solve", item), s_key, ("model", item))
            for sim, label in sims:
                p.add(("validation", f"{item}@{label}"),
                      validation_key(registry, s_key, sim, crit, s.limit_hz, s.tie_mw),
                      ("solve", item))
    for sim, label in _fidelity_simulators(s):
        p.add(("fidelity", f"dataset@{label}"),
              fidelity_key(registry, ds_key, sim, s.fidelity_points, s.seed), ds)
    return p


def recompute_slots(p: Plan, specs: Iterable[str]) -> set[Slot]:
    """The slots ``--recompute STAGE[:ITEM]`` names (not yet what depends on them), or a
    one-line FscucError naming the allowed stages or items."""
    out: set[Slot] = set()
    for spec in specs:
        stage, sep, item = spec.partition(":")
        if stage not in RECOMPUTE_STAGES:
            where = f" in {spec!r}" if sep else ""
            raise FscucError(f"unknown stage {stage!r}{where}; "
                             f"{closest(stage, RECOMPUTE_STAGES)}")
        names = [it for st, it in p.keys if st == RECOMPUTE_STAGES[stage]]
        if not names:
            raise FscucError(f"{spec!r}: the study has no {stage} items")
        if sep and item not in names:
            raise FscucError(f"{spec!r}: no {stage} item {item!r} in the study; "
                             f"{closest(item, names)}")
        out |= {(RECOMPUTE_STAGES[stage], it) for it in names if not sep or it == item}
    return out


# -- worker-side task functions (picklable; they never touch the store) ---------------------

@dataclass(frozen=True)
class RegistrySpec:
    """How another process rebuilds a study's registry: picklable, and the key of that
    process's cache (:func:`_rebuilt`).  ``extra_modules``: the in-process plugins that are
    importable modules, ``(name, module)`` in registration order."""
    entry_points: bool = True
    extra_modules: tuple[tuple[str, str], ...] = ()

    def load(self) -> Registry:
        return _rebuilt(self)


def _build(spec: RegistrySpec) -> Registry:
    import importlib

    from fscuc.plugins import load_registry

    return load_registry(entry_points=spec.entry_points,
                         extra={n: importlib.import_module(m) for n, m in spec.extra_modules})


#: Once per process and spec: a pool or cluster worker runs many tasks.
_rebuilt = functools.lru_cache(maxsize=8)(_build)


def _components(registry: Registry, plugin: str) -> set[tuple[str, str, str]]:
    return {(kind, name, e.version) for kind, table in registry.entries.items()
            for name, e in table.items() if e.plugin.name == plugin}


def _why_local(registry: Registry, info) -> str | None:
    """Why no other process can rebuild in-process plugin ``info`` (None: its module, loaded
    again, registers the same components)."""
    what = f"in-process plugin {info.name!r}"
    if not info.module or info.module == "__main__":
        return f"{what} is defined in __main__, which another process cannot import"
    try:
        # uncached: the module as it is now (a notebook may have reloaded it)
        again = _components(_build(RegistrySpec(False, ((info.name, info.module),))),
                            info.name)
    except Exception as exc:
        return f"{what}: its module {info.module} does not load again ({exc})"
    if again != _components(registry, info.name):
        return f"{what} is an object, not an importable module ({info.module} does not " \
               f"register its components)"
    return None


class TaskRegistry:
    """The registry a task looks its plugins up in.  In this process it is the study's own;
    pickled (to a pool or cluster worker, or an isolated solve's child) only its spec
    travels, and the receiving process rebuilds the registry from it.  ``local``: the
    components of in-process plugins no other process can load, with why."""

    def __init__(self, spec: RegistrySpec, registry: Registry | None = None,
                 local: dict[tuple[str, str], str] | None = None):
        self.spec, self._registry, self.local = spec, registry, dict(local or {})

    def __reduce__(self):  # the live registry (modules, plugin objects) stays here
        return (TaskRegistry, (self.spec, None, self.local))

    @classmethod
    def of(cls, registry: Registry) -> TaskRegistry:
        modules, local = [], {}
        for info in registry.plugins:
            if info.origin != "in-process" or not info.ok:
                continue
            why = _why_local(registry, info)
            if why is None:
                modules.append((info.name, info.module))
            else:
                local.update({(kind, name): why for kind, name, _ in
                              _components(registry, info.name)})
        entry_points = any(p.origin != "in-process" for p in registry.plugins)
        return cls(RegistrySpec(entry_points, tuple(modules)), registry, local)

    @property
    def registry(self) -> Registry:
        return self._registry if self._registry is not None else self.spec.load()

    def unportable(self, kind: str, name: str) -> str | None:
        """Why component ``name`` cannot run in another process (None: it can)."""
        return self.local.get((kind, name))

    def entry(self, kind: str, name: str):
        why = self.unportable(kind, name)
        if why is not None and self._registry is None:
            raise FscucError(f"{kind} {name!r} cannot run in a worker process: {why}; run "
                             f"it in-process (jobs = 1, local executor)")
        return self.registry.entry(kind, name)

    def get(self, kind: str, name: str):
        return self.entry(kind, name).component

    def call(self, kind: str, name: str, during: str, fn, *args, **kwargs):
        """``fn(*args, **kwargs)`` of component ``name``: an exception from the plugin's code
        becomes a PluginError naming the plugin, its file and line.  Made here, in the
        worker: a traceback does not cross a process boundary, its message does."""
        return blame.call(self.registry, kind, name, during, fn, *args, **kwargs)


#: Tasks built without a registry (tests, benchmarks): the installed plugins.
ENTRY_POINTS = TaskRegistry(RegistrySpec())


def _task_registry(task: dict) -> TaskRegistry:
    return task.get("registry") or ENTRY_POINTS


class _BlamedBackend:
    """A backend whose own methods blame it for their exceptions (the MILP code around them
    is fscuc's, its errors stay fscuc's)."""

    def __init__(self, registry: TaskRegistry, name: str):
        self._registry, self._backend = registry, registry.get("backend", name)

    def __getattr__(self, attr):
        value = getattr(self._backend, attr)
        if attr.startswith("_") or not callable(value):
            return value
        name = self._backend.name

        def blamed(*args, **kwargs):
            return self._registry.call("backend", name, attr, value, *args, **kwargs)
        return blamed


def simulate_task(task: tuple) -> Labels:
    """``(simulator, params, system, points[, registry])``: a batch of points simulated."""
    name, params, system, points = task[:4]
    reg = task[4] if len(task) > 4 else ENTRY_POINTS
    sim = reg.get("simulator", name)
    labels = reg.call("simulator", name, "simulate", sim.simulate, system, points, params)
    return check_labels(labels, len(points), name)


def train_task(task: dict) -> tuple[TrainedModel, dict[str, dict[str, float]]]:
    """Fit one predictor, apply its margin, and compute its metrics on every split."""
    from fscuc.margins import apply_margin
    from fscuc.metrics import model_metrics

    reg = _task_registry(task)
    x, y, splits = task["x"], task["y"], task["splits"]
    loss = task["loss"]
    loss_fn = reg.call("loss", loss.name, "make", reg.get("loss", loss.name).make,
                       loss.params) if loss else None
    progress = task.get("progress") or (lambda *a, **k: None)
    tr, va, cal = splits["train"], splits["val"], splits["calibration"]
    t0 = time.perf_counter()
    pname = task["predictor"].name
    model = reg.call("predictor", pname, "fit", reg.get("predictor", pname).fit,
                     x[tr], y[tr], x[va], y[va], params=task["predictor"].params,
                     loss=loss_fn, limit_hz=task["limit_hz"], system=task["system"],
                     seed=task["seed"], progress=progress)
    check_model(model, x.shape[1], task["predictor"].name)
    model.info.setdefault("train_s", time.perf_counter() - t0)
    model.feature_set = task["feature_set"]
    apply_margin(model, task["margin"], task["limit_hz"], x[cal], y[cal])
    metrics = {name: {"n": len(idx), **model_metrics(model, x[idx], y[idx], task["limit_hz"])}
               for name, idx in splits.items() if len(idx)}
    return model, metrics


def _solve_here(task: dict, progress) -> Solution:
    from fscuc.milp.solve import solve_uc

    backend = _BlamedBackend(_task_registry(task), task["backend"])
    return solve_uc(task["system"], task["day"], task["model"], task["uc"], backend,
                    progress=progress)


def solve_task(task: dict):
    """One UC solve, in a child process when the backend can be loaded there (an entry-point
    plugin or an importable in-process module): a native solver crash is then retried once in
    a fresh process, and a second one becomes a stored ``error`` status while the study goes
    on (see :mod:`fscuc.isolate`)."""
    from fscuc.milp.record import failed_solution
    from fscuc.milp.settings import check_uc_settings

    progress = task.get("progress") or (lambda *a, **k: None)
    name = task["backend"]
    unportable = _task_registry(task).unportable("backend", name)
    if not task.get("isolate", True) or unportable or not isolate.can_isolate():
        sol = _solve_here(task, progress)
    else:
        limit = check_uc_settings(task["uc"])["time_limit_s"]
        t0 = time.perf_counter()

        def attempt():
            try:
                return isolate.call(_solve_here,
                                    {k: v for k, v in task.items() if k != "progress"},
                                    progress=progress, timeout_s=3.0 * limit + 300.0,
                                    what=f"the {name} solve process"), None
            except isolate.ChildDied as exc:
                return failed_solution("error", str(exc), time.perf_counter() - t0,
                                       info={"isolated": True}), exc

        sol, died = attempt()
        if died is not None and died.crashed:
            # the bundled CBC aborted twice in session 14 ("double free or corruption"),
            # once in the README's main job: the same solve again, in a fresh process
            sol, _ = attempt()
            sol.info["retried_after_crash"] = str(died)
    return check_solution(sol, task["day"].hours, task["system"].units.count, name)


def _take(points: OperatingPoints, idx: np.ndarray) -> OperatingPoints:
    return OperatingPoints(points.commitment[idx], points.dispatch_mw[idx], points.wind_mw[idx],
                           points.load_mw[idx], points.tripped[idx],
                           None if points.group is None else points.group[idx])


def _concat_labels(parts: list[Labels], order: list[np.ndarray], n: int) -> Labels:
    out = {}
    for fld in ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s", "nadir_bus",
                "converged", "wall_s"):
        first = getattr(parts[0], fld)
        arr = np.empty(n, dtype=np.asarray(first).dtype)
        for lab, idx in zip(parts, order):
            arr[idx] = getattr(lab, fld)
        out[fld] = arr
    return Labels(**out, simulator=parts[0].simulator, simulator_version=parts[0].simulator_version)


# -- the runner ----------------------------------------------------------------------------


@dataclass
class RunOptions:
    jobs: int = 1
    executor: str = "local"
    executor_params: dict[str, Any] = field(default_factory=dict)
    #: ``STAGE[:ITEM]`` specs to recompute even though stored (see :func:`recompute_slots`)
    recompute: tuple[str, ...] = ()


@dataclass
class RunSummary:
    run_id: str
    study_hash: str
    computed: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    wall_s: float = 0.0


class Runner:
    def __init__(self, study: Study, registry: Registry, store: Store, ui, options: RunOptions):
        self.study, self.registry, self.store, self.ui = study, registry, store, ui
        self.options = options
        self.executor = registry.get("executor", options.executor)
        self.summary = RunSummary(run_id=uuid.uuid4().hex[:12], study_hash=study.hash)
        self.plan = plan(study, registry)
        # What every task carries to find its plugins, in this process or another.
        self.tasks_registry = TaskRegistry.of(registry)
        # What --recompute names and everything computed from it: their inputs are new even
        # where their keys are not.
        self.force = self.plan.closure(recompute_slots(self.plan, options.recompute))
        self._ds_key: str | None = None  # the dataset stage's result, for coverage
        self._datasets: dict[str, tuple[OperatingPoints, Labels]] = {}
        self._models: dict[str, TrainedModel] = {}

    # -- bookkeeping ---------------------------------------------------------------------
    def _start(self, argv: str) -> None:
        s = self.study
        records.start_run(
            self.store, study=records.StudyMeta(study_hash=s.hash, name=s.name, path=str(s.path),
                                                toml=s.text, seed=s.seed, limit_hz=s.limit_hz),
            run=records.RunMeta(run_id=self.summary.run_id, study_hash=s.hash,
                                fscuc_version=fscuc.__version__,
                                plugin_versions=self.registry.versions(), argv=argv),
            expected=self.plan.keys)

    def finish(self, status: str) -> None:
        sm = self.summary
        records.finish_run(self.store, run_id=sm.run_id, status=status, computed=sm.computed,
                           reused=sm.reused, failed=sm.failed)

    def _fail(self, stage: str, item: str, key: str, plugin: str, exc: BaseException) -> None:
        if interrupt.requested():  # the signal's aftermath (fscuc.interrupt), not a failure
            raise KeyboardInterrupt from (exc if isinstance(exc, BaseException) else None)
        # A PluginError's message names the plugin and its file and line already.
        text = str(exc) if isinstance(exc, PluginError) else f"{type(exc).__name__}: {exc}"
        text = text.splitlines()[0][:500]
        self.summary.failed.append(f"{stage}:{item}")
        slot = (records.SLOT_STAGE[stage], item)
        records.write_failure(self.store, run_id=self.summary.run_id,
                              study_hash=self.study.hash, stage=stage, item=item, key=key,
                              plugin=plugin, error=text,
                              below=self.plan.closure([slot]) - {slot})
        self.ui.warn(f"{stage} {item!r} failed in plugin {plugin!r}: {text}")
        if self.ui.debug or blame.debug_enabled():
            traceback.print_exception(getattr(exc, "original", None) or exc)

    def _skip(self, slot: Slot, reason: str) -> None:
        """The slot and what is computed from it hold no result (an input is missing), even
        where their keys did not change: what they hold was computed from another input."""
        with self.store.transaction() as con:
            records.mark_skipped(con, self.study.hash, self.plan.closure([slot]),
                                 self.summary.run_id, reason)

    def _replace(self, stage: str, item: str) -> bool:
        """Whether ``--recompute`` asked for this slot: its stored rows are replaced."""
        return (stage, item) in self.force

    def _have(self, table: str, key: str, stage: str, item: str) -> bool:
        if self._replace(stage, item):
            return False
        with self.store.transaction() as con:
            if records.exists(con, table, key):
                records.link(con, self.study.hash, stage, item, key, self.summary.run_id)
                self.summary.reused.append(f"{stage}:{item}")
                return True
        return False

    @functools.cached_property
    def day(self) -> Day:
        """The study's 24-h UC day (every solve, validation and closed-loop round's)."""
        from fscuc.system.day import make_day

        return make_day(self.study.system, self.study.day)

    def _in_process(self) -> bool:
        return self.options.jobs <= 1 and self.options.executor == "local"

    def _dispatch(self, fn, tasks: list[dict], labels: list[str]):
        """Run tasks through the executor, yielding ``(index, result_or_exception)``.

        In-process runs get a live progress bar per task (epochs, incumbent and gap); tasks
        sent to workers report completion only.
        """
        if not tasks:
            return
        if self._in_process():
            for i, (task, label) in enumerate(zip(tasks, labels)):
                with self.ui.task(label, total=None) as advance:
                    task["progress"] = self.ui.progress_fn(advance)
                    try:
                        res = fn(task)
                    except (KeyboardInterrupt, SystemExit):
                        raise
                    except Exception as exc:
                        res = exc
                    task.pop("progress", None)
                yield i, res
            return
        with self.ui.task(f"{labels[0].split()[0]} {len(tasks)} item(s) on "
                          f"{self.options.executor}", total=len(tasks)) as advance:
            for i, res in self._map(fn, tasks, self.options.jobs):
                advance(1)
                yield i, res

    def _map(self, fn, tasks: list, jobs: int):
        """The executor's ``map``; an exception of the executor itself (not of a task) is
        the executor plugin's error."""
        name, reg = self.options.executor, self.registry
        it = blame.call(reg, "executor", name, "map", self.executor.map, fn, tasks, jobs=jobs,
                     params=self.options.executor_params)
        while True:
            try:
                item = blame.call(reg, "executor", name, "map", next, it)
            except StopIteration:
                return
            yield item

    # -- stages --------------------------------------------------------------------------
    def run(self, argv: str = "") -> RunSummary:
        t0 = time.perf_counter()
        self._start(argv)
        ds = self.stage_dataset()
        self._ds_key = ds
        models = self.stage_train(ds) if ds else {}
        solves = self.stage_solve(models)
        self.stage_validate(solves)
        self.stage_loop(ds, solves)
        if ds:
            self.stage_fidelity(ds)
        self.summary.wall_s = time.perf_counter() - t0
        return self.summary

    def stage_dataset(self) -> str | None:
        s, reg = self.study, self.registry
        key = self.plan.keys[("dataset", "dataset")]
        if self._have("datasets", key, "dataset", "dataset"):
            return key
        from fscuc.system.sampler import check_points, expand_contingencies, \
            sample_operating_points

        t0 = time.perf_counter()
        try:
            points = sample_operating_points(s.system, s.samples, s.seed, s.sampler)
            points = expand_contingencies(points, s.contingencies)
            check_points(s.system, points)
            labels = self._simulate(s.simulator, points, "dataset", f"simulating {len(points)} "
                                    f"samples ({s.simulator.name})")
        except Exception as exc:
            if isinstance(exc, FscucError) and \
                    not isinstance(exc, (PluginOutputError, PluginError)):
                raise  # a configuration problem (missing extra, unreachable cluster): stop
            self._fail("dataset", "dataset", key, s.simulator.name, exc)
            return None
        meta = records.DatasetMeta(
            run_id=self.summary.run_id, system_hash=system_hash(s.system),
            system_name=s.system.name, simulator=s.simulator.name,
            simulator_version=reg.entry("simulator", s.simulator.name).version,
            simulator_params=s.simulator.params, sampler_params=s.sampler,
            contingencies=s.contingencies, seed=s.seed, wall_s=time.perf_counter() - t0,
            unit_names=s.system.units.name)
        records.write_dataset(self.store, key=key, meta=meta, points=points, labels=labels,
                              study_hash=s.hash, item="dataset",
                              replace=self._replace("dataset", "dataset"))
        self._datasets[key] = (points, labels)
        self.summary.computed.append("dataset:dataset")
        return key

    def _simulate(self, ref, points: OperatingPoints, stage: str, label: str, *,
                  transient: bool = False) -> Labels:
        n = len(points)
        jobs = max(1, self.options.jobs)
        n_chunks = 1 if jobs == 1 else min(n, jobs * 4)
        order = np.array_split(np.arange(n), n_chunks)
        tasks = [(ref.name, ref.params, self.study.system, _take(points, idx),
                  self.tasks_registry) for idx in order]
        parts: list[Labels | None] = [None] * len(tasks)
        with self.ui.task(label, total=n, transient=transient) as advance:
            for i, res in self._map(simulate_task, tasks, jobs):
                if isinstance(res, BaseException):
                    raise res
                parts[i] = res
                advance(len(order[i]))
        return _concat_labels(parts, order, n)

    def _dataset(self, key: str) -> tuple[OperatingPoints, Labels]:
        if key not in self._datasets:
            with self.store.transaction() as con:
                self._datasets[key] = records.read_dataset(con, key)
        return self._datasets[key]

    def split_indices(self, ds_key: str, points: OperatingPoints, ok: np.ndarray
                      ) -> dict[str, np.ndarray]:
        """Deterministic split by operating point (all trips of a point stay together)."""
        group = points.group if points.group is not None else np.arange(len(points))
        groups = np.unique(group[ok])
        rng = np.random.default_rng(derive_seed(ds_key, self.study.split, self.study.seed))
        perm = rng.permutation(groups)
        bounds = np.cumsum([0] + [round(f * len(perm)) for f in self.study.split.values()])
        bounds[-1] = len(perm)
        out = {}
        for (name, _), lo, hi in zip(self.study.split.items(), bounds[:-1], bounds[1:]):
            chosen = np.isin(group, perm[lo:hi]) & ok
            out[name] = np.flatnonzero(chosen)
        return out

    def stage_train(self, ds_key: str) -> dict[str, str]:
        s = self.study
        out: dict[str, str] = {}
        todo = []
        for spec in s.predictors:
            key = self.plan.keys[("model", spec.name)]
            out[spec.name] = key
            if not self._have("models", key, "model", spec.name):
                todo.append((spec.name, spec, key, None))
        for item in self._train(ds_key, todo, {}):
            out.pop(item)
        return out

    def _training_data(self, ds_key: str, spec, added: list[OperatingPoints],
                       added_y: list[np.ndarray], weight: int):
        """Features, labels and splits: the dataset's (split by operating point) and, in a
        closed loop, the rounds' added points in the training split (``weight`` times) and
        in a split of their own, ``added``."""
        s = self.study
        points, labels = self._dataset(ds_key)
        ok = labels.converged & np.isfinite(labels.nadir_hz)
        splits = self.split_indices(ds_key, points, ok)
        parts = [points] + list(added)
        xs = [features(pt.commitment, pt.dispatch_mw, pt.tripped, feature_set=spec.feature_set,
                       load_mw=pt.load_mw, wind_mw=pt.wind_mw, pmax_mw=s.system.units.pmax_mw)
              for pt in parts]
        x = np.concatenate(xs) if len(xs) > 1 else xs[0]
        y = np.concatenate([labels.nadir_hz] + list(added_y)) if added else labels.nadir_hz
        if added:
            n0 = len(points)
            idx = np.arange(n0, len(y))
            idx = idx[np.isfinite(y[idx])]
            splits = {**splits, "train": np.concatenate([splits["train"]] + [idx] * weight),
                      "added": idx}
        return x, y, splits

    def _train(self, ds_key: str, todo: list[tuple], added: dict[str, tuple]) -> list[str]:
        """Fit ``(item, spec, key, round)`` models; ``added[item]`` = the closed loop's
        ``(points, labels, weight)`` for a round's model.  Returns the items that failed."""
        s, reg = self.study, self.registry
        if not todo:
            return []
        tasks = []
        for item, spec, key, _ in todo:
            pts, ys, weight, margin = added.get(item, ([], [], 1, None))
            x, y, splits = self._training_data(ds_key, spec, pts, ys, weight)
            if margin:  # calibrated where the optimiser went (see fscuc.loop.KEYS)
                splits = {**splits, "calibration": splits["added"]}
            tasks.append({"predictor": spec.predictor, "loss": spec.loss, "x": x, "y": y,
                          "splits": splits, "limit_hz": s.limit_hz, "system": s.system,
                          "seed": derive_seed(key), "feature_set": spec.feature_set,
                          "margin": margin or spec.margin, "registry": self.tasks_registry})
        failed = []
        for i, res in self._dispatch(train_task, tasks,
                                     [f"training {item}" for item, *_ in todo]):
            item, spec, key, round_ = todo[i]
            if isinstance(res, BaseException):
                self._fail("train", item, key, spec.predictor.name, res)
                failed.append(item)
                continue
            model, metrics = res
            meta = records.ModelMeta(
                dataset_key=ds_key, run_id=self.summary.run_id,
                predictor_version=reg.entry("predictor", spec.predictor.name).version,
                loss=spec.loss.name if spec.loss else None,
                loss_version=reg.entry("loss", spec.loss.name).version if spec.loss else None,
                loss_params=spec.loss.params if spec.loss else {}, limit_hz=s.limit_hz,
                margin_kind=model.info.get("margin_kind", "none"), seed=derive_seed(key))
            if round_:
                model.info["closed_loop_round"] = round_
            records.write_model(self.store, key=key, meta=meta, model=model, metrics=metrics,
                                study_hash=s.hash, item=item,
                                replace=self._replace("model", item))
            self._models[key] = model
            self.summary.computed.append(f"model:{item}")
        return failed

    def _model(self, key: str) -> TrainedModel:
        if key not in self._models:
            with self.store.transaction() as con:
                self._models[key] = records.read_model(con, key)
        return self._models[key]

    def stage_solve(self, models: dict[str, str]) -> dict[str, tuple[str, Any]]:
        s = self.study
        out: dict[str, tuple[str, Any]] = {}
        todo = []
        for case in s.cases:
            if case.predictor is not None and case.predictor not in models:
                self.summary.failed.append(f"solve:{case.name}")
                self._skip(("solve", case.name), f"predictor {case.predictor!r} has no "
                                                 f"trained model")
                self.ui.warn(f"case {case.name!r} skipped: predictor {case.predictor!r} has no "
                             f"trained model (see failures)")
                continue
            m_key = models.get(case.predictor) if case.predictor else None
            key = self.plan.keys[("solve", case.name)]
            out[case.name] = (key, case)
            if not self._have("solves", key, "solve", case.name):
                todo.append((case.name, case, key, m_key))
        for item in self._solve(todo, {}):
            out.pop(item)
        return out

    def _solve(self, todo: list[tuple], added: dict[str, list[OperatingPoints]]) -> list[str]:
        """Solve ``(item, case, key, model_key)`` UCs; ``added[item]``: a round's closed-loop
        points (in its model's support, for coverage).  Returns the items that failed."""
        s, reg = self.study, self.registry
        day = self.day
        tasks = [{"system": s.system, "day": day, "uc": case.uc, "backend": case.backend.name,
                  "model": self._model(m_key) if m_key else None,
                  "registry": self.tasks_registry} for _, case, _, m_key in todo]
        labels = [f"solving {item} ({case.backend.name})" for item, case, _, _ in todo]
        failed = []
        for i, sol in self._dispatch(solve_task, tasks, labels):
            item, case, key, m_key = todo[i]
            if isinstance(sol, BaseException):
                self._fail("solve", item, key, case.backend.name, sol)
                failed.append(item)
                continue
            ke = (sol.commitment @ s.system.units.kinetic_energy_mws
                  if sol.commitment is not None else None)
            meta = records.SolveMeta(
                run_id=self.summary.run_id, model_key=m_key, backend=case.backend.name,
                backend_version=reg.entry("backend", case.backend.name).version,
                formulation=(sol.info or {}).get("formulation", case.uc.get("formulation")),
                criterion=case.uc.get("criterion"), settings=case.uc,
                # the seed is in the model's key; a solve without a model takes none
                seed=s.seed if m_key else None,
                coverage=self._coverage(m_key, case, sol, day, added.get(item, [])),
                not_isolated=self.tasks_registry.unportable("backend", case.backend.name))
            records.write_solve(self.store, key=key, meta=meta, sol=sol, day=day,
                                unit_names=s.system.units.name, kinetic_energy=ke,
                                study_hash=s.hash, item=item,
                                replace=self._replace("solve", item))
            self.summary.computed.append(f"solve:{item}")
            if sol.commitment is None:
                msg = sol.message if len(sol.message) < 200 else sol.message[:200] + " …"
                self.ui.warn(f"case {item!r}: {sol.status} ({msg})")
        return failed

    def _coverage(self, m_key: str | None, case, sol: Solution, day,
                  added: list[OperatingPoints]) -> float | None:
        """Share of the schedule's secured trips inside the model's training support
        (:mod:`fscuc.coverage`): the dataset's training split and a round's added points;
        None without a model or schedule."""
        from fscuc.coverage import schedule_features, support_share

        if m_key is None or sol.commitment is None or self._ds_key is None:
            return None
        points, labels = self._dataset(self._ds_key)
        ok = labels.converged & np.isfinite(labels.nadir_hz)
        train = self.split_indices(self._ds_key, points, ok)["train"]
        fs = self._model(m_key).feature_set
        s = self.study
        x = np.concatenate([features(pt.commitment, pt.dispatch_mw, pt.tripped, feature_set=fs,
                                     load_mw=pt.load_mw, wind_mw=pt.wind_mw,
                                     pmax_mw=s.system.units.pmax_mw)
                            for pt in [_take(points, train), *added]])
        wind = sol.wind_used_mw if sol.wind_used_mw is not None else day.wind_mw
        # the features the MILP secured (the hour's load, as the constraint reads it)
        q = schedule_features(fs, case.uc.get("criterion", "largest-unit"), sol.commitment,
                              sol.dispatch_mw, day.load_mw, wind, s.system.units.pmax_mw)
        return support_share(x, q)

    def stage_validate(self, solves: dict[str, tuple[str, Any]]) -> None:
        for case_name, (s_key, case) in solves.items():
            self._validate(case_name, s_key, case)

    def _validate(self, item_base: str, s_key: str, case) -> None:
        """Re-simulate a stored schedule with every validation simulator."""
        s, reg = self.study, self.registry
        if not s.validation_enabled:
            return
        from fscuc.closedloop import schedule_points

        day = self.day
        criterion = case.uc.get("criterion", "largest-unit")
        for sim, label in zip(s.validation_simulators, s.validation_labels):
            item = f"{item_base}@{label}"
            key = self.plan.keys[("validation", item)]
            if self._have("validations", key, "validation", item):
                continue
            with self.store.transaction() as con:
                sched = records.read_schedule(con, s_key)
            if sched is None:  # the solve's status says why (stored with it)
                self._skip(("validation", item), f"solve {item_base!r} stored no schedule")
                continue
            t0 = time.perf_counter()
            try:
                hour, points = schedule_points(s.system, day, *sched, criterion=criterion,
                                               tie_mw=s.tie_mw)
                labels = self._simulate(sim, points, "validate",
                                        f"re-simulating {item_base} ({sim.name})")
            except Exception as exc:
                self._fail("validate", item, key, sim.name, exc)
                continue
            meta = records.ValidationMeta(
                run_id=self.summary.run_id, solve_key=s_key, simulator=sim.name,
                simulator_version=reg.entry("simulator", sim.name).version,
                criterion=criterion, wall_s=time.perf_counter() - t0,
                seed=s.seed if case.predictor else None)  # its solve's seed
            records.write_validation(self.store, key=key, meta=meta, hour=hour,
                                     points=points, labels=labels, limit_hz=s.limit_hz,
                                     study_hash=s.hash, item=item,
                                     replace=self._replace("validation", item))
            self.summary.computed.append(f"validation:{item}")

    # -- the closed loop ------------------------------------------------------------------
    def stage_loop(self, ds_key: str | None, solves: dict[str, tuple[str, Any]]) -> None:
        """Every closed-loop case, round by round (each round's items batched over cases):
        re-simulate the previous schedule, stop when it has no violation, else add its trips
        and their neighbours to the training data, retrain, re-solve, validate."""
        s = self.study
        chains = {name: {"case": case, "solve": key, "points": [], "labels": [],
                         "backoff": np.asarray(case.uc.get("backoff_hz") or
                                               np.zeros(self.day.hours), dtype=float),
                         "pins": {p["hour"]: p for p in case.uc.get("pinned", [])},
                         "new_pins": False}
                  for name, (key, case) in solves.items() if case.rounds}
        if not chains or ds_key is None:
            return
        for r in range(1, max(c["case"].rounds for c in chains.values()) + 1):
            active = [n for n, c in chains.items() if c["case"].rounds >= r]
            models, solves_todo = [], []
            for name in active:
                chain = chains[name]
                case, item = chain["case"], round_item(name, r)
                got = self._loop_round(ds_key, case, r, chain["solve"])
                if got is None or got[0]["converged"]:
                    chains.pop(name)
                    if got is not None:
                        self._unneeded(case, r, got[0])
                    continue
                row, pts, y = got
                chain["points"].append(pts)
                chain["labels"].append(y)
                chain["new_pins"] = False
                if case.closed_loop["pin"]:  # hours redispatched by simulation, kept after
                    with self.store.transaction() as con:
                        found = records.read_loop_pins(con, row["loop_key"])
                    chain["new_pins"] = bool(found)
                    chain["pins"].update({p["hour"]: p for p in found})
                if case.closed_loop["backoff"]:  # a pinned hour's bound is its point's
                    nb = self._next_backoff(chain["backoff"], row, case.closed_loop)
                    pinned = sorted(chain["pins"])
                    nb[pinned] = chain["backoff"][pinned]
                    chain["backoff"] = nb
                key = self.plan.keys[("model", item)]
                if not self._have("models", key, "model", item):
                    models.append((item, s.predictor(case.predictor), key, r))
            added = {round_item(n, r): (chains[n]["points"], chains[n]["labels"],
                                        chains[n]["case"].closed_loop["weight"],
                                        chains[n]["case"].closed_loop["margin"])
                     for n in chains if chains[n]["case"].rounds >= r}
            for item in self._train(ds_key, models, added):
                chains.pop(item.split("#")[0])
            for name in [n for n in chains if chains[n]["case"].rounds >= r]:
                item, case = round_item(name, r), chains[name]["case"]
                key, prev = self.plan.keys[("solve", item)], chains[name]["solve"]
                chains[name]["solve"] = key
                if not self._have("solves", key, "solve", item):
                    case = self._round_uc(case, chains[name], prev)
                    solves_todo.append((item, case, key, self.plan.keys[("model", item)]))
            pts_of = {round_item(n, r): chains[n]["points"] for n in chains}
            for item in self._solve(solves_todo, pts_of):
                chains.pop(item.split("#")[0])
            for name in [n for n in chains if chains[n]["case"].rounds >= r]:
                self._validate(round_item(name, r), chains[name]["solve"], chains[name]["case"])

    def _round_uc(self, case, chain: dict[str, Any], prev_key: str):
        """``case`` with the round's ``[uc]``: its per-hour back-off, its pinned hours, and
        the previous round's bound as a floor where this UC is a restriction of that one
        (no new pin: a pinned hour may be cheaper than its learned constraint allowed)."""
        extra: dict[str, Any] = {}
        if case.closed_loop["backoff"]:
            extra["backoff_hz"] = [float(b) for b in chain["backoff"]]
        if chain["pins"]:
            extra["pinned"] = [chain["pins"][t] for t in sorted(chain["pins"])]
        if not extra:
            return case
        floor = {} if chain["new_pins"] else self._floor(case, prev_key)
        return dataclasses.replace(case, uc={**case.uc, **extra, **floor})

    def _floor(self, case, prev_key: str) -> dict[str, float]:
        """``{"bound_floor": b}``: the previous round's proven bound, when this round's UC
        is a restriction of that one (the same model: no retraining; a back-off never
        lowers an hour's bound), else ``{}``."""
        if case.closed_loop["retrain"]:
            return {}
        with self.store.transaction() as con:
            bound = records.read_solve_bound(con, prev_key)
        return {} if bound is None else {"bound_floor": bound}

    def _next_backoff(self, prev_hz: np.ndarray, row: dict[str, Any], cl: dict[str, Any]
                      ) -> np.ndarray:
        """The next round's per-hour back-off from a stored round's check of its schedule
        (:func:`fscuc.loop.next_backoff`; the bound is the schedule's model's, the target
        the limit plus ``target_margin_hz``)."""
        from fscuc.loop import next_backoff

        with self.store.transaction() as con:
            hour, nadir, conv, pred = records.read_loop_checks(con, row["loop_key"])
        bound = self._model(row["prev_model_key"]).bound
        return next_backoff(prev_hz, hour, nadir, conv,
                            self.study.limit_hz + cl["target_margin_hz"],
                            cl["backoff_step_hz"], pred, bound)

    def _unneeded(self, case, r: int, row: dict[str, Any]) -> None:
        """The loop stopped at round ``r``'s check: the rest of the chain is not computed."""
        first = ("model", round_item(case.name, r))
        slots = self.plan.closure([first])
        with self.store.transaction() as con:
            records.mark_unneeded(con, self.study.hash, slots, self.summary.run_id,
                                  f"round {r - 1} had no violation "
                                  f"({', '.join(row.get('check_simulators') or [row['simulator']])})")

    def _loop_round(self, ds_key: str, case, r: int, parent_solve: str):
        """Round ``r``'s check of the previous schedule and its added points, computed or
        read: ``(row, points, nadir_hz)`` (converged points only), or None
        (failed or no schedule: the rest of the chain is skipped)."""
        item = round_item(case.name, r)
        key = self.plan.keys[("loop", item)]
        if not self._have("loop_rounds", key, "loop", item) and \
                not self._compute_loop_round(case, r, item, key, parent_solve):
            return None
        with self.store.transaction() as con:
            row, pts, y, conv = records.read_loop_round(con, key)
        ok = np.flatnonzero(conv & np.isfinite(y))
        return row, _take(pts, ok), y[ok]

    def _check_schedule(self, sims: list[ComponentRef], hour: np.ndarray,
                        points: OperatingPoints, item: str, solve_item: str,
                        running: list[str]) -> list[Labels]:
        """A round's schedule trips simulated by the loop's simulator and each check
        simulator — or read from the validation of that schedule (``solve_item``) by the same
        simulator with the same parameters, which simulated exactly these trips;
        ``running`` gets the name of each as it starts (a failure names it)."""
        out = []
        for i, sim in enumerate(sims):
            running.append(sim.name)
            got = self._validated(sim, solve_item, hour, points)
            if got is None:
                what = "re-simulating" if i == 0 else "checking"
                got = self._simulate(sim, points, "loop", f"closed loop {item}: {what} the "
                                                          f"schedule ({sim.name})")
            out.append(got)
        running.append(sims[0].name)
        return out

    def _validated(self, sim: ComponentRef, solve_item: str, hour: np.ndarray,
                   points: OperatingPoints) -> Labels | None:
        """The nadirs of ``points`` (trips of ``solve_item``'s schedule at ``hour``) as
        its stored validation by ``sim`` found them — the same simulator, parameters and
        version, every trip present — else None (the loop simulates them).  The loop reads
        nothing else of a label; in an ANDES-checked loop this halves the ANDES runs."""
        s = self.study
        version = self.registry.entry("simulator", sim.name).version
        for ref, label in zip(s.validation_simulators, s.validation_labels):
            key = self.plan.keys.get(("validation", f"{solve_item}@{label}"))
            if ref != sim or key is None:  # the same simulator with the same parameters
                continue
            with self.store.transaction() as con:
                got = records.read_validation_checks(con, key)
            if got is None or got[0] != version:
                continue
            rows = [got[1].get((int(t), int(g))) for t, g in zip(hour, points.tripped)]
            if any(r is None for r in rows):
                continue
            n = len(rows)
            nan = np.full(n, np.nan)
            return Labels(nadir_hz=np.array([r[0] for r in rows], dtype=float),
                          coi_nadir_hz=nan, rocof_hz_s=nan, qss_hz=nan, t_nadir_s=nan,
                          nadir_bus=np.zeros(n, dtype=np.int64),
                          converged=np.array([r[1] for r in rows], dtype=bool),
                          wall_s=np.zeros(n), simulator=sim.name, simulator_version=version)
        return None

    def _compute_loop_round(self, case, r: int, item: str, key: str, parent_solve: str
                            ) -> bool:
        """Compute and store round ``r``'s check and points; False when it failed or had no
        schedule (then the rest of the chain is skipped)."""
        from fscuc import loop
        from fscuc.system.sampler import check_points

        s, reg = self.study, self.registry
        with self.store.transaction() as con:
            sched = records.read_schedule(con, parent_solve)
        if sched is None:
            self._skip(("loop", item), f"solve {round_item(case.name, r - 1)!r} stored no "
                                       f"schedule")
            return False
        cl = case.closed_loop
        sim = ComponentRef(**cl["simulator"])
        others = [ComponentRef(**c) for c in cl.get("check_simulators", [])]
        crit = case.uc.get("criterion", "largest-unit")
        day = self.day
        t0 = time.perf_counter()
        running = [sim.name]  # the plugin a failure is reported against
        labels_of_checks = unique_labels([sim] + others)
        try:
            hour, points, base = loop.schedule_base(s.system, day, sched, crit, s.tie_mw)
            labels, *checks = self._check_schedule([sim] + others, hour, points, item,
                                                   round_item(case.name, r - 1), running)
            worst = loop.worst_labels([labels] + checks)
            checks = list(zip(others, checks))
            ok = worst.converged & np.isfinite(worst.nadir_hz)
            n_checks = len(points)  # the schedule's trips (the neighbours come after)
            target_hz = s.limit_hz + cl["target_margin_hz"]  # the limit, unless a margin
            viol = np.unique(hour[ok & (worst.nadir_hz < target_hz)])
            unchecked = np.unique(hour[~ok])
            converged = len(viol) == 0 and len(unchecked) == 0
            fixes = []
            if cl["pin"] and not converged:
                fixes = self._redispatch(case, parent_solve, sched, viol, [sim] + others,
                                         target_hz, item, running)
            kind = np.zeros(len(points), dtype=np.int64)
            hours = np.zeros(0, np.int64)
            if not converged:
                hours = loop.hours_of_interest(hour, worst, s.limit_hz, cl["band_hz"],
                                               day.hours)
                rng = np.random.default_rng(derive_seed(key))
                near, n_hour, n_kind = loop.neighbour_points(
                    s.system, base, hours, cl["neighbours"], cl["commitment_share"], crit,
                    s.tie_mw, rng)
                if len(near):
                    check_points(s.system, near)
                    n_lab = self._simulate(sim, near, "loop", f"closed loop {item}: "
                                                              f"{len(near)} neighbours "
                                                              f"({sim.name})")
                    labels = _concat_labels([labels, n_lab], [np.arange(len(points)),
                                            np.arange(len(points), len(points) + len(near))],
                                            len(points) + len(near))
                    points = loop.concat_points([points, near])
                    hour, kind = np.concatenate([hour, n_hour]), np.concatenate([kind, n_kind])
        except Exception as exc:
            if isinstance(exc, FscucError) and \
                    not isinstance(exc, (PluginOutputError, PluginError)):
                raise
            self._fail("loop", item, key, running[-1], exc)
            return False
        prev_model = self.plan.keys[("model", case.predictor if r == 1
                                     else round_item(case.name, r - 1))]
        prev_pred = mae = bias = None
        if not converged:
            prev_pred, mae, bias = self._prev_error(case, prev_model, points, labels)
        else:  # converged: the check is stored, no point is added
            keep = np.zeros(0, dtype=np.int64)
            points, labels, hour, kind = _take(points, keep), _take_labels(labels, keep), \
                hour[keep], kind[keep]
            checks = []
        meta = records.LoopRoundMeta(
            run_id=self.summary.run_id, case_name=case.name, round=r,
            parent_solve_key=parent_solve, prev_model_key=prev_model, simulator=sim.name,
            simulator_version=reg.entry("simulator", sim.name).version,
            check_simulators=labels_of_checks,
            params={k: v for k, v in cl.items() if k != "simulator"}, n_checks=int(n_checks),
            violation_hours=int(len(viol)), unchecked_hours=int(len(unchecked)),
            converged=bool(converged), n_hours_of_interest=int(len(hours)), prev_mae_hz=mae,
            prev_bias_hz=bias, wall_s=time.perf_counter() - t0, seed=s.seed,
            pinned_hours=sum(f.status == "secure" for f in fixes) if cl["pin"] else None)
        records.write_loop_round(self.store, key=key, meta=meta, hour=hour, kind=kind,
                                 points=points, labels=labels, prev_predicted=prev_pred,
                                 checks=[(label, reg.entry("simulator", c.name).version,
                                          _take_labels(lab, np.arange(n_checks)))
                                         for label, (c, lab) in zip(labels_of_checks[1:],
                                                                    checks)],
                                 fixes=fixes, study_hash=s.hash, item=item,
                                 replace=self._replace("loop", item))
        self.summary.computed.append(f"loop:{item}")
        return True

    def _prev_error(self, case, prev_model: str, points: OperatingPoints, labels: Labels):
        """``(predicted, mae, bias)`` of the previous round's model on the added points
        (predicted - true; all None for a score model)."""
        s = self.study
        spec = s.predictor(case.predictor)
        x = features(points.commitment, points.dispatch_mw, points.tripped,
                     feature_set=spec.feature_set, load_mw=points.load_mw,
                     wind_mw=points.wind_mw, pmax_mw=s.system.units.pmax_mw)
        model = self._model(prev_model)
        if model.output != "nadir_hz":
            return None, None, None
        pred = np.asarray(model.forward(x), dtype=float).reshape(-1)
        ok = labels.converged & np.isfinite(labels.nadir_hz)
        if not ok.any():
            return pred, None, None
        err = pred[ok] - labels.nadir_hz[ok]
        return pred, float(np.mean(np.abs(err))), float(np.mean(err))

    def _redispatch(self, case, parent: str, sched: tuple, hours: np.ndarray,
                    sims: list[ComponentRef], target_hz: float, item: str,
                    running: list[str]) -> list:
        """:func:`fscuc.redispatch.redispatch_hour` for each of ``hours`` in turn, each on the
        schedule with the hours before it already replaced (their ramps then hold together):
        guided by ``sims[0]``, verified by the rest."""
        from fscuc.closedloop import farm_wind
        from fscuc.milp.settings import UCSettings
        from fscuc.redispatch import pinned_cost, ramps_hold, redispatch_hour, schedulable

        u, p, shed, wind = sched
        cur = {"commitment": np.array(u), "dispatch_mw": np.array(p, dtype=float),
               "wind_used_mw": farm_wind(self.day, wind), "shed_mw": np.asarray(shed, float)}
        cfg = UCSettings.of(case.uc)
        backend = _BlamedBackend(self.tasks_registry, case.backend.name)
        crit = case.uc.get("criterion", "largest-unit")
        with self.store.transaction() as con:  # the pins the schedule was solved with
            pins = {q["hour"]: q for q in records.read_solve_pins(con, parent)}
        out, started = [], []  # started: units this round's fixes switched on
        must_on: dict[int, set[int]] = {}  # hour -> units a fix started must keep on there
        un = self.study.system.units

        def cheapest_day(fixes):
            # a start-up's cost is the day's (its minimum up time, the energy it displaces),
            # not the hour's: each candidate's pin priced by the UC without a frequency
            # constraint (fig5 (c), session 18: the cheapest unit for the hour cost +$25.9k)
            costs = [pinned_cost(self.study.system, self.day, cfg, backend,
                                 [*pins.values(), f.pin]) for f in fixes]
            ok = [i for i, c in enumerate(costs) if c is not None]
            return fixes[min(ok, key=lambda i: costs[i])] if ok else fixes[0]

        for t in (int(h) for h in hours):
            def simulate(ref, pts, t=t):
                running.append(ref.name)  # a failure here is this simulator's
                labels = self._simulate(ref, pts, "loop", f"closed loop {item}: "
                                                          f"redispatching hour {t} ({ref.name})",
                                        transient=True)  # one line per hour, below
                running.pop()
                return labels
            kw = dict(simulate=lambda pts: simulate(sims[0], pts),
                      verify=[lambda pts, ref=ref: simulate(ref, pts) for ref in sims[1:]],
                      target_hz=target_hz, criterion=crit, tie_mw=self.study.tie_mw,
                      settings=cfg, backend=backend)
            # a unit an earlier hour's fix started stays on through its minimum up time
            # (fig5 (c), session 19: hour 20 pinned with G8 off after hour 19 started it
            # left round 1 infeasible)
            kw["with_on"] = sorted(must_on.get(t, ()))
            # first within ramp reach of both neighbours' outputs, at the hour's commitment:
            # the schedule with the hour replaced is then still a schedule, so the pin
            # leaves the free neighbours their points
            fix = redispatch_hour(self.study.system, self.day, cur, t, **kw)
            free = {t - 1, t + 1} & set(range(self.day.hours)) - set(pins)
            if fix.status not in ("secure", "sheds") and \
                    (free or case.closed_loop["pin_units"]):
                fix = redispatch_hour(self.study.system, self.day, cur, t, **kw,
                                      switch_on=case.closed_loop["pin_units"],
                                      ramp_to=set(pins), prefer=started,
                                      choose=cheapest_day)
            # ramps to free hours are the solve's to meet, and a started unit's min up
            # time: once a commitment changed, a UC with every pin must have a schedule
            if fix.status == "secure" and (started or not ramps_hold(self.study.system, cur,
                                                                      t, fix, cfg)) \
                    and not schedulable(self.study.system, self.day, cfg, backend,
                                        [*pins.values(), fix.pin]):
                fix = dataclasses.replace(fix, status="unschedulable")
            self.ui.info(f"closed loop {item}: hour {t} {fix.status}"
                         + (f" at {fix.nadir_hz:.3f} Hz, {fix.cost_delta:+,.0f} $/h"
                            if fix.status == "secure" else "")
                         + f" ({fix.iterations} iterations, {fix.simulations} trips simulated)")
            if fix.status == "secure":
                new = [g for g, (a, b) in enumerate(zip(cur["commitment"][t], fix.commitment))
                       if b and not a]
                started += [g for g in new if g not in started]
                for g in new:
                    for t2 in range(t + 1, min(t + int(un.min_up_h[g]), self.day.hours)):
                        must_on.setdefault(t2, set()).add(g)
                pins[t] = fix.pin
                cur["commitment"][t] = fix.commitment
                cur["dispatch_mw"][t] = fix.dispatch_mw
                cur["wind_used_mw"][t] = fix.wind_mw
            out.append(fix)
        return out

    def stage_fidelity(self, ds_key: str) -> None:
        """Re-simulate dataset points with the other validation simulators (issue: how far
        apart are the fast and the full-order simulator on the same points?)."""
        s, reg = self.study, self.registry
        todo = []
        for sim, label in _fidelity_simulators(s):
            item = f"dataset@{label}"
            key = self.plan.keys[("fidelity", item)]
            if not self._have("fidelity", key, "fidelity", item):
                todo.append((sim, key, item))
        if not todo:
            return
        points, labels = self._dataset(ds_key)
        ok = np.flatnonzero(labels.converged)
        rng = np.random.default_rng(derive_seed(ds_key, "fidelity", s.seed))
        idx = np.sort(rng.choice(ok, size=min(s.fidelity_points, len(ok)), replace=False))
        sub = _take(points, idx)
        ref = _take_labels(labels, idx)
        for sim, key, item in todo:
            t0 = time.perf_counter()
            try:
                lab = self._simulate(sim, sub, "fidelity", f"fidelity: {len(idx)} dataset points "
                                                           f"({sim.name})")
            except Exception as exc:
                self._fail("fidelity", item, key, sim.name, exc)
                continue
            meta = records.FidelityMeta(
                run_id=self.summary.run_id, dataset_key=ds_key, simulator=sim.name,
                simulator_version=reg.entry("simulator", sim.name).version,
                wall_s=time.perf_counter() - t0, seed=s.seed)
            records.write_fidelity(self.store, key=key, meta=meta, sample_idx=idx, labels=lab,
                                   reference=ref, study_hash=s.hash, item=item,
                                   replace=self._replace("fidelity", item))
            self.summary.computed.append(f"fidelity:{item}")


def run_study(study: Study, registry: Registry, db_path, *, options: RunOptions | None = None,
              ui=None, argv: str = "") -> RunSummary:
    """Run a loaded study against the store at ``db_path``: the one entry point the CLI,
    benchmarks and notebooks share.  Holds the run lock for the duration; marks the run
    ``interrupted`` or ``failed`` when it stops early."""
    from fscuc.ui import UI

    store = Store(db_path)
    # Built before the store is opened: a bad --recompute name leaves it untouched.
    runner = Runner(study, registry, store, ui or UI(quiet=True), options or RunOptions())
    store.open_for_run()
    try:
        try:
            summary = runner.run(argv=argv)
        except KeyboardInterrupt:
            runner.finish("interrupted")
            raise
        except FscucError:
            runner.finish("failed")
            raise
        runner.finish("failed" if summary.failed else "done")
        return summary
    finally:
        store.close()


def _take_labels(labels: Labels, idx: np.ndarray) -> Labels:
    return Labels(**{f: np.asarray(getattr(labels, f))[idx] for f in
                     ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s",
                      "nadir_bus", "converged", "wall_s")},
                  simulator=labels.simulator, simulator_version=labels.simulator_version)


__all__ = ["Runner", "RunOptions", "RunSummary", "run_study", "derive_seed", "largest_unit",
           "Progress", "Plan", "plan", "recompute_slots"]

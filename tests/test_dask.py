"""The ``dask`` executor: same stored results as ``local``, and no task lost, duplicated or
retried forever when workers die or tasks fail."""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import duckdb
import pytest

distributed = pytest.importorskip("distributed")

import fscuc_dask.plugin as dask_plugin  # noqa: E402 - only with dask installed
from fscuc.errors import FscucError, ParamError
from fscuc.plugins import load_registry
from fscuc.runner import RunOptions, run_study
from fscuc.study import load_study

TINY = Path(__file__).parent / "data" / "tiny.toml"


def run_tiny(db: Path, executor: str, params: dict, jobs: int) -> None:
    reg = load_registry()
    summary = run_study(load_study(TINY, reg), reg, db,
                        options=RunOptions(jobs=jobs, executor=executor, executor_params=params))
    assert summary.failed == [] and summary.computed


def _comparable(value):
    """NaN never equals NaN; stored NaNs (unconverged metrics) should compare equal."""
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, (list, tuple)):
        return tuple(_comparable(v) for v in value)
    return value


def content(db: Path) -> dict[str, list]:
    """What the study stored, without run ids, timestamps and wall times."""
    con = duckdb.connect(str(db), read_only=True)
    try:
        q = {
            "items": "SELECT stage, item, key FROM study_items",
            "samples": "SELECT * EXCLUDE (wall_s) FROM samples",
            "layers": "SELECT * FROM model_layers",
            "metrics": "SELECT * FROM metrics",
            "solves": "SELECT solve_key, case_name, model_key, status, objective, "
                      "kinetic_energy_mws FROM solves",
            "schedules": "SELECT * FROM schedules",
            "checks": "SELECT * FROM validation_checks",
            "failures": "SELECT stage, item FROM failures",
        }
        return {k: [_comparable(r) for r in con.execute(sql + " ORDER BY ALL").fetchall()]
                for k, sql in q.items()}
    finally:
        con.close()


def test_dask_stores_what_local_stores(tmp_path):
    # local in this process (one simulation batch) vs 2 dask workers (8 batches)
    run_tiny(tmp_path / "local.duckdb", "local", {}, jobs=1)
    run_tiny(tmp_path / "dask.duckdb", "dask", {"n_workers": 2}, jobs=2)
    local, dask = content(tmp_path / "local.duckdb"), content(tmp_path / "dask.duckdb")
    assert local["samples"] and local["layers"] and local["schedules"] and local["checks"]
    assert local["failures"] == []
    for table in local:
        assert dask[table] == local[table], table


# -- worker deaths and failing tasks ---------------------------------------------------------


def flaky(task):
    """``die-once``: kill the worker process on the first attempt; ``always-die``: on every
    attempt; ``fail``: always raise; ``slow``: take 0.2 s.
    Every attempt is logged to a file, so the test can count them."""
    index, mode, folder = task
    log = Path(folder) / f"{index}.attempts"
    with open(log, "a") as fh:
        fh.write(f"{os.getpid()}\n")
    n_tries = len(log.read_text().splitlines())
    if (mode == "die-once" and n_tries == 1) or mode == "always-die":
        os._exit(1)  # like an OOM kill: no exception, the process is just gone
    if mode == "slow":
        time.sleep(0.2)
    if mode == "fail":
        raise RuntimeError(f"task {index} fails every time")
    return index * 10


def attempts(folder: Path, index: int) -> int:
    return len((folder / f"{index}.attempts").read_text().splitlines())


def test_dead_workers_and_failing_tasks(tmp_path):
    modes = ["ok", "die-once", "ok", "fail", "die-once", "ok"]
    tasks = [(i, mode, str(tmp_path)) for i, mode in enumerate(modes)]
    out = list(dask_plugin.DaskExecutor().map(flaky, tasks, jobs=2,
                                              params={"n_workers": 2, "retries": 2}))
    indices = [i for i, _ in out]
    assert sorted(indices) == list(range(len(tasks)))  # each exactly once
    results = dict(out)
    for i, mode in enumerate(modes):
        if mode == "fail":
            assert isinstance(results[i], RuntimeError) and "every time" in str(results[i])
            assert attempts(tmp_path, i) == 3  # the first try and 2 retries, then given up
        elif mode == "die-once":
            assert results[i] == i * 10
            assert attempts(tmp_path, i) >= 2
        else:
            # A finished result held by a worker that then dies is recomputed, so even a
            # healthy task may run twice; it is still yielded once.
            assert results[i] == i * 10
            assert 1 <= attempts(tmp_path, i) <= 3


def test_worker_deaths_are_bounded_by_retries(tmp_path):
    # A task that kills every worker it lands on is given up (KilledWorker) after 1 + retries
    # deaths, instead of restarting workers forever.
    out = list(dask_plugin.DaskExecutor().map(flaky, [(0, "always-die", str(tmp_path))],
                                              jobs=1, params={"n_workers": 1, "retries": 1}))
    assert len(out) == 1 and isinstance(out[0][1], distributed.scheduler.KilledWorker)
    assert attempts(tmp_path, 0) == 2


def test_address_of_a_running_cluster(tmp_path):
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        ex = dask_plugin.DaskExecutor()
        params = ex.check_params({"address": cluster.scheduler_address})
        tasks = [(i, "ok", str(tmp_path)) for i in range(4)]
        assert sorted(ex.map(flaky, tasks, jobs=1, params=params)) == [
            (i, i * 10) for i in range(4)]
        # The executor closed its client but left the user's cluster running and empty.
        assert len(cluster.scheduler.workers) == 1 and not cluster.scheduler.tasks
        # Stopping early (Ctrl-C in the runner) cancels what is still queued on the cluster.
        gen = ex.map(flaky, [(i, "slow", str(tmp_path)) for i in range(4, 20)], jobs=1,
                     params=params)
        next(gen)
        gen.close()
        deadline = time.monotonic() + 5
        while (cluster.scheduler.tasks or len(cluster.scheduler.clients) > 1) \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not cluster.scheduler.tasks
        assert len(cluster.scheduler.clients) <= 1  # only the cluster's own, if any
        assert len(list(tmp_path.glob("*.attempts"))) < 4 + 16  # not all slow tasks ran


def test_params_and_missing_dask(monkeypatch):
    ex = dask_plugin.DaskExecutor()
    assert ex.check_params({}) == {"address": None, "n_workers": 2, "retries": 2,
                                   "timeout_s": 30.0}
    remote = ex.check_params({"address": "tcp://scheduler.example:8786", "retries": 0})
    assert remote == {"address": "tcp://scheduler.example:8786", "n_workers": None,
                      "retries": 0, "timeout_s": 30.0}
    assert ex.check_params(remote) == remote
    for bad, key in (({"adress": "x"}, "adress"), ({"address": "nohost"}, "address"),
                     ({"n_workers": 0}, "n_workers"), ({"retries": 1.5}, "retries"),
                     ({"timeout_s": 0}, "timeout_s"),
                     ({"address": "tcp://h:8786", "n_workers": 2}, "n_workers")):
        with pytest.raises(ParamError) as err:
            ex.check_params(bad)
        assert err.value.key == key
    with pytest.raises(FscucError, match="cannot reach the Dask scheduler"):
        list(ex.map(flaky, [(0, "ok", "/tmp")], jobs=1,
                    params={"address": "tcp://127.0.0.1:9", "timeout_s": 1}))
    assert "dask" in load_registry().names("executor")
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if dask were not installed
    with pytest.raises(FscucError, match=r"pip install 'fscuc\[dask\]'"):
        ex.check_params({})
    with pytest.raises(FscucError, match="needs dask.distributed"):
        list(ex.map(flaky, [(0, "ok", "/tmp")], jobs=1))


def test_cli_options_reach_the_executor(monkeypatch, tmp_path, capsys):
    """--address and --workers come from the plugin (fscuc_add_run_options) and reach the
    runner as the executor's normalised parameters."""
    import fscuc.runner
    from fscuc.cli import main

    seen = []

    def run_study(study, reg, db_path, *, options, **kw):
        seen.append(options)
        return fscuc.runner.RunSummary(run_id="-", study_hash=study.hash)

    monkeypatch.setattr(fscuc.runner, "run_study", run_study)
    run = ["run", str(TINY), "--db", str(tmp_path / "s.duckdb"), "--no-report", "-q",
           "--executor", "dask"]
    for args in (["--workers", "3"], ["--address", "tcp://h:8786"], []):
        with pytest.raises(SystemExit) as exc:
            main(run + args)
            raise SystemExit(0)
        assert exc.value.code == 0, capsys.readouterr().err
    assert [(o.jobs, o.executor, o.executor_params) for o in seen] == [
        (3, "dask", {"address": None, "n_workers": 3, "retries": 2, "timeout_s": 30.0}),
        (2, "dask", {"address": "tcp://h:8786", "n_workers": None, "retries": 2,
                     "timeout_s": 30.0}),
        (2, "dask", {"address": None, "n_workers": 2, "retries": 2, "timeout_s": 30.0})]
    main(["run", "--help"])
    help_text = capsys.readouterr().out
    assert "--address TEXT" in help_text and "--workers INTEGER RANGE" in help_text

"""Solves run in a child process: a native crash or a hang becomes a stored error status."""
from __future__ import annotations

import json
import os
import pickle
import time

import numpy as np
import pytest

import fscuc
from fscuc import isolate
from fscuc.errors import FscucError
from fscuc.plugins import load_registry
from fscuc.runner import RegistrySpec, TaskRegistry, solve_task
from fscuc.system.case import load_system
from fscuc.system.day import make_day


def _echo(arg, progress):
    progress(1, incumbent=arg * 2.0, gap=0.5)
    return {"twice": arg * 2, "pid": os.getpid()}


def _raise(arg, progress):
    raise ValueError(f"bad value {arg}")


def _abort(arg, progress):
    os.write(2, b"double free or corruption (out)\n")
    os.abort()


def _sleep(arg, progress):
    time.sleep(arg)


def test_result_and_progress_come_back_from_the_child():
    seen = []
    out = isolate.call(_echo, 21, progress=lambda *a, **k: seen.append((a, k)))
    assert out["twice"] == 42 and out["pid"] != os.getpid()
    assert seen == [((1,), {"incumbent": 42.0, "gap": 0.5})]


def test_an_exception_in_the_child_is_raised_here():
    with pytest.raises(ValueError, match="bad value 3"):
        isolate.call(_raise, 3)


def test_a_native_abort_is_reported_with_its_error_output():
    with pytest.raises(isolate.ChildDied) as info:
        isolate.call(_abort, None, what="the test process")
    msg = str(info.value)
    assert "the test process was killed by SIGABRT" in msg
    assert "double free or corruption" in msg


def _crash_handler_hangs(arg, progress):
    os.write(2, b"ERROR while running Cbc. Signal SIGABRT caught. Getting stack trace.\n")
    time.sleep(arg)  # CBC's handler deadlocked in malloc (session 14)


def test_a_child_hung_in_its_crash_handler_is_killed_soon():
    t0 = time.perf_counter()
    with pytest.raises(isolate.ChildDied, match="hung in its crash handler") as info:
        isolate.call(_crash_handler_hangs, 60, timeout_s=120.0)
    assert time.perf_counter() - t0 < 20 and info.value.crashed
    assert "Signal SIGABRT caught" in str(info.value)


def test_a_hung_child_is_killed_at_its_timeout():
    t0 = time.perf_counter()
    with pytest.raises(isolate.ChildDied, match="past its time limit") as info:
        isolate.call(_sleep, 60, timeout_s=1.0)
    assert time.perf_counter() - t0 < 20 and not info.value.crashed


class _AbortWhenLoaded:
    """Stands in for a predictor whose solve crashes the solver library: unpickling it in the
    child aborts the process, as a native fault inside CBC would."""

    def __reduce__(self):
        return (os.abort, ())


def _task(model, uc=None):
    system = load_system({"case": "ieee39-wind"})
    day = make_day(system, {"hours": 2})
    return {"system": system, "day": day, "uc": uc or {"time_limit_s": 10},
            "backend": "cbc", "model": model}


def test_a_crashing_solve_becomes_an_error_status():
    sol = solve_task(_task(_AbortWhenLoaded()))
    assert sol.status == "error" and sol.commitment is None
    assert "cbc solve process was killed by SIGABRT" in sol.message
    assert sol.info["isolated"] is True
    assert "killed by SIGABRT" in sol.info["retried_after_crash"]  # it crashed twice


def _abort_the_first_time(flag: str):
    """In the child: abort if ``flag`` does not exist yet (creating it), else no model."""
    if not os.path.exists(flag):
        open(flag, "w").close()
        os.abort()
    return None


class _CrashOnce:
    def __init__(self, flag):
        self.flag = flag

    def __reduce__(self):
        return (_abort_the_first_time, (self.flag,))


def test_a_solve_that_crashed_once_is_retried_in_a_fresh_process(tmp_path):
    flag = str(tmp_path / "crashed")
    sol = solve_task(_task(_CrashOnce(flag)))
    assert os.path.exists(flag)  # the first child did crash
    assert sol.status == "optimal" and sol.commitment is not None
    assert "killed by SIGABRT" in sol.info["retried_after_crash"]
    clean = solve_task(_task(None))
    assert "retried_after_crash" not in clean.info
    assert clean.objective == pytest.approx(sol.objective, rel=1e-9)


def test_an_isolated_solve_equals_the_in_process_one():
    a = solve_task(_task(None))
    b = solve_task({**_task(None), "isolate": False})
    assert a.status == b.status == "optimal"
    assert a.objective == pytest.approx(b.objective, rel=1e-9)
    assert np.array_equal(a.commitment, b.commitment)


def _report_pid_then_sleep(path, progress):
    with open(path, "w") as fh:
        fh.write(str(os.getpid()))
    time.sleep(60)


def _parent_of_a_sleeper(path, progress):
    isolate.call(_report_pid_then_sleep, path)


def test_the_child_dies_with_its_parent(tmp_path):
    """A killed study (SIGKILL) must not leave its solver running."""
    import signal
    import multiprocessing as mp

    path = tmp_path / "pid"
    parent = mp.get_context("spawn").Process(target=_parent_of_a_sleeper,
                                             args=(str(path), None))
    parent.start()
    for _ in range(200):
        if path.exists() and path.read_text():
            break
        time.sleep(0.05)
    pid = int(path.read_text())
    os.kill(parent.pid, signal.SIGKILL)
    parent.join()
    for _ in range(100):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        os.kill(pid, signal.SIGKILL)
        raise AssertionError("the child outlived its killed parent")


# -- in-process plugins: isolated when another process can load them again ---------------------

class _HereCbc:
    """CBC under another name, registered by an object (no module registers it)."""
    name, version = "cbc-here", "1.0"

    def __init__(self):
        from fscuc_mip.plugin import CbcBackend

        self._cbc = CbcBackend()

    def check_params(self, params):
        return self._cbc.check_params(params)

    def new_model(self, name):
        return self._cbc.new_model(name)

    def optimize(self, model, **kw):
        return self._cbc.optimize(model, **kw)


class _ObjectPlugin:
    @fscuc.hookimpl
    def fscuc_register_backends(self, register):
        register(_HereCbc())


def _module_registry():
    import fscuc_mip.plugin

    return load_registry(entry_points=False, extra={"mip": fscuc_mip.plugin})


def _lookup(tasks_registry, progress):
    backend = tasks_registry.get("backend", "cbc")
    return type(backend).__name__, [p.origin for p in tasks_registry.registry.plugins]


def test_the_task_registry_travels_as_its_spec_and_is_rebuilt_once_per_process():
    tr = TaskRegistry.of(_module_registry())
    spec = RegistrySpec(False, (("mip", "fscuc_mip.plugin"),))
    assert tr.spec == spec and tr.local == {}
    assert TaskRegistry.of(load_registry()).spec == RegistrySpec()
    back = pickle.loads(pickle.dumps(tr))  # what a worker receives: the spec, no registry
    assert back.registry is tr.spec.load() is spec.load()  # one per process and spec
    assert back.registry is not tr.registry  # the study's own stays in this process
    assert isolate.call(_lookup, tr) == ("CbcBackend", ["in-process"])


def test_an_in_process_module_backend_is_isolated():
    """The solve ran in a child: unpickling the model there aborted it, and the study goes
    on with an error status (in-process plugins used to be run here, unprotected)."""
    task = {**_task(_AbortWhenLoaded()), "registry": TaskRegistry.of(_module_registry())}
    sol = solve_task(task)
    assert sol.status == "error" and "killed by SIGABRT" in sol.message
    assert sol.info["isolated"] is True


def test_an_in_process_object_backend_runs_here_and_says_why():
    tr = TaskRegistry.of(load_registry(extra={"here": _ObjectPlugin()}))
    why = tr.unportable("backend", "cbc-here")
    assert "in-process plugin 'here' is an object, not an importable module" in why
    assert tr.unportable("backend", "cbc") is None and "here" not in dict(tr.spec.extra_modules)
    sol = solve_task({**_task(None), "backend": "cbc-here", "registry": tr})
    assert sol.status == "optimal"  # solved in this process
    with pytest.raises(FscucError, match="backend 'cbc-here' cannot run in a worker process: "
                                         "in-process plugin 'here' is an object"):
        pickle.loads(pickle.dumps(tr)).get("backend", "cbc-here")


def test_the_store_says_a_solve_was_not_isolated(tmp_path):
    import duckdb

    from fscuc.runner import run_study
    from fscuc.study import load_study

    study = tmp_path / "here.toml"
    study.write_text(_HERE_STUDY)
    reg = load_registry(extra={"here": _ObjectPlugin()})
    run_study(load_study(study, reg), reg, tmp_path / "s.duckdb")
    con = duckdb.connect(str(tmp_path / "s.duckdb"), read_only=True)
    (info,) = con.execute("SELECT info FROM solves").fetchone()
    con.close()
    info = json.loads(info)
    assert info["isolated"] is False
    assert info["not_isolated"].startswith("in-process plugin 'here' is an object")


_HERE_STUDY = """
[study]
name = "here"
seed = 1
[system]
case = "ieee39-wind"
[dataset]
samples = 40
simulator = "swing"
[uc]
backend = "cbc-here"
time_limit_s = 10
[uc.day]
hours = 2
[[cases]]
name = "a"
predictor = "none"
"""

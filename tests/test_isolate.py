"""Solves run in a child process: a native crash or a hang becomes a stored error status."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from fscuc import isolate
from fscuc.runner import solve_task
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


def test_a_hung_child_is_killed_at_its_timeout():
    t0 = time.perf_counter()
    with pytest.raises(isolate.ChildDied, match="past its time limit"):
        isolate.call(_sleep, 60, timeout_s=1.0)
    assert time.perf_counter() - t0 < 20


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

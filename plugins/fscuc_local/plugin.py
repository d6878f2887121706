"""``local`` executor plugin: runs units of work in this process or in a process pool.

A model for executor plugins: ``map`` yields ``(index, result)`` as tasks finish, turns a
task's exception into its result (the runner records it as a failure and goes on), and never
touches the store.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import fscuc
from fscuc import interrupt
from fscuc.errors import check_keys
from fscuc.protocols import Progress, no_progress


class LocalExecutor:
    name = "local"
    version = fscuc.__version__

    def check_params(self, params):
        check_keys(dict(params), ())
        return {}

    def map(self, fn: Callable[[Any], Any], tasks: Iterable[Any], *, jobs: int = 1,
            params=None, progress: Progress = no_progress) -> Iterator[tuple[int, Any]]:
        tasks = list(tasks)
        if jobs <= 1 or len(tasks) <= 1:
            for i, task in enumerate(tasks):
                try:
                    yield i, fn(task)
                except (KeyboardInterrupt, SystemExit):
                    raise
                except Exception as exc:  # recorded by the runner, the study goes on
                    yield i, exc
            return
        # spawn, not fork: torch and solver libraries do not survive a fork reliably.
        with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
            futures: dict = {}
            try:
                with interrupt.deferred():  # the first submit spawns the workers
                    futures.update({pool.submit(fn, task): i for i, task in enumerate(tasks)})
                for fut in cf.as_completed(futures):
                    try:
                        yield futures[fut], fut.result()
                    except Exception as exc:
                        yield futures[fut], exc
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise


@fscuc.hookimpl
def fscuc_register_executors(register):
    register(LocalExecutor())

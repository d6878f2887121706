"""``dask`` executor plugin: sends units of work to a Dask cluster.

With ``address`` (``tcp://host:8786``) it connects to a running scheduler; without, it starts a
``distributed.LocalCluster`` of ``n_workers`` single-threaded worker processes for the length of
one ``map`` call.  Like every executor it yields ``(index, result)`` as tasks finish, turns a
task's exception into its result, and never touches the store: workers compute, the runner
writes.  Every worker must have fscuc and the study's plugins installed (see docs/cluster.md).
The plugin adds ``--address`` and ``--workers`` to ``fscuc run`` (``fscuc_add_run_options``).

dask is optional: this module imports without it, so ``fscuc plugins`` still lists ``dask``;
using it without dask installed raises a one-line :class:`fscuc.errors.FscucError`.
"""
from __future__ import annotations

import logging
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

import click

import fscuc
from fscuc.errors import FscucError, ParamError, check_keys, number
from fscuc.protocols import Progress, no_progress

MISSING = "the 'dask' executor needs dask.distributed: pip install 'fscuc[dask]'"

DEFAULTS: dict[str, Any] = {
    "address": None,  # None: start a LocalCluster for each map call
    "n_workers": 2,  # LocalCluster worker processes (not allowed with an address)
    "retries": 2,  # extra attempts for a task that raises or whose worker dies
    "timeout_s": 30.0,  # wait this long to reach the scheduler (dask's own default)
}


def _distributed():
    try:
        import distributed
    except ImportError:
        raise FscucError(MISSING) from None
    return distributed


def _check_address(address: Any) -> str | None:
    if address is None:
        return None
    if not isinstance(address, str) or not address.strip():
        raise ParamError("address", f"expected a scheduler address like tcp://host:8786, got "
                                    f"{address!r}")
    address = address.strip()
    # "host:port" is what dask itself accepts without a scheme (it means tcp://).
    rest = address.split("://", 1)[1] if "://" in address else address
    host, _, port = rest.rpartition(":")
    if "://" not in address and not (host and port.isdigit()):
        raise ParamError("address", f"expected a scheduler address like tcp://host:8786, got "
                                    f"{address!r}")
    return address


def _local_cluster(distributed, p: dict[str, Any]):
    import dask

    # A worker that dies mid-task (crash, OOM kill) makes its tasks "suspicious"; past
    # allowed-failures deaths the scheduler gives up on a task with KilledWorker.  Tie that
    # bound to `retries` so both kinds of failure get the same number of attempts.
    #
    # dask starts workers with MALLOC_TRIM_THRESHOLD_=65536, which makes glibc return every
    # large numpy temporary to the OS: a swing batch then costs ~1.6x the CPU it costs in
    # process.  Keep only the one-thread-per-worker BLAS settings.
    environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
               if k != "MALLOC_TRIM_THRESHOLD_"}
    config = {"distributed.scheduler.allowed-failures": p["retries"],
              "distributed.nanny.pre-spawn-environ": environ}
    with dask.config.set(config), warnings.catch_warnings():
        # Its health-check HTTP server moves off a busy :8787 by itself; no need to warn.
        warnings.filterwarnings("ignore", "Port .* is already in use")
        return distributed.LocalCluster(
            n_workers=p["n_workers"], threads_per_worker=1, processes=True,
            dashboard_address=None, scheduler_port=0,
            silence_logs=logging.CRITICAL)  # task failures come back as results


class DaskExecutor:
    name = "dask"
    version = fscuc.__version__

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """Keys: ``address`` (scheduler, e.g. ``tcp://host:8786``; absent: a LocalCluster),
        ``n_workers`` (LocalCluster workers, >= 1, default 2; not with ``address``: a remote
        cluster has its own), ``retries`` (0-100, default 2), ``timeout_s`` (> 0, default 30:
        connecting to the scheduler).  Idempotent: its output passes it again."""
        _distributed()
        p = dict(params)
        check_keys(p, DEFAULTS)
        address = _check_address(p.get("address"))
        if address is None:
            n_workers = number(p, "n_workers", DEFAULTS["n_workers"], lo=1, integer=True)
        elif p.get("n_workers") is not None:
            raise ParamError("n_workers", "sizes a local cluster; with an address the "
                                          "cluster's own workers run the tasks")
        else:
            n_workers = None
        return {
            "address": address,
            "n_workers": n_workers,
            "retries": number(p, "retries", DEFAULTS["retries"], lo=0, hi=100, integer=True),
            "timeout_s": number(p, "timeout_s", DEFAULTS["timeout_s"], lo=0, lo_open=True),
        }

    def map(self, fn: Callable[[Any], Any], tasks: Iterable[Any], *, jobs: int = 1,
            params: Mapping[str, Any] | None = None,
            progress: Progress = no_progress) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, result_or_exception)`` as tasks finish on the cluster.

        ``jobs`` does not size the cluster (``n_workers`` or the remote cluster does); the
        runner uses it to decide how finely to split simulation batches.  ``progress`` is not
        called: the runner counts finished tasks itself.
        """
        distributed = _distributed()
        p = self.check_params(params or {})
        tasks = list(tasks)
        if not tasks:
            return
        cluster = None
        client = None
        futures: dict[Any, int] = {}
        try:
            if p["address"] is None:
                cluster = _local_cluster(distributed, p)
                client = distributed.Client(cluster, timeout=p["timeout_s"])
            else:
                # On a remote cluster, worker deaths are bounded by that scheduler's own
                # distributed.scheduler.allowed-failures (dask's default: 3).
                try:
                    client = distributed.Client(p["address"], timeout=p["timeout_s"])
                except OSError as exc:  # refused, unknown host, timed out
                    raise FscucError(f"cannot reach the Dask scheduler at {p['address']}: "
                                     f"{exc}") from None
            for i, task in enumerate(tasks):
                futures[client.submit(fn, task, retries=p["retries"], pure=False)] = i
            for fut in distributed.as_completed(list(futures)):
                i = futures[fut]
                try:
                    res = fut.result()
                except Exception as exc:  # the task's own error, KilledWorker or cancelled
                    res = exc
                fut.release()  # the result is here now; let the cluster free its memory
                yield i, res
        finally:
            # Reached on completion, on an exception and when the consumer stops early
            # (GeneratorExit): nothing is left running on a shared cluster.
            pending = [f for f in futures if not f.done()]
            if client is not None:
                try:
                    if pending:
                        client.cancel(pending)
                finally:
                    client.close()
            if cluster is not None:
                cluster.close()


@fscuc.hookimpl
def fscuc_register_executors(register):
    register(DaskExecutor())


@fscuc.hookimpl
def fscuc_add_run_options(register):
    # The values reach DaskExecutor.check_params as "address" and "n_workers".
    register("--address",
             help="Scheduler address for a cluster executor (e.g. tcp://host:8786).")
    register("--workers", "n_workers", type=click.IntRange(1, 4096),
             help="Workers for a local cluster executor.")

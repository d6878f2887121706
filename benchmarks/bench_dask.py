"""Simulation stage on 1 vs 2 Dask workers (LocalCluster), through the runner's own tasks.

    python benchmarks/bench_dask.py [N] [--simulator swing|andes] [--chunks 8] [--seed 0]

Samples N operating points of ieee39-wind (default 200), splits them into ``--chunks``
batches as the runner does, and runs them through ``fscuc.runner.simulate_task`` with the
``dask`` executor on a LocalCluster of 1 and of 2 single-threaded worker processes.  Two walls:

* ``cold``: what one ``fscuc run`` stage pays: the executor starts its own LocalCluster,
  workers import fscuc and its plugins, the batches run, the cluster closes;
* ``warm``: the same batches sent to an already running, already used cluster (``address``),
  i.e. the compute plus Dask's per-task overhead, as on a long-lived cluster.

Labels are checked identical to a serial in-process run.  ``--simulator andes`` needs ANDES
and the ``andes`` plugin (each worker runs ANDES in-process: ``processes = 1``);
swing runs with ``threads = 1`` unless ``--swing-threads`` says otherwise, so one worker is one
core.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np


def simulate_chunk(task: tuple):
    """The runner's ``simulate_task``, plus the worker's CPU seconds for the batch."""
    from fscuc.runner import simulate_task

    c0 = time.process_time()
    labels = simulate_task(task)
    return labels, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("samples", type=int, nargs="?", default=200)
    ap.add_argument("--simulator", default="swing", choices=("swing", "andes"))
    ap.add_argument("--chunks", type=int, default=8, help="batches (runner: 4 per job)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--swing-threads", type=int, default=1,
                    help="swing's own threads per call (its default, 2, already uses 2 cores "
                         "in one process; 1 measures what the workers add)")
    args = ap.parse_args()

    import distributed

    from fscuc.runner import _concat_labels, _take
    from fscuc.system.case import load_system
    from fscuc.system.sampler import sample_operating_points
    from fscuc_dask.plugin import DaskExecutor, _local_cluster

    system = load_system({"case": "ieee39-wind"}, Path("."))
    points = sample_operating_points(system, args.samples, args.seed, {})
    from fscuc.errors import FscucError
    from fscuc.plugins import load_registry

    # Workers look the simulator up in their own registry, by name, as in a real run.
    registry = load_registry()
    if args.simulator not in registry.names("simulator"):
        raise SystemExit(f"simulator {args.simulator!r} is not installed (see `fscuc plugins`)")
    sim = registry.get("simulator", args.simulator)
    try:
        params = sim.check_params({"processes": 1} if args.simulator == "andes"
                                  else {"threads": args.swing_threads})
    except FscucError as exc:
        raise SystemExit(f"--simulator {args.simulator}: {exc}")
    order = np.array_split(np.arange(len(points)), min(args.chunks, len(points)))
    tasks = [(args.simulator, params, system, _take(points, idx)) for idx in order]

    t0 = time.perf_counter()
    serial = sim.simulate(system, points, params)
    serial_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _, _, _, chunk in tasks:  # what a simulator costs per call shows up here
        sim.simulate(system, chunk, params)
    batches_s = time.perf_counter() - t0

    ex = DaskExecutor()
    load0 = os.getloadavg()[0]

    def run(exec_params) -> tuple[float, float, bool]:
        parts, cpu = [None] * len(tasks), 0.0
        t0 = time.perf_counter()
        for i, res in ex.map(simulate_chunk, tasks, jobs=len(tasks), params=exec_params):
            if isinstance(res, BaseException):
                raise res
            parts[i], cpu = res[0], cpu + res[1]
        wall = time.perf_counter() - t0
        labels = _concat_labels(parts, order, len(points))
        same = np.array_equal(labels.nadir_hz, serial.nadir_hz, equal_nan=True) and \
            np.array_equal(labels.converged, serial.converged)
        return wall, cpu, same

    rows = []
    for n_workers in (1, 2):
        cold_s, _, cold_same = run({"n_workers": n_workers})
        # the same workers the executor starts for itself (environment, logging, threads)
        cluster = _local_cluster(distributed, ex.check_params({"n_workers": n_workers}))
        with cluster:
            address = {"address": cluster.scheduler_address}
            run(address)  # warm-up: every worker imports fscuc and loads its registry
            warm_s, cpu_s, warm_same = run(address)
        rows.append((n_workers, cold_s, warm_s, cpu_s, cold_same and warm_same))

    extra = f" (threads = {args.swing_threads})" if args.simulator == "swing" else ""
    print(f"\n{args.simulator}{extra} simulation stage, ieee39-wind, {len(points)} samples in "
          f"{len(tasks)} batches; in-process serial: {serial_s:.2f} s in one batch, "
          f"{batches_s:.2f} s in these batches\n")
    head = ("workers", "cold wall s", "cold speed-up", "warm wall s", "warm speed-up",
            "warm samples/s", "task cpu s", "labels = serial")
    print("  ".join(f"{h:>15}" for h in head))
    cold1, warm1 = rows[0][1], rows[0][2]
    for n, cold, warm, cpu, same in rows:
        cells = (n, f"{cold:.2f}", f"{cold1 / cold:.2f}x", f"{warm:.2f}", f"{warm1 / warm:.2f}x",
                 f"{len(points) / warm:,.{0 if len(points) / warm >= 100 else 2}f}", f"{cpu:.2f}", "yes" if same else "NO")
        print("  ".join(f"{c:>15}" for c in cells))
    # The machine may be shared: with more runnable processes than cores a second worker
    # finds no free core, and no speed-up is possible.
    print(f"\nload average before / after: {load0:.1f} / {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores; task cpu s = worker CPU spent inside the batches")


if __name__ == "__main__":
    main()

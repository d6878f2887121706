"""Throughput of the ``swing`` simulator on ieee39-wind (prints a table).

Targets: 1,676 samples (the paper's dataset size) in <= 2 s, and the every-online-unit
expansion of 1,676 points in <= 10 s, on 2 cores.  Run: ``python benchmarks/bench_swing.py``
(``--repeat N`` keeps the best of N runs).  "cpu s" is the process CPU time: on a machine
shared with other jobs wall time overstates the cost, CPU time does not.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from fscuc.system.case import load_system
from fscuc.system.sampler import expand_contingencies, sample_operating_points
from fscuc_swing.plugin import SwingSimulator

LIMIT_HZ = 49.2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=1676)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    system = load_system({"case": "ieee39-wind"}, Path("."))
    sim = SwingSimulator()
    t0 = time.perf_counter()
    points = sample_operating_points(system, args.samples, args.seed, {})
    t_sample = time.perf_counter() - t0
    every = expand_contingencies(points, "every-online-unit")

    table = Table(title=f"swing on ieee39-wind (seed {args.seed}, best of {args.repeat})")
    for col in ("case", "samples", "wall s", "cpu s", "samples/s", "target", f"< {LIMIT_HZ} Hz",
                "nadir min / median / max Hz", "converged"):
        table.add_column(col, justify="right" if col != "case" else "left")
    table.add_row("sampler", f"{len(points):,}", f"{t_sample:.3f}", "",
                  f"{len(points) / t_sample:,.0f}", "", "", "", "")
    for name, pts, target in (("largest unit", points, 2.0),
                              ("every online unit", every, 10.0)):
        best, cpu, labels = np.inf, np.inf, None
        for _ in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            labels = sim.simulate(system, pts, {})
            best = min(best, time.perf_counter() - t0)
            cpu = min(cpu, time.process_time() - c0)
        nadir = labels.nadir_hz
        table.add_row(name, f"{len(pts):,}", f"{best:.2f}", f"{cpu:.2f}",
                      f"{len(pts) / best:,.0f}",
                      f"<= {target:g} s {'ok' if best <= target else 'MISSED'}",
                      f"{np.mean(nadir < LIMIT_HZ):.1%}",
                      f"{np.nanmin(nadir):.2f} / {np.nanmedian(nadir):.2f} / {np.nanmax(nadir):.2f}",
                      f"{labels.converged.mean():.1%}")
    Console(width=140).print(table)


if __name__ == "__main__":
    main()

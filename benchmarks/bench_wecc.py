"""The wecc179-wind case with both simulators (prints a table).

    python benchmarks/bench_wecc.py [--swing-points 10000] [--andes-points 200] [--processes 2]
        [--load-voltage-exponent 0]

Samples points with the sampler of ``studies/wecc179-wind.toml`` (seed 0) and reports: the
``swing`` time for ``--swing-points`` points (wall and CPU: on a shared machine the wall time
overstates the cost) and its share below 49.2 Hz; the ``andes`` time per point; swing - andes
nadir MAE and bias on ``--andes-points`` points both simulators label.  ``andes`` only gets
points whose DC flows are within the case's branch ratings (the points a UC with the case's
line limits can choose; beyond them no AC power flow exists) and runs, in sample order, until
that many converged or ``--max-tries`` points were tried.  Needs ANDES for the andes rows.
"""
from __future__ import annotations

import argparse
import os
import time
import tomllib
from pathlib import Path

import numpy as np

from fscuc.milp.uc import ptdf
from fscuc.system.case import load_system
from fscuc.system.sampler import sample_operating_points
from fscuc.types import OperatingPoints, System
from fscuc_swing.plugin import SwingSimulator

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "wecc179-wind.toml"
LIMIT_HZ = 49.2
FIELDS = ("commitment", "dispatch_mw", "wind_mw", "load_mw", "tripped")


def sampler_params() -> dict:
    """The study's ``[dataset.sampler]`` table: the case's load range."""
    with open(STUDY, "rb") as fh:
        return tomllib.load(fh)["dataset"]["sampler"]


def within_ratings(system: System, points: OperatingPoints) -> np.ndarray:
    """Points whose DC branch flows are all within the case's ratings."""
    net = system.network
    index = {int(b): i for i, b in enumerate(net.bus)}
    inj = -points.load_mw[:, None] * net.load_share[None, :]
    np.add.at(inj.T, [index[int(b)] for b in system.units.bus], points.dispatch_mw.T)
    np.add.at(inj.T, [index[int(b)] for b in system.wind.bus], points.wind_mw.T)
    flow = inj @ ptdf(net).T
    rating = np.where(net.branch_rating_mw > 0, net.branch_rating_mw, np.inf)
    return np.all(np.abs(flow) <= rating[None, :], axis=1)


def subset(points: OperatingPoints, idx: np.ndarray) -> OperatingPoints:
    return OperatingPoints(*(getattr(points, k)[idx] for k in FIELDS))


def bench_swing(system: System, n: int) -> list[tuple[str, str]]:
    points = sample_operating_points(system, n, 0, sampler_params())
    t0, c0 = time.perf_counter(), time.process_time()
    labels = SwingSimulator().simulate(system, points, {})
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return [(f"swing: {n:,} points, wall s", f"{wall:.2f}"),
            (f"swing: {n:,} points, CPU s (2 threads)", f"{cpu:.2f}"),
            ("swing: converged share", f"{labels.converged.mean():.3f}"),
            (f"swing: share below {LIMIT_HZ} Hz", f"{np.mean(labels.nadir_hz < LIMIT_HZ):.3f}")]


def bench_andes(system: System, want: int, max_tries: int, processes: int,
                load_exp: float | None = None) -> list[tuple[str, str]]:
    from fscuc_andes.plugin import AndesSimulator  # noqa: PLC0415 - needs ANDES

    points = sample_operating_points(system, 8 * max_tries, 0, sampler_params())
    ok = within_ratings(system, points)
    cand = np.flatnonzero(ok)[:max_tries]
    swing, andes = SwingSimulator(), AndesSimulator()
    both_s, both_a, tried, walls = [], [], 0, []
    t0 = time.perf_counter()
    for start in range(0, len(cand), 4 * want):
        pts = subset(points, cand[start:start + 4 * want])
        extra = {} if load_exp is None else {"load_voltage_exponent": load_exp}
        la = andes.simulate(system, pts, {"processes": processes, **extra})
        ls = swing.simulate(system, pts, {})
        good = la.converged & ls.converged
        tried += len(pts)
        walls.append(la.wall_s)
        both_s += ls.nadir_hz[good].tolist()
        both_a += la.nadir_hz[good].tolist()
        if len(both_s) >= want:
            break
    wall = time.perf_counter() - t0
    s, a = np.array(both_s[:want]), np.array(both_a[:want])
    e = s - a
    return [("points within the branch ratings (of sampled)", f"{ok.mean():.3f}"),
            ("andes: points tried / converged share", f"{tried} / {len(both_s) / tried:.3f}"),
            ("andes: wall s per point (batch wall / tried)", f"{wall / tried:.2f}"),
            ("andes: worker s per point, mean", f"{np.concatenate(walls).mean():.2f}"),
            (f"nadir swing - andes on {len(e)} points: MAE Hz", f"{np.abs(e).mean():.3f}"),
            ("  ... bias Hz (mean swing - andes)", f"{e.mean():+.3f}"),
            ("  ... max |error| Hz", f"{np.abs(e).max():.3f}"),
            (f"  ... share below {LIMIT_HZ} Hz: swing / andes",
             f"{np.mean(s < LIMIT_HZ):.3f} / {np.mean(a < LIMIT_HZ):.3f}")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--swing-points", type=int, default=10_000)
    ap.add_argument("--andes-points", type=int, default=200)
    ap.add_argument("--max-tries", type=int, default=1200)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--no-andes", action="store_true")
    ap.add_argument("--load-voltage-exponent", type=float, default=None,
                    help="andes' load_voltage_exponent (default: the case's, 2 on wecc)")
    args = ap.parse_args()
    system = load_system({"case": "wecc179-wind"})
    rows = bench_swing(system, args.swing_points)
    if not args.no_andes:
        rows += bench_andes(system, args.andes_points, args.max_tries, args.processes,
                            args.load_voltage_exponent)
    print(f"\nwecc179-wind (29 units, 131 buses), load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs")
    width = max(len(k) for k, _ in rows)
    print(f"{'quantity':<{width}}  value\n{'-' * width}  {'-' * 12}")
    for key, value in rows:
        print(f"{key:<{width}}  {value}")


if __name__ == "__main__":
    main()

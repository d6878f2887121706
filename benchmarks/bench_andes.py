"""ANDES cost and swing-vs-ANDES fidelity on the same sampled operating points.

    python benchmarks/bench_andes.py [N] [--processes 2] [--seed 0]

Samples N points of ieee39-wind (default 200), labels them with ``swing`` and with ``andes``
(``processes`` workers) and prints two tables: the ANDES cost (s/sample, samples/h, and the
1,676-sample time extrapolated from the measured rate) and, for the points both simulators
converged on, MAE / bias (mean swing - andes) / max error / correlation of every label.
Needs ANDES (``pip install 'fscuc[andes]'``).
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

from fscuc.plugins import load_registry
from fscuc.system.case import load_system
from fscuc.system.sampler import sample_operating_points

PAPER_SAMPLES = 1676
LIMIT_HZ = 49.2  # the paper's 0.8 Hz criterion


def simulator(name: str):
    """The registered component, or (before the entry point exists) the module's own."""
    reg = load_registry()
    if name in reg.names("simulator"):
        return reg.get("simulator", name)
    if name == "andes":
        try:
            from fscuc_andes.plugin import AndesSimulator  # noqa: PLC0415
        except ImportError:  # the editable install predates the package
            sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "plugins"))
            from fscuc_andes.plugin import AndesSimulator  # noqa: PLC0415

        return AndesSimulator()
    raise SystemExit(f"simulator {name!r} is not registered")


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (the ANDES workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def row(cells, widths):
    return "  ".join(f"{c:>{w}}" if i else f"{c:<{w}}" for i, (c, w) in enumerate(zip(cells, widths)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", nargs="?", type=int, default=200)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    system = load_system({"case": "ieee39-wind"}, Path("."))
    points = sample_operating_points(system, args.n, seed=args.seed)
    swing, andes = simulator("swing"), simulator("andes")

    t0 = time.perf_counter()
    ls = swing.simulate(system, points, {})
    swing_s = time.perf_counter() - t0
    cpu0 = _cpu_s()
    t0 = time.perf_counter()
    la = andes.simulate(system, points, {"processes": args.processes})
    andes_s = time.perf_counter() - t0
    cpu = _cpu_s() - cpu0  # this process plus the (joined) workers

    n = len(points)
    per = andes_s / n
    cpu_per = cpu / n
    load = os.getloadavg()[0]
    print(f"\nANDES cost: {n} samples, {args.processes} processes, ANDES {andes.version}, "
          f"load average {load:.1f} on {os.cpu_count()} CPUs")
    w = (50, 12)
    print(row(("quantity", "value"), w))
    print(row(("-" * 50, "-" * 12), w))
    for name, val in (
        ("wall s / sample (batch wall / N)", f"{per:.3f}"),
        ("samples / h", f"{3600 / per:.0f}"),
        ("CPU s / sample (all processes)", f"{cpu_per:.3f}"),
        ("worker wall s / sample, mean", f"{la.wall_s.mean():.3f}"),
        ("  ... median / max", f"{np.median(la.wall_s):.2f} / {la.wall_s.max():.2f}"),
        (f"{PAPER_SAMPLES} samples at the measured wall rate (min)",
         f"{PAPER_SAMPLES * per / 60:.1f}"),
        (f"{PAPER_SAMPLES} samples on {args.processes} free cores, from CPU s (min)",
         f"{PAPER_SAMPLES * cpu_per / args.processes / 60:.1f}"),
        ("andes converged share", f"{la.converged.mean():.3f}"),
        ("swing converged share", f"{ls.converged.mean():.3f}"),
        ("swing wall s (whole batch)", f"{swing_s:.2f}"),
    ):
        print(row((name, val), w))

    both = la.converged & ls.converged
    print(f"\nswing vs andes on {int(both.sum())} points both converged "
          f"(error = swing - andes)")
    w = (14, 8, 8, 8, 8, 9, 9)
    print(row(("label", "MAE", "bias", "max|e|", "corr", "andes lo", "andes hi"), w))
    print(row(tuple("-" * k for k in w), w))
    for key in ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s"):
        a, s = getattr(la, key)[both], getattr(ls, key)[both]
        e = s - a
        corr = np.corrcoef(s, a)[0, 1] if both.sum() > 2 and a.std() > 0 else float("nan")
        print(row((key, f"{np.abs(e).mean():.4f}", f"{e.mean():+.4f}",
                   f"{np.abs(e).max():.4f}", f"{corr:.4f}", f"{a.min():.3f}",
                   f"{a.max():.3f}"), w))
    sa, ss = la.nadir_hz[both] >= LIMIT_HZ, ls.nadir_hz[both] >= LIMIT_HZ
    print(f"\nsecure at {LIMIT_HZ} Hz: andes {sa.mean():.3f}, swing {ss.mean():.3f}, "
          f"agree {np.mean(sa == ss):.3f}; swing says secure where andes does not: "
          f"{int((ss & ~sa).sum())}")
    same_bus = np.mean(la.nadir_bus[both] == ls.nadir_bus[both])
    print(f"nadir at the same bus: {same_bus:.3f}")

    # The worst disagreements, with what characterises the point.
    idx = np.flatnonzero(both)
    worst = idx[np.argsort(-np.abs(ls.nadir_hz[idx] - la.nadir_hz[idx]))[:5]]
    rows = np.arange(n)
    p_trip = points.dispatch_mw[rows, points.tripped]
    stay = points.commitment.astype(bool).copy()
    stay[rows, points.tripped] = False
    head = (stay * (system.units.gov_pmax_pu * system.units.pmax_mw - points.dispatch_mw)
            ).sum(axis=1)
    print("\nworst nadir disagreements")
    w = (5, 8, 8, 8, 8, 8, 8, 7, 7)
    print(row(("point", "swing", "andes", "load MW", "wind MW", "trip MW", "head MW", "units",
               "bus s/a"), w))
    for i in worst:
        print(row((str(i), f"{ls.nadir_hz[i]:.3f}", f"{la.nadir_hz[i]:.3f}",
                   f"{points.load_mw[i]:.0f}", f"{points.wind_mw[i].sum():.0f}",
                   f"{p_trip[i]:.0f}", f"{head[i]:.0f}", str(int(points.commitment[i].sum())),
                   f"{ls.nadir_bus[i]}/{la.nadir_bus[i]}"), w))


if __name__ == "__main__":
    main()

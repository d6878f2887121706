"""The headroom-features targets (issue 16), one solve per row, as one table.

Targets: with ``feature_set = "headroom"``, every-online-unit [8] proven optimal within 60 s,
[32] gap <= 1 % at 300 s; largest-unit [32] gap <= 1 % at 300 s; exactness <= 1e-6 Hz.
Each row also re-simulates the schedule's trips with ``swing`` (near ties included) and
prints the violation hours, the number the tool exists for.

Networks: the ``mlp`` predictor (MSE) on ``swing`` labels of 3,000 operating points drawn
with ``headroom_rule = "mixed"`` (seed 0; every online unit tripped for every-online-unit),
``shape`` free or concave-dispatch; the default day (3-7 GW); ``[uc]`` defaults, 2 threads.

    python benchmarks/bench_headroom.py --only eou:8 --shapes concave-dispatch --scale 0.2
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

import bench_milp as bm  # noqa: E402

from fscuc.closedloop import schedule_points  # noqa: E402
from fscuc.plugins import load_registry  # noqa: E402
from fscuc.system.features import features  # noqa: E402
from fscuc.system.sampler import (check_sampler_params, expand_contingencies,  # noqa: E402
                                  sample_operating_points)

# (short criterion, hidden, time limit s, gap target) — gap 1e-4 = "proven optimal"
TARGETS = [
    ("eou", "8", 60.0, 1e-4),
    ("eou", "32", 300.0, 0.01),
    ("lu", "32", 300.0, 0.01),
]


def headroom_data(system, criterion: str, n: int = 3000, seed: int = 0):
    pts = sample_operating_points(system, n, seed, check_sampler_params({"headroom_rule":
                                                                         "mixed"}))
    if criterion == "every-online-unit":
        pts = expand_contingencies(pts, "every-online-unit")
    reg = load_registry()
    sim = reg.get("simulator", "swing")
    lab = sim.simulate(system, pts, sim.check_params({}))
    ok = lab.converged
    x = features(pts.commitment[ok], pts.dispatch_mw[ok], pts.tripped[ok],
                 feature_set="headroom", load_mw=pts.load_mw[ok],
                 pmax_mw=system.units.pmax_mw)
    return x, lab.nadir_hz[ok], reg


def train(reg, system, x, y, hidden: list[int], shape: str):
    mlp = reg.get("predictor", "mlp")
    params = mlp.check_params({"hidden": hidden, "shape": shape, "epochs": 300})
    cut = int(0.85 * len(y))
    return mlp.fit(x[:cut], y[:cut], x[cut:], y[cut:], params=params,
                   loss=reg.get("loss", "mse").make({}), limit_hz=49.2, system=system, seed=0)


def violation_hours(reg, system, day, sol, criterion: str) -> str:
    if sol.commitment is None:
        return "-"
    hour, pts = schedule_points(system, day, sol.commitment, sol.dispatch_mw, sol.shed_mw,
                                sol.wind_used_mw, criterion=criterion)
    sim = reg.get("simulator", "swing")
    lab = sim.simulate(system, pts, sim.check_params({}))
    bad = lab.converged & (lab.nadir_hz < 49.2)
    return f"{len(np.unique(hour[bad]))}/{len(np.unique(hour))}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--backends", default="cbc")
    ap.add_argument("--only", default="", help="e.g. eou:8,lu:32 (default: every target)")
    ap.add_argument("--shapes", default="concave-dispatch,free")
    ap.add_argument("--formulations", default="check,tight")
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every time limit")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    system, day = bm.ieee39_day()
    print(f"{'criterion':17} {'net':4} {'shape':16} {'form':5} {'solver':6} {'limit':>6} "
          f"{'status':9} {'wall s':>7} {'gap %':>7} {'objective':>10} {'bins':>6} "
          f"{'exact':>8} {'viol h':>6}  verdict")
    data: dict = {}
    for criterion, net, limit, target in bm.selected(TARGETS, args.only):
        if criterion not in data:
            data[criterion] = headroom_data(system, criterion)
        x, y, reg = data[criterion]
        lim = limit * args.scale
        for shape in args.shapes.split(","):
            model = train(reg, system, x, y, [int(h) for h in net.split("-")], shape)
            for form in args.formulations.split(","):
                for bname in args.backends.split(","):
                    sol = bm.solve(system, day, model, {"criterion": criterion,
                                                        "time_limit_s": lim,
                                                        "threads": args.threads,
                                                        "formulation": form}, bname)
                    _print_row(criterion, net, shape, form, bname, lim, sol, target,
                               args.scale != 1.0, violation_hours(reg, system, day, sol,
                                                                  criterion))
    return 0


def _print_row(criterion, net, shape, form, bname, lim, sol, target, scaled, viol) -> None:
    gap = sol.gap
    verdict = bm.verdict(sol, target, lim, scaled, exact=True)
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    print(f"{criterion:17} {net:4} {shape:16} {sol.info.get('formulation', form):5} "
          f"{bname:6} {lim:6.0f} {sol.status:9} {sol.wall_s:7.1f} "
          f"{fmt(None if gap is None else 100 * gap, '7.3f'):>7} "
          f"{fmt(sol.objective, '10.0f'):>10} {sol.n_binaries:6d} "
          f"{fmt(sol.exactness_err, '8.1e'):>8} {viol:>6}  {verdict}", flush=True)


if __name__ == "__main__":
    sys.exit(main())

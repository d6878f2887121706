"""The 29-unit UC targets of issue 20 (bigger systems), one solve per row, as one table.

Targets, on ``wecc179-wind`` with a [32] network: every-online-unit and largest-unit, first
feasible schedule <= 60 s, gap <= 1 % at 300 s, exactness <= 1e-6 Hz.  Case (a) (no
constraint) is a row too: the gap the plain 29-unit UC leaves is the floor of the others.

Network: the ``bench_milp`` MSE MLP on ``swing`` labels of ``--samples`` operating points
drawn with the sampler of ``studies/wecc179-wind.toml`` (seed 0; every online unit tripped for
every-online-unit); the UC day of that study; ``[uc]`` defaults, 2 threads.  Each row also
re-simulates the schedule's trips by ``swing`` and prints the violation hours.

    python benchmarks/bench_large.py --only lu:32 --scale 0.2

Session 23 (CBC's preprocessing off for the masters, then swaps in the local search;
headroom copies with certified envelopes, docs/milp.md):

    row                 solver  status    wall s  first s  gap %   objective   exact    viol h
    every-online [32]   cbc     feasible   299.6      0.4  0.961  15,833,821  0        23/24
    largest-unit [32]   cbc     feasible   300.4      0.3  0.610  15,567,574  0        21/24
    every-online [32]   cbc     feasible   300.1      0.4  1.079  15,853,425  0        22/24  (no swaps)
    largest-unit [32]   cbc     feasible   300.0      0.3  0.466  15,544,105  0        21/24  (no swaps)

``--feature-set headroom`` on the same code (a script printing the solve's info, the same
network): every-online [32] 3.082 % (16,059,551), largest-unit [32] 4.221 % (16,146,963).

Measured (session 22, 2 idle cores; ``check`` beyond 12 units is branch-and-check with
certified cuts, nothing enumerated, envelopes certified per group of hours over the region
their balance implies; violation hours by ``swing``).  Final code (with the local search),
and the code before it (region envelopes only):

    row                 solver  status    wall s  first s  gap %   objective   exact    viol h
    every-online [32]   cbc     feasible   299.7      0.4  1.127  15,853,425  0        22/24
    largest-unit [32]   cbc     feasible   300.0      0.4  0.669  15,577,616  0        21/24
    every-online [32]   highs   feasible   300.1      0.4  0.917  15,842,421  0        23/24
    every-online [32]   cbc     feasible   299.6      0.4  1.134  15,862,427  0        22/24  (before)
    largest-unit [32]   cbc     feasible   300.2      0.3  0.481  15,545,684  0        21/24  (before)

Session 21 (certified over the whole cube): every-online 1.466 %, largest-unit 0.936 %.
``--feature-set headroom`` (check-lazy beyond 12 units), session 22: every-online [32]
3.676 % (16,059,551), largest-unit [32] 4.221 % (16,146,963), exactness 0.

Session 11 (``tight`` then): case (a) CBC 0.258 %, HiGHS optimal in 12.2 s (15,498,251);
every-online [32] CBC 3.242 %, HiGHS 1.991 %; largest-unit [32] CBC 14.537 %, HiGHS 0.709 %.
Both targets are met on CBC now (session 23; docs/milp.md); the networks' violation hours
are the dataset's (n-1 sampled points, MAE 0.011-0.018 Hz), not the MILP's.
"""
from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

import bench_milp as bm  # noqa: E402
from bench_headroom import train, violation_hours  # noqa: E402

from fscuc.plugins import load_registry  # noqa: E402
from fscuc.system.case import load_system  # noqa: E402
from fscuc.system.day import make_day  # noqa: E402
from fscuc.system.features import features  # noqa: E402
from fscuc.system.sampler import (check_sampler_params, expand_contingencies,  # noqa: E402
                                  sample_operating_points)

STUDY = Path(__file__).resolve().parents[1] / "studies" / "wecc179-wind.toml"
# (short criterion, hidden, time limit s, gap target); "none" is case (a)
TARGETS = [
    ("none", "-", 300.0, 0.01),
    ("eou", "32", 300.0, 0.01),
    ("lu", "32", 300.0, 0.01),
]
FIRST_FEASIBLE_S = 60.0


def case_and_day():
    with open(STUDY, "rb") as fh:
        study = tomllib.load(fh)
    system = load_system(study["system"])
    return system, make_day(system, study["uc"]["day"]), study["dataset"]["sampler"]


def dataset(system, sampler: dict, criterion: str, n: int, seed: int = 0,
            feature_set: str = "paper"):
    pts = sample_operating_points(system, n, seed, check_sampler_params(sampler))
    if criterion == "every-online-unit":
        pts = expand_contingencies(pts, "every-online-unit")
    sim = bm._simulator()
    lab = sim.simulate(system, pts, sim.check_params({}))
    ok = lab.converged
    extra = {} if feature_set == "paper" else \
        {"load_mw": pts.load_mw[ok], "pmax_mw": system.units.pmax_mw}
    x = features(pts.commitment[ok], pts.dispatch_mw[ok], pts.tripped[ok],
                 feature_set=feature_set, **extra)
    return x, lab.nadir_hz[ok]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--backends", default="cbc,highs")
    ap.add_argument("--only", default="", help="e.g. none,eou:32,lu:32 (none: case (a); default: "
                                                "every target)")
    ap.add_argument("--formulations", default="check")
    ap.add_argument("--samples", type=int, default=1676)
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every time limit")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--feature-set", default="paper", choices=["paper", "headroom"],
                    help="headroom: the mlp plugin's MSE network on the headroom features "
                         "(check runs as check-lazy beyond 12 units)")
    args = ap.parse_args(argv)
    system, day, sampler = case_and_day()
    reg = load_registry()
    bm.CRITERION.setdefault("none", "largest-unit")
    print(f"{'criterion':17} {'net':4} {'form':10} {'solver':6} {'limit':>6} {'status':9} "
          f"{'wall s':>7} {'first s':>7} {'gap %':>7} {'objective':>11} {'bins':>6} "
          f"{'exact':>8} {'MAE Hz':>6} {'viol h':>6}  verdict")
    data: dict = {}
    for short, net, limit, target in TARGETS:
        if args.only and f"{short}:{net}" not in args.only.split(",") and \
                short not in args.only.split(","):  # "none": case (a)
            continue
        criterion = bm.CRITERION[short]
        model = None
        if short != "none":
            if criterion not in data:
                data[criterion] = dataset(system, sampler, criterion, args.samples,
                                          feature_set=args.feature_set)
            x, y = data[criterion]
            hidden = [int(h) for h in net.split("-")]
            if args.feature_set == "paper":
                model = bm.train_mlp(x, y, hidden)
            else:
                model = train(reg, system, x, y, hidden, "free")
                model.info["mae_hz"] = float(np.abs(model.forward(x) - y).mean())
        lim = limit * args.scale
        for form in args.formulations.split(","):
            for bname in args.backends.split(","):
                sol = bm.solve(system, day, model, {"criterion": criterion, "time_limit_s": lim,
                                                    "threads": args.threads,
                                                    "formulation": form}, bname)
                viol = violation_hours(reg, system, day, sol, criterion)
                _print_row(short, criterion, net, form, bname, lim, sol, target,
                           args.scale != 1.0, viol, model)
    return 0


def _print_row(short, criterion, net, form, bname, lim, sol, target, scaled, viol,
               model) -> None:
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    verdict = bm.verdict(sol, target, lim, scaled, exact=model is not None)
    first = sol.first_incumbent_s
    if not scaled and verdict == "met" and model is not None and \
            (first is None or first > FIRST_FEASIBLE_S):
        verdict = "NOT met (first feasible)"
    name = "none (case a)" if short == "none" else criterion
    mae = "-" if model is None else f"{model.info['mae_hz']:6.3f}"
    print(f"{name:17} {net:4} {sol.info.get('formulation', form):10} {bname:6} {lim:6.0f} "
          f"{sol.status:9} {sol.wall_s:7.1f} {fmt(first, '7.1f'):>7} "
          f"{fmt(None if sol.gap is None else 100 * sol.gap, '7.3f'):>7} "
          f"{fmt(sol.objective, '11.0f'):>11} {sol.n_binaries:6d} "
          f"{fmt(sol.exactness_err, '8.1e'):>8} {mae:>6} {viol:>6}  {verdict}", flush=True)


if __name__ == "__main__":
    sys.exit(main())

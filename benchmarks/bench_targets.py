"""The speed targets of the MILP issues, each checked by one solve, as one table.

Issue 5 (largest-unit, the paper's criterion): 8 neurons proven optimal (gap <= 0.01 %)
within 300 s; 32 neurons gap <= 1 % at 300 s; 128 neurons gap <= 2 % at 1000 s.
Issue 9 (every-online-unit): 8 neurons optimal within 10 s; [16, 16] optimal within 120 s;
32 neurons gap <= 0.5 % at 300 s.

Networks and data as in ``bench_milp.py`` (plain-MSE torch MLPs on ``swing`` labels of
3,000 sampled operating points, seed 0), default ``[uc]`` settings, 2 threads, each row
with ``check`` (branch-and-check) and ``tight`` (the network embedded; ``--formulations``).  ``--only`` picks rows by criterion prefix and net, e.g.
``--only eou:8,lu:32``; ``--scale 0.2`` shortens every limit for a quick look (targets are
then not judged).

    python benchmarks/bench_targets.py --backends cbc,highs
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import bench_milp as bm  # noqa: E402


# (short criterion, net, time limit s, gap target) — gap 1e-4 = "proven optimal"
TARGETS = [
    ("lu", "8", 300.0, 1e-4),
    ("lu", "32", 300.0, 0.01),
    ("lu", "128", 1000.0, 0.02),
    ("eou", "8", 10.0, 1e-4),
    ("eou", "16-16", 120.0, 1e-4),
    ("eou", "32", 300.0, 0.005),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--backends", default="cbc,highs")
    ap.add_argument("--only", default="", help="e.g. eou:8,lu:32 (default: every target)")
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every time limit")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--formulations", default="check,tight")
    args = ap.parse_args(argv)
    system, day = bm.ieee39_day()
    print(f"{'criterion':17} {'net':6} {'form':5} {'solver':6} {'limit s':>7} {'target':>12} "
          f"{'status':9} {'wall s':>7} {'gap %':>7} {'objective':>10} {'bins':>6} "
          f"{'exact Hz':>8}  verdict")
    data: dict = {}
    for criterion, net, limit, target in bm.selected(TARGETS, args.only):
        if criterion not in data:
            data[criterion] = bm.dataset(system, criterion, 3000)
        model = bm.train_mlp(*data[criterion], [int(h) for h in net.split("-")])
        lim = limit * args.scale
        forms = args.formulations.split(",")
        for form, bname in [(f, b) for f in forms for b in args.backends.split(",")]:
            sol = bm.solve(system, day, model, {"criterion": criterion, "time_limit_s": lim,
                                                "threads": args.threads, "formulation": form},
                           bname)
            gap = sol.gap
            want = "optimal" if target <= 1e-4 else f"gap<={100 * target:g}%"
            verdict = bm.verdict(sol, target, lim, args.scale != 1.0)
            fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
            print(f"{criterion:17} {net:6} {form:5} {bname:6} {lim:7.0f} {want:>12} {sol.status:9} "
                  f"{sol.wall_s:7.1f} {fmt(None if gap is None else 100 * gap, '7.3f'):>7} "
                  f"{fmt(sol.objective, '10.0f'):>10} {sol.n_binaries:6d} "
                  f"{fmt(sol.exactness_err, '8.1e'):>8}  {verdict}", flush=True)
            if sol.status == "error":
                print("    " + sol.message.replace("\n", "\n    "), flush=True)
            for key in ("start_error", "shed_cap_error", "check_fallback"):
                if key in sol.info:
                    print(f"    {key}: {sol.info[key]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

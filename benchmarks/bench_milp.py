"""Benchmark the UC MILP with embedded networks: ``paper`` vs ``tight`` formulations, both
criteria, CBC and HiGHS, on networks sized like the paper's Tables 2-3.

Networks: a plain-MSE torch MLP trained for a few hundred full-batch Adam epochs on operating
points from :func:`fscuc.system.sampler.sample_operating_points` labelled by the ``swing``
simulator (plugins/fscuc_swing); input standardisation is folded into the first layer, so the
TrainedModel maps raw eq. (2) features.  Limit 49.2 Hz (0.8 Hz below 50 Hz, as in the paper).

    python benchmarks/bench_milp.py --time-limit 60 --nets 2,4,8,32 --backends cbc,highs

Columns: status, wall s, time of the first incumbent (the MIP start's, or HiGHS's callback),
time to 1 % gap (HiGHS's bound log; for CBC, which gives no progress log, the wall time when
the final gap is within 1 %), gap at the limit, root LP bound, objective, binaries, neurons
folded / total (folded = stable by the per-copy bounds, or in a copy presolved away), copies
whose unit is fixed off / mu fixed to 0 ("off"), exactness error (Hz).  ``--tenth`` adds a
run of each of our formulations (every one listed but ``paper``) at a tenth of the limit and
checks it against the paper formulation's gap at the full limit.  ``--nets tables`` runs
every network of the paper's Tables 2 and 3.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from fscuc.runner import solve_task
from fscuc.system.case import load_system
from fscuc.system.day import make_day
from fscuc.system.features import features
from fscuc.system.sampler import expand_contingencies, sample_operating_points
from fscuc.types import Layer, TrainedModel

LIMIT_HZ = 49.2
#: Table 2 (single hidden layer) and Table 3 (32 neurons in 1-3 layers) of the paper
TABLE_NETS = "2,4,8,32,128,16-16,24-8,8-24,16-8-8,8-16-8,16-12-4,12-16-4"


CRITERION = {"lu": "largest-unit", "eou": "every-online-unit"}


def selected(targets, only: str):
    """The ``(criterion, net, limit s, gap target)`` rows of ``targets`` (short criterion
    names) that ``--only`` picks, e.g. ``eou:8,lu:32`` (empty: all)."""
    pick = {tuple(x.split(":")) for x in only.split(",") if x}
    for crit, net, limit, target in targets:
        if not pick or (crit, net) in pick:
            yield CRITERION[crit], net, limit, target


def verdict(sol, target: float, limit_s: float, scaled: bool, exact: bool = False) -> str:
    """Whether one solve meets its gap target within its time limit (5 % slack; with
    ``exact``, also the 1e-6 Hz exactness); a scaled limit is not judged."""
    if scaled:
        return "(scaled: not judged)"
    if sol.gap is None:
        return "NOT met (no incumbent)"
    met = sol.gap <= target + 1e-12 and sol.wall_s <= limit_s * 1.05
    if exact:
        met = met and (sol.exactness_err or 0.0) <= 1e-6
    return "met" if met else "NOT met"


def ieee39_day():
    """The ``ieee39-wind`` case and its default UC day."""
    system = load_system({"case": "ieee39-wind"}, Path("."))
    return system, make_day(system, {})


def solve(system, day, model, settings: dict, backend: str):
    """One solve in a child process, as a study runs it: a native solver abort becomes a
    row with status ``error`` instead of the end of the benchmark."""
    return solve_task({"system": system, "day": day, "uc": settings, "backend": backend,
                       "model": model})


def _simulator():
    import fscuc_swing.plugin as sp
    for v in vars(sp).values():
        if isinstance(v, type) and getattr(v, "name", None) == "swing":
            return v()
    raise RuntimeError("swing simulator not found")


def dataset(system, criterion: str, n: int = 3000, seed: int = 0):
    pts = sample_operating_points(system, n, seed)
    if criterion == "every-online-unit":
        pts = expand_contingencies(pts, "every-online-unit")
    sim = _simulator()
    lab = sim.simulate(system, pts, sim.check_params({}))
    ok = lab.converged
    x = features(pts.commitment[ok], pts.dispatch_mw[ok], pts.tripped[ok])
    return x, lab.nadir_hz[ok]


def train_mlp(x: np.ndarray, y: np.ndarray, hidden: list[int], seed: int = 0,
              epochs: int = 400) -> TrainedModel:
    import torch
    torch.manual_seed(seed)
    mu, sd = x.mean(0), x.std(0)
    # A constant feature (a unit never tripped in the data) must not get a 1/0 weight.
    sd = np.where(sd < 1e-6, 1.0, sd)
    ym, ys = y.mean(), y.std() + 1e-9
    xt = torch.tensor((x - mu) / sd, dtype=torch.float32)
    yt = torch.tensor((y - ym) / ys, dtype=torch.float32)[:, None]
    mods, n_in = [], x.shape[1]
    for h in hidden:
        mods += [torch.nn.Linear(n_in, h), torch.nn.ReLU()]
        n_in = h
    mods.append(torch.nn.Linear(n_in, 1))
    net = torch.nn.Sequential(*mods)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(epochs):
        opt.zero_grad()
        loss = torch.mean((net(xt) - yt) ** 2)
        loss.backward()
        opt.step()
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    layers = []
    for i, m in enumerate(lin):
        w = m.weight.detach().double().numpy().copy()
        b = m.bias.detach().double().numpy().copy()
        if i == 0:  # fold the input standardisation
            b = b - w @ (mu / sd)
            w = w / sd[None, :]
        if i == len(lin) - 1:  # and the output one
            w, b = w * ys, b * ys + ym
        layers.append(Layer(w, b))
    model = TrainedModel("bench-mlp", layers, "nadir_hz", LIMIT_HZ)
    pred = model.forward(x)
    model.info["mae_hz"] = float(np.abs(pred - y).mean())
    return model


def _row(criterion, net_name, form, bname, limit, sol, model) -> str:
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    t1 = _time_to_gap(sol, 0.01)
    return (f"{criterion:17} {net_name:8} {form:5} {bname:5} {limit:5.0f} {sol.status:24} "
            f"{sol.wall_s:6.1f} {fmt(sol.first_incumbent_s, '6.1f'):>6} {fmt(t1, '6.1f'):>6} "
            f"{fmt(None if sol.gap is None else 100 * sol.gap, '7.3f'):>7} "
            f"{fmt(sol.root_lp, '10.0f'):>10} {fmt(sol.objective, '10.0f'):>10} "
            f"{sol.n_binaries:5d} {sol.neurons_folded:5d}/{sol.neurons_total:<5d} "
            f"{sol.info.get('units_fixed_off', 0):4d} "
            f"{fmt(sol.exactness_err, '8.1e'):>8} {model.info['mae_hz']:6.3f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--nets", default="2,4,8,32,128,16-16,24-8")
    ap.add_argument("--backends", default="cbc,highs")
    ap.add_argument("--formulations", default="paper,tight")
    ap.add_argument("--criteria", default="largest-unit,every-online-unit")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--tenth", action="store_true",
                    help="also run our formulations at a tenth of the limit: do they reach "
                         "the paper formulation's final gap in 1/10 of the time?")
    ap.add_argument("--tenth-only", action="store_true",
                    help="with --tenth: run our formulations only at the tenth of the limit")
    ap.add_argument("--verbose", action="store_true",
                    help="print where each solve's time went (start, build, cut rounds, "
                         "and each branch-and-check round)")
    args = ap.parse_args(argv)
    if args.nets == "tables":
        args.nets = TABLE_NETS
    ours = [f for f in args.formulations.split(",") if f != "paper"]
    system = load_system({"case": "ieee39-wind"}, Path("."))
    day = make_day(system, {})
    header = (f"{'criterion':17} {'net':8} {'form':5} {'solver':5} {'limit':>5} {'status':24} "
              f"{'wall':>6} {'t_inc':>6} {'t1%':>6} {'gap%':>7} {'rootLP':>10} "
              f"{'objective':>10} {'bins':>5} {'folded':>11} {'off':>4} {'exact':>8} {'MAE':>6}")
    print(header)
    print("-" * len(header))
    data = {}
    summary = []
    for criterion in args.criteria.split(","):
        if criterion not in data:
            data[criterion] = dataset(system, criterion, args.samples)
        x, y = data[criterion]
        for net_name in args.nets.split(","):
            hidden = [int(h) for h in net_name.split("-")]
            model = train_mlp(x, y, hidden)
            for bname in args.backends.split(","):
                gaps = {}
                runs = [(f, args.time_limit) for f in args.formulations.split(",")
                        if not (args.tenth and args.tenth_only and f in ours)]
                if args.tenth:
                    runs += [(f, args.time_limit / 10) for f in ours]
                for form, limit in runs:
                    sol = solve(system, day, model,
                                {"criterion": criterion, "formulation": form,
                                 "time_limit_s": limit, "threads": args.threads}, bname)
                    gaps[(form, limit)] = sol.gap
                    print(_row(criterion, net_name, form, bname, limit, sol, model), flush=True)
                    if sol.status == "error":
                        print("    " + sol.message.replace("\n", "\n    "), flush=True)
                    if args.verbose:
                        _explain(sol)
                p = gaps.get(("paper", args.time_limit))
                for f in ours if args.tenth and ("paper", args.time_limit) in gaps else []:
                    q = gaps.get((f, args.time_limit / 10))
                    ok = q is not None and (p is None or q <= p + 1e-9)
                    summary.append(f"{criterion:17} {net_name:8} {bname:5} paper gap "
                                   f"{'-' if p is None else f'{100 * p:.3f} %'} at "
                                   f"{args.time_limit:.0f} s; {f} gap "
                                   f"{'-' if q is None else f'{100 * q:.3f} %'} at "
                                   f"{args.time_limit / 10:.0f} s -> "
                                   f"{'reached' if ok else 'NOT reached'}")
    if summary:
        print("\n1/10-time check (ours at limit/10 vs paper at the limit):")
        print("\n".join(summary))
    return 0


def _explain(sol) -> None:
    info = sol.info
    keys = ("start_s", "shed_cap_s", "build_s", "cut_s", "hull_s", "root_lp_s",
            "stricter_start_s", "solver_offset_s", "check_cuts", "secure_sets_with_gaps",
            "incumbent_from", "check_fallback")
    print("    " + ", ".join(f"{k}={info[k]:.2f}" if isinstance(info.get(k), float)
                             else f"{k}={info[k]}" for k in keys if k in info), flush=True)
    for r in info.get("check_rounds", []):
        print(f"    round {r}", flush=True)


def _time_to_gap(sol, gap: float):
    """Seconds until the gap first fell to ``gap``: from the backend's bound log (HiGHS), else
    the total wall time if the final gap is within it (CBC reports no progress)."""
    for wall, lb, ub in sol.info.get("log", []):
        if lb is not None and ub is not None and (ub - lb) / max(abs(ub), 1e-9) <= gap:
            return wall + sol.info.get("solver_offset_s", 0.0)
    if sol.gap is not None and sol.gap <= gap:
        return sol.wall_s
    return None


if __name__ == "__main__":
    sys.exit(main())

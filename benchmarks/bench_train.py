"""Table 1 of the paper: a 256-neuron single-hidden-layer MLP trained with each loss.

Prints training seconds and held-out metrics for mae, linlin(C+=5, C-=1), mse and
quadquad(5, 1) on 1,676 samples (the paper's dataset size), split 60/20/20 into
train/validation/test, limit 49.2 Hz.  A second table adds pinball(tau=0.2), mae and linlin
with a conformal 95 % margin (calibrated on the validation split, which early stopping also
saw), and the two classifiers: logistic and the static inertia floor.

Data: the project's sampler (``fscuc.system.sampler.sample_operating_points``) and the ``swing``
simulator if both import; otherwise a built-in random sampler on the same case and/or a
synthetic nadir label (printed in the header, so the table says what it measured).

    python benchmarks/bench_train.py [--samples 1676] [--seed 0] [--epochs 500] [--threads 1]
        [--hidden 256] [--feature-set paper|paper+context]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from fscuc.margins import apply_margin
from fscuc.metrics import model_metrics
from fscuc.system.case import load_system
from fscuc.system.features import features, largest_unit
from fscuc.types import OperatingPoints, System
from fscuc_losses.plugin import LOSSES
from fscuc_baselines.plugin import InertiaFloor
from fscuc_sklearn.plugin import Logistic
from fscuc_torch.plugin import MLP

LIMIT_HZ = 49.2
COLUMNS = [("mae", {}), ("linlin", {"c_plus": 5.0, "c_minus": 1.0}),
           ("mse", {}), ("quadquad", {"c_plus": 5.0, "c_minus": 1.0})]


def fallback_points(system: System, n: int, seed: int) -> OperatingPoints:
    """Random commitments covering the net load with 10 % headroom, dispatch by a random
    share of each unit's range scaled to meet the load (a stand-in for the project sampler)."""
    rng = np.random.default_rng(seed)
    u, g = system.units, system.units.count
    w = system.wind.capacity_mw
    load = rng.uniform(3000.0, 7000.0, n)
    wind = rng.uniform(0.1, 0.7, (n, len(w))) * w
    net = np.maximum(load - wind.sum(axis=1), u.pmin_mw.min())
    order = np.argsort(rng.random((n, g)), axis=1)
    cap = np.cumsum(u.pmax_mw[order], axis=1)
    k = (cap < 1.1 * net[:, None]).sum(axis=1) + 1  # units needed in that random order
    com = np.zeros((n, g), dtype=np.int8)
    rows = np.repeat(np.arange(n), g).reshape(n, g)
    com[rows, order] = (np.arange(g)[None, :] < k[:, None]).astype(np.int8)
    lo, hi = com * u.pmin_mw, com * u.pmax_mw
    share = np.clip((net - lo.sum(1)) / np.maximum((hi - lo).sum(1), 1e-9), 0.0, 1.0)
    disp = lo + share[:, None] * (hi - lo)
    return OperatingPoints(commitment=com, dispatch_mw=disp, wind_mw=wind,
                           load_mw=disp.sum(1) + wind.sum(1), tripped=largest_unit(com, disp))


def synthetic_nadir(system: System, x: np.ndarray, seed: int) -> np.ndarray:
    g = system.units.count
    ke = x[:, :g] @ system.units.kinetic_energy_mws
    p_lost = x[:, g:2 * g].sum(axis=1)
    rng = np.random.default_rng(seed + 1)
    # a swing-equation caricature: the drop grows with the MW lost, falls with online inertia
    drop_hz = 0.9 * (p_lost / 850.0) * (22000.0 / ke) ** 0.6
    return 50.0 - drop_hz + 0.03 * rng.standard_normal(len(x))


def dataset(n: int, seed: int, feature_set: str = "paper"):
    system = load_system({"case": "ieee39-wind"})
    try:
        from fscuc.system.sampler import sample_operating_points
        points = sample_operating_points(system, n, seed, {})
        source = "fscuc.system.sampler"
    except Exception as exc:  # not written yet, or a different signature
        points = fallback_points(system, n, seed)
        source = f"built-in random sampler ({type(exc).__name__})"
    x = features(points.commitment, points.dispatch_mw, points.tripped, feature_set=feature_set,
                 load_mw=points.load_mw, wind_mw=points.wind_mw)
    try:
        from fscuc_swing.plugin import SwingSimulator
        sim = SwingSimulator()
        t0 = time.perf_counter()
        labels = sim.simulate(system, points, sim.check_params({}))
        keep = labels.converged & np.isfinite(labels.nadir_hz)
        x, y = x[keep], labels.nadir_hz[keep]
        label = f"swing simulator ({keep.sum()}/{len(keep)} converged, " \
                f"{time.perf_counter() - t0:.1f} s)"
    except Exception as exc:
        y = synthetic_nadir(system, x, seed)
        label = f"synthetic nadir formula ({type(exc).__name__}: {exc})"
    return system, x, y, source, label


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1676)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=500)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--hidden", type=int, nargs="+", default=[256])
    ap.add_argument("--feature-set", default="paper", choices=["paper", "paper+context"])
    args = ap.parse_args()

    system, x, y, source, label = dataset(args.samples, args.seed, args.feature_set)
    n = len(y)
    perm = np.random.default_rng(args.seed).permutation(n)
    a, b = int(0.6 * n), int(0.8 * n)
    tr, va, te = perm[:a], perm[a:b], perm[b:]
    print(f"points: {source}; labels: {label}")
    print(f"n = {n} (train {len(tr)}, val {len(va)}, test {len(te)}), hidden {args.hidden}, "
          f"features {args.feature_set}, limit {LIMIT_HZ} Hz; nadir {y.min():.3f} / {np.median(y):.3f} / {y.max():.3f} Hz "
          f"(min/median/max), {np.mean(y < LIMIT_HZ):.1%} below the limit")
    params = {"hidden": args.hidden, "epochs": args.epochs, "threads": args.threads}
    loss_by_name = {loss.name: loss for loss in LOSSES}
    head = (f"{'loss':<22}{'train s':>8}{'epochs':>7}{'conserv.':>9}{'MAE Hz':>9}{'RMSE Hz':>9}"
            f"{'R2':>8}{'max over':>9}{'false sec.':>11}{'false alarm':>12}")
    print(head)
    print("-" * len(head))

    def row(tag, model):
        m = model_metrics(model, x[te], y[te], LIMIT_HZ)

        def f(key, width, spec):  # "-" for the regression metrics of classifiers
            return f"{m[key]:>{width}{spec}}" if np.isfinite(m[key]) else f"{'-':>{width}}"
        print(f"{tag:<22}{model.info['train_s']:>8.1f}{model.info.get('epochs_run', 1):>7d}"
              f"{f('conservative_share', 9, '.1%')}{f('mae_hz', 9, '.4f')}"
              f"{f('rmse_hz', 9, '.4f')}{f('r2', 8, '.4f')}{f('max_over_prediction_hz', 9, '.3f')}"
              f"{f('false_secure_rate', 11, '.1%')}{f('false_alarm_rate', 12, '.1%')}")

    def mlp(name, lp):
        return MLP().fit(x[tr], y[tr], x[va], y[va], params=params,
                         loss=loss_by_name[name].make(lp), limit_hz=LIMIT_HZ, system=system,
                         seed=args.seed)

    for name, lp in COLUMNS:
        row(name + (f"({lp['c_plus']:g},{lp['c_minus']:g})" if lp else ""), mlp(name, lp))

    print()
    print(head)
    print("-" * len(head))
    row("pinball(0.2)", mlp("pinball", {"tau": 0.2}))
    for name, lp in COLUMNS[:2]:
        model = mlp(name, lp)
        margin = apply_margin(model, {"kind": "conformal", "coverage": 0.95}, LIMIT_HZ,
                              x[va], y[va])
        row(f"{name}+conf95 ({margin:.3f})", model)
    fit = {"x_val": x[va], "y_val": y[va], "loss": None, "limit_hz": LIMIT_HZ,
           "system": system, "seed": args.seed}
    row("logistic", Logistic().fit(x[tr], y[tr], params={}, **fit))
    row("logistic(p=0.9)", Logistic().fit(x[tr], y[tr], params={"p": 0.9}, **fit))
    row("inertia-floor", InertiaFloor().fit(x[tr], y[tr], params={}, **fit))
    row("inertia-floor per MW", InertiaFloor().fit(x[tr], y[tr], params={"per_mw": True}, **fit))


if __name__ == "__main__":
    main()

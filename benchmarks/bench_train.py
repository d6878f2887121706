"""Table 1 of the paper: a 256-neuron single-hidden-layer MLP trained with each loss.

Prints training seconds and held-out metrics for mae, linlin(C+=5, C-=1), mse and
quadquad(5, 1) on 1,676 samples (the paper's dataset size), split 60/20/20 into
train/validation/test, limit 49.2 Hz.

Data: the project's sampler (``fscuc.system.sampler.sample_operating_points``) and the ``swing``
simulator if both import; otherwise a built-in random sampler on the same case and/or a
synthetic nadir label (printed in the header, so the table says what it measured).

    python benchmarks/bench_train.py [--samples 1676] [--seed 0] [--epochs 500] [--threads 1]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from fscuc.metrics import model_metrics
from fscuc.system.case import load_system
from fscuc.system.features import features, largest_unit
from fscuc.types import OperatingPoints, System
from fscuc_losses.plugin import LOSSES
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
    wind = wind + (net - disp.sum(1) + (load - wind.sum(1) - net))[:, None] / len(w) * 0
    return OperatingPoints(commitment=com, dispatch_mw=disp, wind_mw=wind,
                           load_mw=disp.sum(1) + wind.sum(1), tripped=largest_unit(com, disp))


def synthetic_nadir(system: System, x: np.ndarray, seed: int) -> np.ndarray:
    g = system.units.count
    ke = x[:, :g] @ system.units.kinetic_energy_mws
    p_lost = x[:, g:2 * g].sum(axis=1)
    rng = np.random.default_rng(seed + 1)
    return 50.0 - 40.0 * p_lost / np.sqrt(ke * 1000.0) + 0.03 * rng.standard_normal(len(x))


def dataset(n: int, seed: int):
    system = load_system({"case": "ieee39-wind"})
    try:
        from fscuc.system.sampler import sample_operating_points
        points = sample_operating_points(system, n, seed, {})
        source = "fscuc.system.sampler"
    except Exception as exc:  # not written yet, or a different signature
        points = fallback_points(system, n, seed)
        source = f"built-in random sampler ({type(exc).__name__})"
    x = features(points.commitment, points.dispatch_mw, points.tripped)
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
    args = ap.parse_args()

    system, x, y, source, label = dataset(args.samples, args.seed)
    n = len(y)
    perm = np.random.default_rng(args.seed).permutation(n)
    a, b = int(0.6 * n), int(0.8 * n)
    tr, va, te = perm[:a], perm[a:b], perm[b:]
    print(f"points: {source}; labels: {label}")
    print(f"n = {n} (train {len(tr)}, val {len(va)}, test {len(te)}), hidden {args.hidden}, "
          f"limit {LIMIT_HZ} Hz; nadir {y.min():.3f} / {np.median(y):.3f} / {y.max():.3f} Hz "
          f"(min/median/max), {np.mean(y < LIMIT_HZ):.1%} below the limit")
    params = {"hidden": args.hidden, "epochs": args.epochs, "threads": args.threads}
    loss_by_name = {loss.name: loss for loss in LOSSES}
    head = (f"{'loss':<22}{'train s':>8}{'epochs':>7}{'conserv.':>9}{'MAE Hz':>9}{'RMSE Hz':>9}"
            f"{'R2':>8}{'max over':>9}{'false sec.':>11}{'false alarm':>12}")
    print(head)
    print("-" * len(head))
    for name, lp in COLUMNS:
        loss = loss_by_name[name].make(lp)
        model = MLP().fit(x[tr], y[tr], x[va], y[va], params=params, loss=loss,
                          limit_hz=LIMIT_HZ, system=system, seed=args.seed)
        m = model_metrics(model, x[te], y[te], LIMIT_HZ)
        tag = name + (f"({lp['c_plus']:g},{lp['c_minus']:g})" if lp else "")
        print(f"{tag:<22}{model.info['train_s']:>8.1f}{model.info['epochs_run']:>7d}"
              f"{m['conservative_share']:>9.1%}{m['mae_hz']:>9.4f}{m['rmse_hz']:>9.4f}"
              f"{m['r2']:>8.4f}{m['max_over_prediction_hz']:>9.3f}"
              f"{m['false_secure_rate']:>11.1%}{m['false_alarm_rate']:>12.1%}")


if __name__ == "__main__":
    main()

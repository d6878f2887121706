"""What each tightening step removes, per criterion and network (build only, no solve).

Variants: no tightening (interval bounds), ``bounds = "lp"`` (the hour's LP relaxation) and
``bounds = "enumerate"`` (exact over the hour's integer commitments, the default).  Each is
built with the heuristic start's proven shed cap, as ``solve_uc`` does; the root LP is the
bound after the envelope-cut rounds.  Networks as in ``bench_milp.py``.

    python benchmarks/bench_bounds.py --nets 8,32,16-16
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import bench_milp as bm  # noqa: E402

from fscuc.milp.backend import relax  # noqa: E402
from fscuc.milp.build import build  # noqa: E402
from fscuc.milp.incumbent import shed_cap  # noqa: E402
from fscuc.milp.rounds import separate_envelopes  # noqa: E402
from fscuc.milp.settings import UCSettings  # noqa: E402
from fscuc.milp.start import heuristic_start  # noqa: E402
from fscuc.system.case import load_system  # noqa: E402
from fscuc.system.day import make_day  # noqa: E402

VARIANTS = [("no tightening", {"bound_tightening": False}),
            ("lp", {"bounds": "lp"}),
            ("enumerate", {"bounds": "enumerate"})]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--nets", default="8,32,16-16")
    ap.add_argument("--criteria", default="largest-unit,every-online-unit")
    args = ap.parse_args(argv)
    from fscuc_mip.plugin import CbcBackend
    backend = CbcBackend()
    system = load_system({"case": "ieee39-wind"}, Path("."))
    day = make_day(system, {})
    print(f"{'criterion':17} {'net':6} {'bounds':14} {'binaries':>8} {'NN bins':>7} "
          f"{'folded/total':>13} {'copies':>6} {'gates off':>9} {'root LP':>10} {'build s':>7}")
    for criterion in args.criteria.split(","):
        data = bm.dataset(system, criterion, 3000)
        for net in args.nets.split(","):
            model = bm.train_mlp(*data, [int(h) for h in net.split("-")])
            cfg0 = UCSettings.of({"criterion": criterion})
            start = heuristic_start(system, day, model, cfg0, backend, 15.0)
            cap = shed_cap(system, day, cfg0, backend, start["objective"])
            for label, extra in VARIANTS:
                cfg = UCSettings.of({"criterion": criterion, **extra})
                t0 = time.perf_counter()
                uc, emb, _ = build(system, day, model, cfg, backend, shed_cap_mw=cap)
                build_s = time.perf_counter() - t0
                lp_fn = lambda m, s: relax(backend, m, time_limit_s=s,  # noqa: E731
                                           threads=cfg.threads)
                if emb.envelopes:
                    separate_envelopes(uc.model, emb, cfg.cut_rounds, 30.0, lp_fn)
                root = lp_fn(uc.model, 60.0)
                lp = uc.model.objective_value if root.name == "OPTIMAL" else float("nan")
                nn = sum(1 for c in emb.copies for layer in c.layers for kind, _, _ in layer
                         if kind == "relu")
                print(f"{criterion:17} {net:6} {label:14} {uc.model.num_int:8d} {nn:7d} "
                      f"{emb.neurons_folded:6d}/{emb.neurons_total:<6d} {len(emb.copies):6d} "
                      f"{emb.units_fixed_off:9d} {lp:10.0f} {build_s:7.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

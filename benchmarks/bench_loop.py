"""The closed loop (issue 17) on the quick study's dataset: violation hours, cost and the
previous model's error on the added points, round by round, one row per round and variant.

Each variant is the quick study's headroom case with other ``closed_loop`` settings (or
another loss), run through ``fscuc run``'s own runner into one temporary store, so the
dataset and round 0 are computed once and shared.  Target (issue 17): a learned case with 0
violation hours (swing; ANDES with ``--andes``), gap <= 1 %, cheaper than the inertia floor.

    python benchmarks/bench_loop.py                 # three variants, 3 rounds: 6 min 3 s
    python benchmarks/bench_loop.py --rounds 6 --only linlin3
"""
from __future__ import annotations

import argparse
import re
import tempfile
import time
from pathlib import Path

from fscuc.plugins import load_registry
from fscuc.runner import RunOptions, run_study
from fscuc.store import Store
from fscuc.study import load_study

QUICK = Path(__file__).resolve().parent.parent / "studies" / "quick.toml"

#: name -> (predictor table lines added to the study, closed_loop table)
VARIANTS = {
    "mae": (None, "weight = 4"),
    "mae-margin90": (None, 'weight = 4, margin = { kind = "conformal", coverage = 0.9 }'),
    "linlin3": ('loss = { name = "linlin", c_plus = 3.0, c_minus = 1.0 }', "weight = 4"),
    "linlin3-m03": ('loss = { name = "linlin", c_plus = 3.0, c_minus = 1.0 }',
                    'weight = 4, margin = { kind = "constant", hz = 0.03 }'),
}


def study_text(rounds: int, names: list[str], andes: bool) -> str:
    text = QUICK.read_text()
    # the quick study's own loop case is replaced by the variants
    text = re.sub(r"\[\[cases\]\]\nname = \"e-headroom\".*?(?=\n\[\[cases\]\]|\n\[report\])",
                  "", text, flags=re.S)
    preds, cases = [], []
    for name in names:
        loss, loop = VARIANTS[name]
        pred = "headroom16-mae"
        if loss:
            pred = f"headroom16-{name}"
            preds.append(f'[[predictors]]\nname = "{pred}"\npredictor = "mlp"\nhidden = [16]\n'
                         f'shape = "concave-dispatch"\n{loss}\nfeature_set = "headroom"\n')
        cases.append(f'[[cases]]\nname = "loop-{name}"\npredictor = "{pred}"\n'
                     f'closed_loop = {{ rounds = {rounds}, {loop} }}\n')
    text = text.replace("[uc]\n", "\n".join(preds) + "\n[uc]\n", 1)
    extra = '[validation]\nsimulators = ["swing", "andes"]\n\n' if andes else ""
    return text.replace("[report]", "\n".join(cases) + "\n" + extra + "[report]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--only", nargs="*", choices=list(VARIANTS),
                    default=["mae", "mae-margin90", "linlin3"])
    ap.add_argument("--andes", action="store_true", help="validate with ANDES too")
    args = ap.parse_args()
    reg = load_registry()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench-loop.toml"
        path.write_text(study_text(args.rounds, args.only, args.andes))
        study = load_study(path, reg)
        t0 = time.perf_counter()
        run_study(study, reg, Path(tmp) / "loop.duckdb", options=RunOptions())
        wall = time.perf_counter() - t0
        with Store(Path(tmp) / "loop.duckdb").reader() as con:
            base = con.execute("SELECT objective FROM current_solves WHERE study = ? AND "
                               "item = 'a-no-constraint'", [study.name]).fetchone()[0]
            floor = con.execute("SELECT s.objective, v.violation_hours FROM current_solves s "
                                "JOIN current_validations v ON v.study = s.study AND v.item = "
                                "'d-inertia-floor@swing' WHERE s.item = 'd-inertia-floor'"
                                ).fetchone()
            rows = con.execute(
                "SELECT s.item, s.objective, s.gap, s.wall_s, v.simulator, v.violation_hours,"
                " v.min_nadir_hz, l.prev_mae_hz, l.prev_bias_hz FROM current_solves s "
                "JOIN current_validations v ON v.study = s.study AND v.item = s.item || '@' || "
                "v.simulator LEFT JOIN current_loop_rounds l ON l.item = s.item AND l.study = s.study "
                "WHERE s.item LIKE 'loop-%' ORDER BY s.item, v.simulator").fetchall()
    print(f"inertia floor: {(floor[0] / base - 1) * 100:+.2f} %, {floor[1]} violation hours "
          f"(swing); study {wall:.0f} s")
    print("| variant | round | cost vs (a) | gap % | solve s | simulator | viol. h | "
          "min nadir Hz | prev MAE Hz | prev bias Hz |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for item, obj, gap, wall_s, sim, vh, mn, mae, bias in rows:
        name, _, r = item.partition("#")
        cost = f"{(obj / base - 1) * 100:+.2f} %" if obj is not None else "-"
        f = (lambda v, spec: "-" if v is None else format(v, spec))
        print(f"| {name} | {r or 0} | {cost} | {f(gap and gap * 100, '.2f')} | "
              f"{f(wall_s, '.1f')} | {sim} | {vh} | {f(mn, '.3f')} | {f(mae, '.3f')} | "
              f"{f(bias, '+.3f')} |")


if __name__ == "__main__":
    main()

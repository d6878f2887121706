"""Run paper studies with a shortened UC time limit and print Table 2/3-shaped results.

    python benchmarks/bench_studies.py                         # table2 + table3, 60 s limit
    python benchmarks/bench_studies.py --time-limit 300 --study studies/table2-sizes.toml
    python benchmarks/bench_studies.py --backend highs --db /tmp/bench.duckdb

Columns follow the paper's Tables 2-3 (neurons/topology, MAE, R², computation time, MIP gap)
plus what the paper leaves out: status, time to first incumbent, binaries, neurons folded,
exactness error, UC cost over the no-constraint case, and closed-loop violation hours.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fscuc.plugins import load_registry  # noqa: E402
from fscuc.report.data import collect  # noqa: E402
from fscuc.runner import run_study  # noqa: E402
from fscuc.study import load_study  # noqa: E402
from fscuc.ui import UI  # noqa: E402


def run(path: Path, db: Path, time_limit: float, backend: str | None, quiet: bool) -> str:
    reg = load_registry()
    study = load_study(path, reg, time_limit_s=time_limit)
    if backend:
        from fscuc.study import ComponentRef

        for case in study.cases:
            case.backend = ComponentRef(backend, reg.get("backend", backend).check_params({}))
    run_study(study, reg, db, ui=UI(quiet=quiet))
    return study.hash


def table(db: Path, study_hash: str) -> str:
    d = collect(str(db), study_hash)
    models = {m["model_key"]: m for m in d.models}
    base = next((c for c in d.cases if c["model_key"] is None), None)
    head = ("| net | MAE Hz | R² | false-secure % | status | solve s | 1st inc s | gap % | "
            "binaries | folded | exact err | cost vs (a) | viol. hours |")
    lines = [head, "|" + "---|" * 13]
    for c in d.cases:
        m = models.get(c["model_key"])
        if m is None:
            continue
        rel = (f"{100 * (c['objective'] / base['objective'] - 1):+.2f} %"
               if base and c["objective"] and base["objective"] else "-")
        v = c["validations"][0]["violation_hours"] if c["validations"] else "-"
        f = lambda x, s: "-" if x is None else format(x, s)  # noqa: E731
        lines.append(
            f"| {list(m['hidden'])} | {f(m['mae_hz'], '.4f')} | {f(m['r2'], '.4f')} | "
            f"{f(None if m['false_secure_rate'] is None else 100 * m['false_secure_rate'], '.2f')}"
            f" | {c['status']} | {f(c['wall_s'], '.1f')} | {f(c['first_incumbent_s'], '.1f')} | "
            f"{f(None if c['gap'] is None else 100 * c['gap'], '.3f')} | {c['n_binaries']} | "
            f"{c['neurons_folded']}/{c['neurons_total']} | {f(c['exactness_err'], '.1e')} | "
            f"{rel} | {v} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", action="append", type=Path,
                    help="study file (repeatable; default table2 and table3)")
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--backend", default=None, help="override every case's backend")
    ap.add_argument("--db", type=Path, default=None, help="store (default: a temp file)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    studies = args.study or [ROOT / "studies" / "table2-sizes.toml",
                             ROOT / "studies" / "table3-topologies.toml"]
    db = args.db or Path(tempfile.mkdtemp()) / "bench.duckdb"
    for path in studies:
        h = run(path, db, args.time_limit, args.backend, args.quiet)
        print(f"\n## {path.name}: UC time limit {args.time_limit:g} s, store {db}\n")
        print(table(db, h))


if __name__ == "__main__":
    main()

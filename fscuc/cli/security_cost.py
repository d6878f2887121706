"""``fscuc security-cost STUDY.toml``: what frequency security costs at least on the study's
day, by a simulator — the yardstick for every case's conservativeness."""
from __future__ import annotations

import json

import click
import numpy as np

from fscuc.cli.common import db_option, registry
from fscuc.errors import FscucError, closest


@click.command("security-cost")
@click.argument("study_path", metavar="STUDY.toml", type=click.Path(dir_okay=False))
@db_option
@click.option("--case", "case_name", default=None,
              help="The case whose [uc] settings and criterion are used (default: the first).")
@click.option("--simulator", "sim_name", default=None,
              help="A simulator plugin (default: the study's dataset simulator).")
@click.option("--margin-hz", type=click.FloatRange(0, 1), default=0.0, show_default=True,
              help="Secure means at or above limit_hz + this.")
@click.option("--slack", type=click.FloatRange(1, 1e7), default=1000.0, show_default=True,
              help="First $/h above an hour's cheapest secure cost searched (doubled where "
                   "the bound needs it).")
@click.option("--max-slack", type=click.FloatRange(1, 1e8), default=64000.0,
              show_default=True, help="The slack is not doubled beyond this.")
@click.option("--single-start", is_flag=True,
              help="Largest-unit: search each commitment from its cheapest dispatch only "
                   "(faster, finds fewer secure points).")
@click.option("--time-limit", "limit_s", type=click.FloatRange(1, 86400), default=120.0,
              show_default=True, help="Seconds for each day MILP.")
@click.option("--recompute", is_flag=True, help="Compute again even if stored.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object (the stored rows).")
def command(study_path: str, db_path: str, case_name: str | None, sim_name: str | None,
            margin_hz: float, slack: float, max_slack: float, single_start: bool,
            limit_s: float, recompute: bool, as_json: bool) -> None:
    """A lower bound of the cheapest frequency-secure day of STUDY.toml by a simulator:
    each hour's commitments searched for their cheapest secure dispatch (the validation's
    trips, near ties included), then the day's UC with every inter-temporal row, each hour
    held to a commitment found secure at no less than its cost.  Stored in the --db store
    (reused unless --recompute); `fscuc report` then shows each case's cost against it.
    A search of each hour, not a proof."""
    from fscuc.store import Store
    from fscuc.store import security_costs as rows_db
    from fscuc.study import content_hash, load_study

    reg = registry()
    study = load_study(study_path, reg)
    case = _case(study, case_name)
    name = sim_name or study.simulator.name
    if name not in reg.names("simulator"):
        raise FscucError(f"--simulator: unknown simulator {name!r}; "
                         f"{closest(name, reg.names('simulator'))}")
    params = dict(study.simulator.params) if name == study.simulator.name else {}
    criterion = case.uc.get("criterion", "largest-unit")
    backend_name = case.backend.name
    options = {"slack": slack, "max_slack": max_slack, "largest_starts": not single_start,
               "limit_s": limit_s, "uc": dict(case.uc)}
    spec = {"study": study.hash, "simulator": name,
            "simulator_version": reg.entry("simulator", name).version, "params": params,
            "backend": backend_name, "backend_version": reg.entry("backend", backend_name).version,
            "criterion": criterion, "tie_mw": study.tie_mw,
            "target_hz": study.limit_hz + margin_hz, "options": options}
    key = content_hash(spec)
    store = Store(db_path)
    stored = None
    if not recompute and store.path.exists():
        with store.reader() as con:
            stored = rows_db.find(con, key)
    if stored is None:
        stored = _compute(reg, study, case, spec, key, store, params)
    if as_json:
        click.echo(json.dumps(stored, default=str))
        return
    _print(stored, study_path)


def _case(study, case_name):
    if not study.cases:
        raise FscucError(f"{study.path}: the study has no [[cases]]")
    if case_name is None:
        return study.cases[0]
    names = [c.name for c in study.cases]
    if case_name not in names:
        raise FscucError(f"--case: no case {case_name!r} in {study.path}; "
                         f"{closest(case_name, names)}")
    return study.cases[names.index(case_name)]


def _compute(reg, study, case, spec, key, store, params) -> dict:
    from fscuc import blame
    from fscuc.milp.settings import UCSettings
    from fscuc.security_cost import security_cost
    from fscuc.store import security_costs as rows_db
    from fscuc.system.day import make_day

    day = make_day(study.system, study.day)
    name = spec["simulator"]
    sim = reg.get("simulator", name)

    def simulate(points):
        return blame.call(reg, "simulator", name, "simulate", sim.simulate, study.system,
                          points, params)

    store.open_for_run()  # the write lock first: a busy store fails before the search
    try:
        res = security_cost(
            study.system, day, simulate=simulate, target_hz=spec["target_hz"],
            criterion=spec["criterion"], tie_mw=spec["tie_mw"],
            settings=UCSettings.of(case.uc), backend=reg.get("backend", spec["backend"]),
            slack=spec["options"]["slack"], max_slack=spec["options"]["max_slack"],
            limit_s=spec["options"]["limit_s"],
            largest_starts=spec["options"]["largest_starts"],
            progress=lambda msg: click.echo(f"security cost: {msg}", err=True))
        row = {"cost_key": key, "study_hash": study.hash, "simulator": name,
               "simulator_version": spec["simulator_version"],
               "simulator_params": json.dumps(params, sort_keys=True),
               "backend": spec["backend"], "backend_version": spec["backend_version"],
               "criterion": spec["criterion"], "tie_mw": spec["tie_mw"],
               "target_hz": spec["target_hz"],
               "options": json.dumps(spec["options"], sort_keys=True, default=str),
               "plugin_versions": reg.versions(), "baseline": res.baseline, "bound": res.day.bound,
               "extra_frac": res.extra_frac, "day_status": res.day.status,
               "rounds": res.rounds, "other_hours": list(res.day.other_hours),
               "wall_s": res.seconds, "seed": study.seed}
        u_day = res.day.commitment
        hours = []
        for h in res.hours:
            best = min(h.candidates, key=lambda c: c.cost, default=None)
            hours.append({
                "hour": h.hour, "cheapest": h.cheapest if np.isfinite(h.cheapest) else None,
                "cheapest_secure": None if best is None else best.cost, "slack": h.slack,
                "searched": h.searched, "insecure": h.insecure, "n_secure": len(h.candidates),
                "commitment": None if best is None else list(best.commitment),
                "dispatch_mw": None if best is None else list(best.dispatch_mw),
                "nadir_hz": None if best is None else best.nadir_hz,
                "bound_commitment": None if u_day is None else
                [int(x) for x in u_day[h.hour]], "wall_s": h.seconds})
        with store.transaction() as con:
            con.execute("INSERT OR REPLACE INTO studies (study_hash, name, path, toml, seed, "
                        "limit_hz) VALUES (?,?,?,?,?,?)",
                        [study.hash, study.name, str(study.path), study.text, study.seed,
                         study.limit_hz])
            rows_db.write(con, row, hours)
    finally:
        store.close()
    with store.reader() as con:
        return rows_db.find(con, key)


def _print(stored: dict, study_path: str) -> None:
    from rich.table import Table

    from fscuc.report.layout import make_console

    money = lambda v: "-" if v is None else f"{v:,.0f}"  # noqa: E731
    tab = Table(title=f"{study_path}: the cheapest secure point of each hour "
                      f"({stored['simulator']}, {stored['criterion']}, "
                      f"{stored['target_hz']:g} Hz; every hour alone)")
    for col in ("hour", "cheapest $", "cheapest secure $", "extra $", "units on", "nadir Hz",
                "searched", "insecure", "slack $/h", "units on (bound)"):
        tab.add_column(col, justify="right")
    for h in stored["hours"]:
        extra = None if h["cheapest_secure"] is None or h["cheapest"] is None else \
            h["cheapest_secure"] - h["cheapest"]
        tab.add_row(str(h["hour"]), money(h["cheapest"]), money(h["cheapest_secure"]),
                    money(extra), "-" if h["commitment"] is None else str(sum(h["commitment"])),
                    "-" if h["nadir_hz"] is None else f"{h['nadir_hz']:.3f}",
                    str(h["searched"]), str(h["insecure"]), money(h["slack"]),
                    "-" if h["bound_commitment"] is None else str(sum(h["bound_commitment"])))
    con = make_console(True)
    con.print(tab)
    base, bound = stored["baseline"], stored["bound"]
    if bound is None:
        click.echo(f"no day bound ({stored['day_status']})")
        return
    share = "" if stored["extra_frac"] is None else f" ({100 * stored['extra_frac']:+.2f} %)"
    click.echo(f"no frequency constraint: ${money(base)}; a secure day costs at least "
               f"${money(bound)}{share} by {stored['simulator']} (day MILP "
               f"{stored['day_status']}, {stored['rounds']} round(s); a search of each "
               f"hour, not a proof)")
    if stored["other_hours"]:
        click.echo(f"hours held only by the slack (its cap reached): "
                   f"{', '.join(map(str, stored['other_hours']))}")

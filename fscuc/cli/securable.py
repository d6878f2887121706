"""``fscuc securable STUDY.toml``: which hours of the study's day can be secured at all."""
from __future__ import annotations

import dataclasses
import json

import click

from fscuc.cli.common import registry
from fscuc.errors import FscucError, closest


def _blamed_simulate(reg, name: str, params: dict):
    from fscuc import blame

    sim = reg.get("simulator", name)
    return lambda system, points: blame.call(reg, "simulator", name, "simulate",
                                             sim.simulate, system, points, params)


@click.command("securable")
@click.argument("study_path", metavar="STUDY.toml", type=click.Path(dir_okay=False))
@click.option("--hours", metavar="H,H,...", default=None,
              help="Only these hours (0-based, comma-separated).")
@click.option("--samples", type=click.IntRange(0, 10000), default=20, show_default=True,
              help="Random dispatches per hour besides the one minimising the largest output.")
@click.option("--simulator", "sim_name", default=None,
              help="A simulator plugin (default: the study's dataset simulator).")
@click.option("--climb", type=click.IntRange(0, 100000), default=150, show_default=True,
              help="Local-search steps per criterion not yet met.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="One JSON object per hour.")
def command(study_path: str, hours: str | None, samples: int, sim_name: str | None,
            climb: int, seed: int, as_json: bool) -> None:
    """Search every hour of STUDY.toml's day for a dispatch that secures the largest unit's
    trip (and its near ties, the study's `tie_mw`) and one that secures every trip: every
    unit online, the UC's line limits, no shedding, no min up/down or ramps (so an insecure
    hour here is insecure in any unshed schedule).  Then the least shedding found that
    secures the largest trip.  A search, not a proof."""
    from fscuc.securable import hour_security
    from fscuc.study import load_study
    from fscuc.system.day import make_day

    reg = registry()
    study = load_study(study_path, reg)
    day = make_day(study.system, study.day)
    picked = _hours(hours, day.hours)
    name = sim_name or study.simulator.name
    if sim_name is not None and sim_name not in reg.names("simulator"):
        raise FscucError(f"--simulator: unknown simulator {sim_name!r}; "
                         f"{closest(sim_name, reg.names('simulator'))}")
    params = dict(study.simulator.params) if name == study.simulator.name else {}
    simulate = _blamed_simulate(reg, name, params)
    backend = reg.get("backend", study.cases[0].backend.name if study.cases else "cbc")
    rows = [hour_security(study.system, day, t, simulate=simulate, backend=backend,
                          limit_hz=study.limit_hz, tie_mw=study.tie_mw, samples=samples,
                          climb=climb, seed=seed) for t in picked]
    if as_json:
        for r in rows:
            click.echo(json.dumps({k: (None if isinstance(v, float) and v != v else v)
                                   for k, v in dataclasses.asdict(r).items()}))
        return
    _table(rows, study_path, name, study.limit_hz, samples, climb)


def _hours(spec: str | None, n: int) -> list[int]:
    if spec is None:
        return list(range(n))
    try:
        out = [int(h) for h in spec.split(",") if h.strip()]
    except ValueError:
        raise FscucError(f"--hours: expected comma-separated integers in 0-{n - 1}, "
                         f"got {spec!r}") from None
    bad = [h for h in out if not 0 <= h < n]
    if bad or not out:
        raise FscucError(f"--hours: hours must be in 0-{n - 1} (the day has {n}), got {spec!r}")
    return out


def _table(rows, study_path: str, sim: str, limit_hz: float, samples: int, climb: int) -> None:
    from rich.table import Table

    from fscuc.report.layout import make_console

    tab = Table(title=f"{study_path}: can each hour be secured? ({sim}, limit {limit_hz} Hz; "
                      f"every unit online, line limits, no min up/down or ramps; "
                      f"{samples} random dispatches + the min-max one, {climb} local steps)")
    for col in ("hour", "load MW", "wind MW", "best largest-unit nadir Hz (MW)",
                "best worst-trip nadir Hz", "largest-unit secure", "every trip secure",
                "least shed found MW (cap)"):
        tab.add_column(col, justify="right")
    for r in rows:
        best = "infeasible unshed" if not r.feasible else \
            f"{r.best_largest_nadir_hz:.3f} ({r.best_largest_mw:.0f})"
        worst = "-" if not r.feasible else f"{r.best_worst_trip_nadir_hz:.3f}"
        shed = "none found" if r.least_shed_mw is None else \
            f"{r.least_shed_mw:.0f}" + (f" ({r.cap_mw:.0f})" if r.cap_mw is not None else "")
        tab.add_row(str(r.hour), f"{r.load_mw:.0f}", f"{r.wind_mw:.0f}", best, worst,
                    "yes" if r.secure_unshed else "no",
                    "yes" if r.every_trip_secure_unshed else "no", shed)
    make_console(True).print(tab)
    for label, ok in (("the largest unit's trip (near ties incl.)",
                       [r.secure_unshed for r in rows]),
                      ("every trip", [r.every_trip_secure_unshed for r in rows])):
        bad = [str(r.hour) for r, o in zip(rows, ok) if not o]
        click.echo(f"{label}: secured without shedding in {len(rows) - len(bad)} of "
                   f"{len(rows)} hours" + (f"; not found for {', '.join(bad)}" if bad else ""))

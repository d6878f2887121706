"""A read Grid completed into every field of the case format: source values converted to the
case's bases, everything else from :mod:`fscuc.system.imports.defaults`, each default
recorded as an assumption (field, rule, units) for the written file.

Bases: ``h_s``, ``d_pu``, ``xd1_pu`` on the machine MVA base; ``gov_r_pu`` and
``gov_pmax_pu`` on the unit's MW rating (Pmax), as :class:`fscuc.types.Units` and the
simulators read them: a source droop R on a governor base S becomes ``R x Pmax / S``, an
output limit VMAX becomes ``VMAX x S / Pmax``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from fscuc.system.imports import defaults as dft
from fscuc.system.imports.grid import Generator, Grid

A = "[A]"


@dataclass
class Table:
    """One ``[units.<name>]`` or ``[wind.<name>]`` table: values, each with its source."""

    name: str
    comment: str
    values: dict[str, float | int | bool] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)


@dataclass
class Completed:
    """Everything the writer needs: the grid (for the network and its changes), the tables."""

    grid: Grid
    case: Table
    units: list[Table]
    wind: list[Table]
    #: (field, rule) -> names of the units (or "case", "branches") it was applied to.
    assumptions: dict[tuple[str, str], list[str]]


class Filler:
    """Writes a table's fields, a source value where there is one, else a default that is
    recorded as an assumption."""

    def __init__(self, assumptions: dict[tuple[str, str], list[str]]):
        self.assumptions = assumptions

    def assume(self, tab: Table, name: str, value, rule: str) -> None:
        tab.values[name], tab.sources[name] = value, f"{A} {brief(rule)}"
        self.assumptions.setdefault((name, rule), []).append(tab.name)

    def take(self, tab: Table, g: Generator, name: str, rule: str, default,
             target: str | None = None) -> float:
        """The source's ``name`` into ``target`` (default: the same field), or the default."""
        target = target or name
        if name in g.values:
            tab.values[target], tab.sources[target] = g.values[name], g.sources[name]
        else:
            why = g.missing.get(name)
            self.assume(tab, target, default, f"{rule} ({why})" if why else rule)
        return float(tab.values[target])


def brief(rule: str) -> str:
    """A rule's first clause (up to a comma or parenthesis outside parentheses), for the
    value's comment; the whole rule is in the file's assumptions block."""
    depth = 0
    for i, ch in enumerate(rule):
        if depth == 0 and (rule.startswith(", ", i) or rule.startswith(" (", i)
                           or rule.startswith("; ", i)):
            return rule[:i]
        depth += {"(": 1, ")": -1}.get(ch, 0)
    return rule


def complete(grid: Grid) -> Completed:
    """The case, unit and wind-farm tables of a fitted grid, with the assumptions made."""
    assumptions: dict[tuple[str, str], list[str]] = {}
    fill = Filler(assumptions)
    case = Table("case", "")
    if grid.f_nominal_hz is not None:
        case.values["f_nominal_hz"], case.sources["f_nominal_hz"] = (grid.f_nominal_hz,
                                                                    grid.f_source)
    else:
        fill.assume(case, "f_nominal_hz", dft.F_NOMINAL_HZ,
                    f"{dft.F_NOMINAL_HZ:g} Hz ({grid.f_source})")
    case.values["base_mva"], case.sources["base_mva"] = grid.base_mva, grid.base_source
    fill.assume(case, "load_damping_pu", dft.LOAD_DAMPING_PU,
                f"{dft.LOAD_DAMPING_PU:g} % load per % frequency (typical 0-2)")
    unrated = [br for br in grid.branches if br.rating_mw is None]
    if unrated:
        assumptions[("rating_mw", f"{dft.BRANCH_RATING_MW:g} = no limit (rate A is 0 or "
                                  f"absent)")] = [f"{len(unrated)} of {len(grid.branches)} "
                                                  "branches"]
    units, wind, kinds = [], [], {}
    known = set(grid.buses)
    for g in grid.generators:
        if g.skip or g.bus not in known:
            grid.changes.append(f"generator {g.idx} at bus {g.bus} left out: "
                                + (g.skip or "its bus is not in service"))
        elif g.wind:
            wind.append(wind_table(g, fill, {t.name for t in wind}))
        else:
            units.append(unit_table(g, f"G{len(units) + 1}", fill, kinds))
    return Completed(grid, case, units, wind, assumptions)


def wind_table(g: Generator, fill: Filler, taken: set[str]) -> Table:
    name, k = f"W{g.bus}", 2
    while name in taken:
        name, k = f"W{g.bus}_{k}", k + 1
    tab = Table(name, f"bus {g.bus}, source generator {g.idx} (a wind/converter generator)")
    tab.values["bus"], tab.sources["bus"] = g.bus, ""
    mva = g.values.get("mva", 0.0)
    fill.take(tab, g, "pmax_mw", f"{dft.POWER_FACTOR:g} x MBASE", dft.POWER_FACTOR * mva,
              target="capacity_mw")
    fill.assume(tab, "synthetic_h_s", dft.WIND_SYNTHETIC_H_S,
                "0: grid-following converters, no synthetic inertia")
    fill.assume(tab, "droop_r_pu", dft.WIND_DROOP_R_PU, "0: no droop")
    return tab


def unit_table(g: Generator, name: str, fill: Filler, kinds: dict[str, int]) -> Table:
    """Every unit field of one synchronous generator (the writer puts them in UNIT_FIELDS
    order); ``kinds`` counts the units of each technology so far (the cost tie step)."""
    tab = Table(name, "")
    tab.values["bus"], tab.sources["bus"] = g.bus, ""
    src_mva = g.values.get("mva", 0.0)
    tab.values["mva"], tab.sources["mva"] = src_mva, g.sources.get("mva", A)
    pmax = fill.take(tab, g, "pmax_mw", f"max({dft.POWER_FACTOR:g} x MVA, the source's "
                     f"dispatch)", max(dft.POWER_FACTOR * src_mva, g.p0_mw))
    if src_mva < pmax:
        mva = round(pmax / dft.POWER_FACTOR, 6)
        fill.assume(tab, "mva", mva, f"Pmax / {dft.POWER_FACTOR:g} (the source's MVA is below"
                                     " Pmax)")
        _rebase(g, src_mva, mva)
    tech_key = dft.technology(g.models, pmax)
    tech = dft.TECHNOLOGIES[tech_key]
    rank = kinds[tech_key] = kinds.get(tech_key, -1) + 1
    tab.comment = (f"bus {g.bus}, source generator {g.idx}; technology: {tech_key}"
                   + (f" ({', '.join(g.models)})" if g.models else ""))
    pmin = fill.take(tab, g, "pmin_mw", f"{tech.pmin_share:.0%} of Pmax, {tech.label}",
                     round(tech.pmin_share * pmax, 6))
    _dynamics(tab, g, fill, tech, pmax)
    _costs(tab, g, fill, tech, pmax, rank)
    fill.assume(tab, "min_up_h", tech.min_up_h, f"{tech.min_up_h:g} h, {tech.label}")
    fill.assume(tab, "min_down_h", tech.min_down_h, f"{tech.min_down_h:g} h, {tech.label}")
    ramp = fill.take(tab, g, "ramp_mw_per_h", f"{tech.ramp_share_per_h:.0%} of Pmax per h, "
                     f"{tech.label}", round(tech.ramp_share_per_h * pmax, 6))
    for key in ("startup_ramp_mw", "shutdown_ramp_mw"):
        fill.assume(tab, key, max(pmin, ramp), "max(Pmin, hourly ramp)")
    _initial(tab, g, fill, pmin, pmax)
    return tab


def _rebase(g: Generator, old_mva: float, new_mva: float) -> None:
    """Source machine data on a new MVA base, the physical quantities kept (H S, x / S)."""
    if old_mva <= 0:
        return
    for key, scale in (("h_s", old_mva / new_mva), ("xd1_pu", new_mva / old_mva)):
        if key in g.values:
            g.values[key] *= scale
            g.sources[key] += f", rebased from {old_mva:g} to {new_mva:g} MVA"


def _dynamics(tab: Table, g: Generator, fill: Filler, tech: dft.Technology,
              pmax: float) -> None:
    has_machine = any(m in g.models for m in ("GENROU", "GENCLS"))
    why = ("its machine model lacks it" if has_machine else
           "no machine model in the dynamic data" if g.dynamic_data else "no dynamic data")
    fill.take(tab, g, "h_s", f"{tech.h_s:g} s, {tech.label}; {why}", tech.h_s)
    fill.take(tab, g, "xd1_pu", f"{tech.xd1_pu:g} pu, {tech.label}; {why}", tech.xd1_pu)
    fill.assume(tab, "d_pu", dft.D_PU, f"{dft.D_PU:g} pu, stands in for damper windings")
    gov = g.governor
    if gov is not None:
        base = gov.base_mva
        for key, value, label in (
                ("gov_r_pu", gov.r_pu * pmax / base,
                 f"{gov.labels['r_pu']} = {gov.r_pu:g} on {base:g} MVA, x Pmax / {base:g}"),
                ("gov_t1_s", gov.t1_s, gov.labels["t1_s"]),
                ("gov_t2_s", gov.t2_s, gov.labels["t2_s"]),
                ("gov_t3_s", gov.t3_s, gov.labels["t3_s"]),
                ("gov_pmax_pu", gov.vmax_pu * base / pmax,
                 f"{gov.labels['vmax_pu']} = {gov.vmax_pu:g} on {base:g} MVA, x {base:g} / Pmax")):
            tab.values[key], tab.sources[key] = value, label
        return
    reason = g.missing.get("governor") or (
        "no governor in the dynamic data" if has_machine else why)
    if has_machine and "governor" not in g.missing:
        fill.assume(tab, "gov_r_pu", dft.NO_GOVERNOR_R_PU,
                    f"{dft.NO_GOVERNOR_R_PU:g} pu: no primary response ({reason})")
    else:
        fill.assume(tab, "gov_r_pu", dft.GOV_R_PU, f"{dft.GOV_R_PU:g} on Pmax ({reason})")
    for key, value in (("gov_t1_s", dft.GOV_T1_S), ("gov_t2_s", dft.GOV_T2_S),
                       ("gov_t3_s", dft.GOV_T3_S), ("gov_pmax_pu", dft.GOV_PMAX_PU)):
        fill.assume(tab, key, value, f"{value:g}, typical TGOV1 ({reason})")


def _costs(tab: Table, g: Generator, fill: Filler, tech: dft.Technology, pmax: float,
           rank: int) -> None:
    step = dft.COST_TIE_STEP_PER_MWH
    fill.take(tab, g, "cost_noload_per_h", f"{tech.cost_noload_per_mw_h:g} $/h per MW of "
              f"Pmax, {tech.label}", round(tech.cost_noload_per_mw_h * pmax, 6))
    fill.take(tab, g, "cost_per_mwh", f"{tech.cost_per_mwh:g} $/MWh + {step:g} per further "
              f"unit of the technology, {tech.label}", round(tech.cost_per_mwh + step * rank, 6))
    fill.take(tab, g, "cost_startup", f"{tech.cost_startup_per_mw:g} $ per MW of Pmax, "
              f"{tech.label}", round(tech.cost_startup_per_mw * pmax, 6))


def _initial(tab: Table, g: Generator, fill: Filler, pmin: float, pmax: float) -> None:
    """The source's power flow is the hour before the day: units in service and dispatched
    are on at their output (kept within [Pmin, Pmax])."""
    on = g.in_service and g.p0_mw > 0
    tab.values["init_on"] = on
    tab.sources["init_on"] = f"{g.sources.get('p0_mw', A)} > 0 and in service"
    if not on:
        tab.values["init_p_mw"], tab.sources["init_p_mw"] = 0.0, "offline in the source"
    elif pmin <= g.p0_mw <= pmax:
        tab.values["init_p_mw"], tab.sources["init_p_mw"] = g.p0_mw, g.sources["p0_mw"]
    else:
        fill.assume(tab, "init_p_mw", min(max(g.p0_mw, pmin), pmax),
                    "the source's dispatch clipped to [Pmin, Pmax]")
    fill.assume(tab, "init_hours", dft.INIT_HOURS,
                f"{dft.INIT_HOURS:g} h, longer than any minimum up/down time")

"""The one table of defaults for what imported grid files lack, and how a unit's technology
is told from the data.

Power-flow files (PSS/E RAW, MATPOWER) carry no UC data and no fuel, and often no usable Pmin
or Pmax; dynamic data (.dyr, ANDES workbooks) carry H, x'd and governors but not for every
machine.  Whatever is missing comes from here, by technology; the technology is read from
the dynamic models where they say it (a salient-pole GENSAL or a hydro governor: hydro; a GAST
governor: gas) and otherwise from the unit's size.  Every value filled from here is listed in
the written case file's ``# Assumptions`` block.

Typical magnitudes behind the rows (the same sources as ``cases/ieee39-wind.toml``'s costs):
  * inertia H: thermal 2-pole 2.5-6 s, 4-pole 4-10 s, hydro 2-4 s (Kundur, *Power System
    Stability and Control*, Table 3.2); x'd: round rotor 0.15-0.4 pu, salient pole 0.2-0.5 pu;
  * technical minima: hydro ~10 %, large coal/nuclear 35-50 %, mid-size steam 30-40 %, gas
    turbines 20-50 % of Pmax;
  * energy cost pi^C: hydro ~6 $/MWh, base-load steam 8-25, mid-merit steam 22-30, gas
    peakers 40-60 $/MWh; no-load pi^F and start-up pi^U scale with the unit: as in
    ieee39-wind (coal 350-400 $/h and 4-5 k$ per start for 500-650 MW, nuclear 500-800 $/h
    and 25-40 k$);
  * minimum up/down: hydro and gas turbines 1 h, mid-size steam 4-5 h, large steam 8-12 h;
    ramps: hydro and gas 100 %/h, steam 25-50 %/h of Pmax;
  * governor (TGOV1 form): 5 % droop (typical 4-6 %) on the MW rating, valve lag 0.5 s,
    turbine lead 1 s / lag 2.1 s (ANDES ieee39_full TGOV1N), output limited to the rating
    (the ieee39-wind governors).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Technology:
    """Defaults of one technology; ``*_per_mw`` values are per MW of Pmax."""

    label: str
    pmin_share: float
    h_s: float
    xd1_pu: float
    cost_per_mwh: float
    cost_noload_per_mw_h: float
    cost_startup_per_mw: float
    min_up_h: float
    min_down_h: float
    ramp_share_per_h: float


TECHNOLOGIES: dict[str, Technology] = {
    "hydro": Technology("hydro", 0.10, 3.0, 0.30, 6.0, 0.15, 0.5, 1, 1, 1.00),
    "steam-large": Technology("steam, Pmax >= 400 MW (coal/nuclear-like base load)",
                              0.40, 4.0, 0.25, 20.0, 0.8, 15.0, 8, 8, 0.30),
    "steam": Technology("steam, 100-400 MW (mid-merit)", 0.35, 3.5, 0.25, 26.0, 1.0, 10.0,
                        5, 4, 0.50),
    "gas": Technology("gas turbine, Pmax < 100 MW (peaking)", 0.20, 3.0, 0.20, 45.0, 2.0, 3.0,
                      1, 1, 1.00),
}
#: Size classes for units whose technology the dynamic models do not say (MW of Pmax).
LARGE_MW = 400.0
SMALL_MW = 100.0
#: Dynamic models that say a technology.
HYDRO_MODELS = frozenset({"GENSAL", "HYGOV", "HYGOV4", "HYGOVR", "IEEEG3", "HYGOVM"})
GAS_MODELS = frozenset({"GAST", "GAST2A", "GGOV1"})

#: A step added to each further unit of a technology (source order), so no two units have
#: the same default energy cost: a UC with cost ties has many optima.
COST_TIE_STEP_PER_MWH = 0.01
#: Rated power factor: Pmax = 0.9 x MVA where the source has no usable Pmax, MVA = Pmax / 0.9
#: where its MVA is below Pmax (MATPOWER's MBASE is often just the system base).
POWER_FACTOR = 0.9
#: Mechanical damping on the machine base; stands in for damper windings, as in ieee39-wind
#: (a source's D, e.g. GENCLS D, acts on absolute speed: another quantity, not read).
D_PU = 2.0
#: Governor in the case format's TGOV1 form (R and VMAX on the unit's MW rating).
GOV_R_PU = 0.05
GOV_T1_S = 0.5
GOV_T2_S = 1.0
GOV_T3_S = 2.1
GOV_PMAX_PU = 1.0
#: A machine whose dynamic data give it no governor keeps none: a droop of 1000 pu is
#: 0.1 % of its rating per 100 % speed change, i.e. no primary response.
NO_GOVERNOR_R_PU = 1000.0
#: Hours already spent in the initial status: longer than any minimum up/down time, so the
#: first hour is free of carried-over constraints.
INIT_HOURS = 24.0
#: A branch without a rating (0 or absent in the source) is unlimited: 0 in the case format.
BRANCH_RATING_MW = 0.0
#: MATPOWER has no frequency; the IEEE test systems are 60 Hz.
F_NOMINAL_HZ = 60.0
#: 1 % load change per 1 % frequency change (typical 0-2), as in ieee39-wind.
LOAD_DAMPING_PU = 1.0
#: Wind farms as grid-following converters: no synthetic inertia, no droop (ieee39-wind).
WIND_SYNTHETIC_H_S = 0.0
WIND_DROOP_R_PU = 0.0


def technology(models: tuple[str, ...], pmax_mw: float) -> str:
    """The technology key of a unit: from its dynamic models where they tell, else its size."""
    if HYDRO_MODELS.intersection(models):
        return "hydro"
    if GAS_MODELS.intersection(models):
        return "gas"
    if pmax_mw >= LARGE_MW:
        return "steam-large"
    return "steam" if pmax_mw >= SMALL_MW else "gas"

"""The ANDES cases a System is written onto, and what differs between them.

A System goes onto the first case (in :data:`BASES` order) that has every one of its buses and
a GENROU at every unit's bus: ``ieee39-wind`` onto ``ieee39/ieee39_full``, ``wecc179-wind``
onto ``wecc/wecc_full`` (its 179 buses include the 48 series-capacitor buses the case file
folds away, so the AC network is the source's).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from fscuc.types import System

#: Load reactive power Qd / Pd by bus, from MATPOWER data/case39.m -- the source of the case
#: file's active-load shares, so each bus keeps its own power factor as the load scales.
#: (ieee39_full's own loads differ: e.g. 400 MW + 250 Mvar at bus 39 against MATPOWER's
#: 1104 MW + 250 Mvar; its Q/P ratio on the MATPOWER share gave 750 Mvar there and voltage
#: collapse whenever G10 tripped at high load.)  Buses not listed use the mean ratio.
LOAD_QD_OVER_PD = {
    1: 44.2 / 97.6, 3: 2.4 / 322.0, 4: 184.0 / 500.0, 7: 84.0 / 233.8, 8: 176.6 / 522.0,
    9: -66.6 / 6.5, 12: 88.0 / 8.53, 15: 153.0 / 320.0, 16: 32.3 / 329.0, 18: 30.0 / 158.0,
    20: 103.0 / 680.0, 21: 115.0 / 274.0, 23: 84.6 / 247.5, 24: -92.2 / 308.6,
    25: 47.2 / 224.0, 26: 17.0 / 139.0, 27: 75.5 / 281.0, 28: 27.6 / 206.0, 29: 26.9 / 283.5,
    31: 4.6 / 9.2, 39: 250.0 / 1104.0,
}
#: MATPOWER totals (MW, Mvar) for the mean ratio.
LOAD_Q_RATIO_MEAN = 1409.4 / 6254.23


@dataclass(frozen=True)
class Base:
    """One ANDES case and how the System's data go onto it."""

    file: str  # under andes/cases
    #: The turbine-governor model carrying the units' governors: TGOV1N takes the case's
    #: TGOV1-form constants; IEEEG1 keeps its own (full-order) time constants and stage
    #: fractions and takes the case's droop and output limit.
    governor: str
    #: Load Q/P by bus (and the ratio elsewhere); None: each bus's own PQ in the file.
    q_over_p: Mapping[int, float] | None = None
    q_ratio_mean: float | None = None
    #: Keep the file's net-negative loads (injections: HVDC terminals, plants modelled as
    #: loads), which the case file drops, at their P and Q; the other loads then carry
    #: ``load_mw`` plus what they inject, so the units and wind still serve ``load_mw``.
    #: Without them wecc_full's power flow fails even at its own dispatch: 4.6 GW of the 7.2 GW
    #: enter the Los Angeles area (Sylmar, Adelanto, the HVDC terminals).
    keep_injections: bool = False
    #: Voltage exponent of the active load in the dynamic run: 0 constant power, 2 constant
    #: impedance (ANDES PQ p2p / p2z and FLoad ap).  wecc_full as shipped, with
    #: constant-power loads, fails at the trip instant of both units tried (buses 3 and 29);
    #: it runs with ANDES' default, constant impedance.
    load_ap: float = 0.0
    #: A decommitted unit's static generator stays in the power flow and the dynamic run at
    #: P = 0, holding its bus voltage (a synchronous condenser: no inertia, no governor):
    #: most areas of the reduced WECC have no other voltage control (measured: 13 instead of
    #: 9 of 60 points within the case's ratings solved).
    hold_voltage_offline: bool = False


IEEE39 = Base("ieee39/ieee39_full.xlsx", "TGOV1N", LOAD_QD_OVER_PD, LOAD_Q_RATIO_MEAN)
# wecc_full's loads: 75 % constant power, 25 % constant impedance (exponent 0.5).  The file
# gives no load model; constant power fails at the trip instant, and ANDES' default,
# constant impedance, sheds load as voltages sag, which swing does not model.  Measured
# against swing (benchmarks/bench_wecc.py's sampler, seed 0, points within the ratings,
# sessions 15-16): exponent 2: 200 points, MAE 0.185 Hz, bias -0.184 Hz, 21.6 % solved;
# 0: 136 points, MAE 0.053, bias +0.046, 11.3 %; 0.5: 200 points, see the case header.
WECC = Base("wecc/wecc_full.xlsx", "IEEEG1", keep_injections=True, load_ap=0.5,
            hold_voltage_offline=True)
BASES = (IEEE39, WECC)


def base_of(system: System, signature: Callable[[str], tuple[set, set]]) -> Base | None:
    """The first base whose buses include the System's and whose GENROU buses include every
    unit's bus; ``signature(file)`` gives a case's (bus ids, GENROU buses)."""
    buses = set(system.network.bus.tolist())
    unit_buses = set(system.units.bus.tolist())
    for base in BASES:
        bus_ids, genrou_buses = signature(base.file)
        if buses <= bus_ids and unit_buses <= genrou_buses:
            return base
    return None

"""Which trips a criterion secures on a schedule, and the float64 forward pass that judges
them (the check every branch-and-check schedule passes before it is accepted)."""
from __future__ import annotations

import numpy as np

from fscuc.closedloop import secured_trips
from fscuc.system.features import features, row_inputs
from fscuc.types import TrainedModel

#: The feature sets whose networks read more than the trip slot: the lazy formulation's.
LAZY_FEATURE_SETS = ("headroom", "paper+context")

def reads_dispatch(net: TrainedModel) -> bool:
    """Whether ``net`` reads more than the trip slot (a commitment's secure set is then a
    region of the whole dispatch, not an interval of one output)."""
    return net.feature_set in LAZY_FEATURE_SETS


#: Near ties: the MILP secures every unit above ``top - tie_mw - TIE_EPS_MW`` (a superset of
#: what the validation trips, ``>= top - tie_mw``, whatever the solver's tolerance).
TIE_EPS_MW = 1e-4


def trips(sched: dict, criterion: str, tie_mw: float = 0.0) -> list[tuple[int, int]]:
    """Every (hour, unit) trip the criterion secures on a schedule: the eq. (3) largest unit
    per hour (an hour with nobody online: unit 0's zero slot, as ``features()`` evaluates
    it) and, with ``tie_mw`` > 0, every online unit within it of the largest; or every
    online unit."""
    u = np.rint(sched["commitment"]).astype(np.int8)
    rows, units = secured_trips(u, sched["dispatch_mw"], criterion,
                                tie_mw + TIE_EPS_MW if tie_mw > 0 else None)
    out = {(int(t), int(g)) for t, g in zip(rows, units)}
    if criterion == "largest-unit":  # the idle hours: features() reads unit 0's zero slot
        out |= {(int(t), 0) for t in np.flatnonzero(~u.any(axis=1))}
    return sorted(out)


def trip_features(net: TrainedModel, system, day, sched: dict, pairs) -> np.ndarray:
    """``features()`` [len(pairs), F] of each (hour, tripped unit) of ``pairs`` (non-empty)."""
    t = np.array([a for a, _ in pairs])
    g = np.array([b for _, b in pairs])
    u, p = np.asarray(sched["commitment"])[t], np.asarray(sched["dispatch_mw"])[t]
    ctx = row_inputs(net.feature_set, np.asarray(day.load_mw)[t],
                     np.asarray(sched["wind_used_mw"])[t])
    return features(u, p, g, feature_set=net.feature_set, pmax_mw=system.units.pmax_mw,
                    **ctx)


def trip_outputs(net: TrainedModel, system, day, sched: dict, pairs) -> np.ndarray:
    """The forward pass of ``features()`` for each (hour, tripped unit) of ``pairs``."""
    if not pairs:
        return np.zeros(0)
    return net.forward(trip_features(net, system, day, sched, pairs))


def insecure(net, system, day, sched, criterion, tie_mw: float = 0.0,
             bound_t: np.ndarray | None = None) -> list[tuple[int, int]]:
    """The secured (hour, unit) trips predicted below their hour's bound (``bound_t``, [T];
    None: ``net.bound`` in every hour)."""
    pairs = trips(sched, criterion, tie_mw)
    y = trip_outputs(net, system, day, sched, pairs)
    return [pq for pq, v in zip(pairs, y)
            if v < (net.bound if bound_t is None else bound_t[pq[0]])]

"""The ``[uc]`` settings of one UC solve, declared once (type, default, range, meaning).

Pure data: no solver import, so the study loader reads it without loading python-mip.
:func:`check_uc_settings` returns the normalised plain dict every stored key is computed
from (its layout is part of the cache keys: ``tie_mw`` is left out when 0, as it always was);
:class:`UCSettings` is the same table as one frozen, typed object, which a solve passes down.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from fscuc.config import Key, Section
from fscuc.errors import ParamError
from fscuc.milp.pins import VALUES as PIN_VALUES, Pin, check_pins, pins_of

FORMULATIONS = ("tight", "paper", "check")
CRITERIA = ("largest-unit", "every-online-unit")
#: The largest back-off of one hour (Hz): far beyond any nadir predictor's error.
MAX_BACKOFF_HZ = 10.0
_BACKOFF_VALUES = f"a list of numbers in [0, {MAX_BACKOFF_HZ:g}] Hz, one per hour of the day " \
                  "(empty: no back-off)"


def _backoff(value: Any) -> list[float]:
    """``backoff_hz`` checked: finite numbers in [0, MAX_BACKOFF_HZ]; all zeros is none ([])."""
    ok = isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        and 0.0 <= v <= MAX_BACKOFF_HZ for v in value)
    if not ok:
        raise ParamError("backoff_hz", f"expected {_BACKOFF_VALUES}, got {value!r}")
    return [float(v) for v in value] if any(value) else []

UC = Section("uc", "The unit-commitment MILP of every case (a case's `uc = {...}` overrides "
             "single keys).", (
    Key("formulation", FORMULATIONS, "check",
        "how the predictor enters the MILP: branch-and-check (`check`; copies at visited "
        "commitments for multi-input features), the network embedded with interval/LP bounds "
        "(`tight`), or the paper's big-M (`paper`)"),
    Key("criterion", CRITERIA, "largest-unit",
        "which trips must be predicted secure: the hour's largest unit (eq. 3) or every online "
        "unit"),
    Key("time_limit_s", "num", 60.0, "wall-clock limit of the whole solve, seconds",
        range=(0.0, 1e6), lo_open=True),
    Key("mip_gap", "num", 1e-4, "relative optimality gap at which the solve stops",
        range=(0.0, 1.0)),
    Key("threads", "int", 2, "solver threads (0: the solver's choice)", range=(0, 256)),
    Key("reserve_frac", "num", 0.0, "spinning reserve as a share of the hour's load",
        range=(0.0, 1.0)),
    Key("reserve_largest_unit", "bool", False,
        "spinning reserve of at least the hour's largest output (n-1)"),
    Key("line_limits", "bool", True, "DC line-flow limits (PTDF)"),
    Key("shedding", "bool", True, "allow load shedding at `voll_per_mwh`"),
    Key("voll_per_mwh", "num", 10000.0, "value of lost load, $/MWh", range=(0.0, 1e7),
        lo_open=True),
    Key("curtailment", "bool", True, "allow wind curtailment"),
    Key("curtail_cost_per_mwh", "num", 0.0, "price of curtailed wind, $/MWh",
        range=(0.0, 1e5)),
    Key("min_up_down", "bool", True, "minimum up and down times"),
    Key("ramps", "bool", True, "ramp limits"),
    Key("initial_state", "bool", True, "the case's initial commitment and hours in state"),
    Key("bound_tightening", "bool", True,
        "LP/enumeration bounds on every neuron (`tight`) and the proven shed cap"),
    Key("bounds", ("enumerate", "lp"), "enumerate",
        "neuron bounds by enumerating commitments (<= 12 units) or by LPs"),
    Key("mip_start", "bool", True, "a heuristic secure schedule as the MIP start"),
    Key("start_time_frac", "num", 0.25, "share of the limit the heuristic start may use",
        range=(0.0, 0.9)),
    Key("root_lp", "bool", True, "solve the root LP for a valid bound"),
    Key("polish", "bool", True,
        "fix the binaries and re-solve the LP (network equations to LP precision)"),
    Key("cut_rounds", "int", 5, "root rounds of envelope cuts", range=(0, 100)),
    Key("hull_rounds", "int", 8,
        "check, every-online-unit: root rounds of per-hour hull cuts (0: envelope cuts)",
        range=(0, 100)),
    Key("stricter_start", "bool", True,
        "check, largest-unit, limits >= 100 s: start from the every-online-unit schedule"),
    Key("commit_costs", "bool", True,
        "check-lazy, <= 12 units, one-hidden-layer networks: bound the solve by each hour's "
        "secure commitment costs (a HiGHS MILP beside the master; see docs/milp.md)"),
    Key("tie_mw", "num", 0.0,
        "largest-unit: also secure every online unit within this of the hour's largest "
        "output (near ties; check-lazy only so far)", range=(0.0, 1e4)),
    Key("backoff_hz", "any", [],
        "per-hour back-off of a nadir predictor's bound: hour t asks prediction >= bound + "
        "backoff_hz[t] (iterative back-off, Roald & Andersson 2018)", check=_backoff,
        values=_BACKOFF_VALUES),
    # set by a back-off closed loop (fscuc.runner): a round's UC is a restriction of the one
    # before it (the same model, no hour's bound lower), so that round's proven bound holds
    Key("bound_floor", "num", None,
        "a proven lower bound on this UC's objective (the solve's bound starts there): the "
        "closed loop sets it to the previous round's bound when the round only raises "
        "bounds", optional=True),
    # set by a closed loop with `pin = true` (fscuc.runner): hours redispatched by
    # simulation, fixed in this solve (fscuc/milp/pins.py)
    Key("pinned", "any", [],
        "hours fixed to a simulator-verified point: each hour's commitment, dispatch, wind "
        "and shed load are fixed and its learned constraint is replaced by that point's "
        "simulation (set by a closed loop with `pin = true`)", check=check_pins,
        values=PIN_VALUES),
))


def check_uc_settings(params: dict | None) -> dict[str, Any]:
    """Validate and normalise a ``[uc]`` table (defaults filled in).

    Unknown key -> ParamError with the closest name; out of range -> ParamError with the range.
    """
    return _written(UC.read(params))


def _written(out: dict[str, Any]) -> dict[str, Any]:
    """``out`` without the keys written only when set (existing solves keep their keys)."""
    if out["tie_mw"] == 0.0:
        del out["tie_mw"]
    if out["commit_costs"]:  # the default: solves stored before it keep their keys
        del out["commit_costs"]
    if not out["backoff_hz"]:
        del out["backoff_hz"]
    if out.get("bound_floor", 0.0) is None:
        del out["bound_floor"]
    if not out["pinned"]:
        del out["pinned"]
    return out


@dataclasses.dataclass(frozen=True)
class UCSettings:
    """One solve's ``[uc]`` table, validated once (the fields are the keys of :data:`UC`, in
    its order; ``tests/test_milp_settings.py`` keeps them in step)."""

    formulation: str
    criterion: str
    time_limit_s: float
    mip_gap: float
    threads: int
    reserve_frac: float
    reserve_largest_unit: bool
    line_limits: bool
    shedding: bool
    voll_per_mwh: float
    curtailment: bool
    curtail_cost_per_mwh: float
    min_up_down: bool
    ramps: bool
    initial_state: bool
    bound_tightening: bool
    bounds: str
    mip_start: bool
    start_time_frac: float
    root_lp: bool
    polish: bool
    cut_rounds: int
    hull_rounds: int
    stricter_start: bool
    commit_costs: bool = True
    tie_mw: float = 0.0
    backoff_hz: tuple[float, ...] = ()  # empty: no back-off (all zeros are read as empty)
    bound_floor: float | None = None
    pinned: tuple[Pin, ...] = ()  # empty: no hour pinned

    @classmethod
    def of(cls, params: "UCSettings | Mapping[str, Any] | None") -> "UCSettings":
        """``params`` validated (a ``[uc]`` table) or as it is (already settings)."""
        if isinstance(params, cls):
            return params
        values = UC.read(params)
        return cls(**{**values, "backoff_hz": tuple(values["backoff_hz"]),
                      "pinned": pins_of(values["pinned"])})

    def replace(self, **changes: Any) -> "UCSettings":
        """The same settings with ``changes`` (validated again)."""
        return UCSettings.of({**self.as_dict(), **changes})

    def as_dict(self) -> dict[str, Any]:
        """Exactly :func:`check_uc_settings`'s dict (``tie_mw``, ``backoff_hz`` only when
        set)."""
        return _written({**dataclasses.asdict(self), "backoff_hz": list(self.backoff_hz),
                         "pinned": [p.as_dict() for p in self.pinned]})

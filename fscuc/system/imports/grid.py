"""What a reader gives: a grid as its source files describe it, every number with its source.

A reader fills only what its files say; :mod:`fscuc.system.imports.complete` then fills the
rest from the one defaults table and records each filled value as an assumption.  Source
labels name the file tag and the table and column (``"[R] generator MBASE"``); the tags are
explained in :attr:`Grid.sources`.
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Governor:
    """A turbine-governor reduced to the case format's TGOV1 form, still on its own base
    (``base_mva``: the governor's turbine rating, else its machine's): the completion step
    converts R and VMAX to the unit's MW rating once Pmax is known."""

    model: str
    base_mva: float
    r_pu: float
    t1_s: float
    t2_s: float
    t3_s: float
    vmax_pu: float
    labels: dict[str, str]  # "r_pu" / "t1_s" / ... -> source label


@dataclass
class Generator:
    """One static generator of the source, with whatever machine data the source has.

    ``values`` holds case-format unit fields the source gives (``mva``, ``pmax_mw``,
    ``h_s``, ...), ``sources`` their labels; ``missing`` says why a field the reader looked
    for is absent (``"PT = 9999, PSS/E's 'no limit'"``)."""

    idx: str  # the source's own id (ANDES idx, MATPOWER gen row)
    bus: int
    in_service: bool
    p0_mw: float
    wind: bool = False
    values: dict[str, float] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)
    governor: Governor | None = None
    models: tuple[str, ...] = ()  # dynamic models attached (GENROU, GENSAL, HYGOV, ...)
    dynamic_data: bool = False  # the source has dynamic data at all (a .dyr, or in the xlsx)
    skip: str = ""  # why it is no unit at all (a condenser: no active power)

    def put(self, name: str, value: float, source: str) -> None:
        self.values[name] = float(value)
        self.sources[name] = source


@dataclass
class Branch:
    bus_from: int
    bus_to: int
    x_pu: float  # on the system base
    rating_mw: float | None  # None: the source has no rating (0 or absent)
    label: str  # "line 1-2", "transformer 2-30"


@dataclass
class Grid:
    """The source's network, loads and generators (in source order)."""

    name: str
    sources: dict[str, str]  # tag "[R]" -> "path (what read it)"
    base_mva: float
    base_source: str
    f_nominal_hz: float | None  # None: the source does not say
    f_source: str
    buses: list[int]
    bus_source: str
    loads_mw: dict[int, float]  # in-service load per bus, summed (may be < 0 before cleaning)
    load_source: str
    branches: list[Branch]
    branch_source: str
    generators: list[Generator]
    #: What was changed to fit the case format (folded series capacitors, dropped negative
    #: loads, ...), one line each, listed in the written file's assumptions.
    changes: list[str] = field(default_factory=list)

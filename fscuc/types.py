"""Plain data types that cross stage and plugin boundaries.

Arrays, not per-sample objects: every batch of operating points, labels or hours is a handful
of numpy arrays.  Plugins depend on these types and on :mod:`fscuc.protocols`, never on the
runner or the store.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

#: Two outputs closer than this are a tie for "the unit with the largest output" (eq. 3).
#: The tie rule (see :func:`fscuc.system.features.largest_unit`): the *lowest unit index*
#: among the units whose output is within ``TIE_TOL_MW`` of the maximum.
TIE_TOL_MW = 1e-3


@dataclass(frozen=True)
class Units:
    """The synchronous units of a system, one array entry per unit (length G).

    Per-unit quantities are on the unit's own MVA base unless the name says otherwise.
    """

    name: tuple[str, ...]
    bus: np.ndarray  # int, bus number of the terminal
    mva: np.ndarray  # machine rating, MVA
    pmin_mw: np.ndarray
    pmax_mw: np.ndarray
    h_s: np.ndarray  # inertia constant H on the machine MVA base, s (M = 2H)
    d_pu: np.ndarray  # mechanical damping on the machine MVA base
    xd1_pu: np.ndarray  # transient reactance x'd on the machine MVA base
    gov_r_pu: np.ndarray  # governor droop on the unit's MW rating
    gov_t1_s: np.ndarray  # governor (valve) lag
    gov_t2_s: np.ndarray  # turbine lead
    gov_t3_s: np.ndarray  # turbine lag
    gov_pmax_pu: np.ndarray  # turbine output limit as a share of the MW rating
    cost_noload_per_h: np.ndarray  # pi^F in eq. (1), $/h while online
    cost_per_mwh: np.ndarray  # pi^C in eq. (1), $/MWh
    cost_startup: np.ndarray  # pi^U in eq. (1), $ per start
    min_up_h: np.ndarray
    min_down_h: np.ndarray
    ramp_mw_per_h: np.ndarray
    startup_ramp_mw: np.ndarray
    shutdown_ramp_mw: np.ndarray
    init_on: np.ndarray  # bool, status in the hour before the day
    init_hours: np.ndarray  # hours already spent in that status
    init_p_mw: np.ndarray  # output in the hour before the day

    @property
    def count(self) -> int:
        return len(self.name)

    @property
    def kinetic_energy_mws(self) -> np.ndarray:
        """Stored kinetic energy of each unit when online, MW·s (H · S)."""
        return self.h_s * self.mva


@dataclass(frozen=True)
class WindFarms:
    name: tuple[str, ...]
    bus: np.ndarray
    capacity_mw: np.ndarray
    # Synthetic inertia (s on the farm rating) and droop (pu on rating); 0 means none.
    synthetic_h_s: np.ndarray
    droop_r_pu: np.ndarray


@dataclass(frozen=True)
class Network:
    bus: np.ndarray  # bus numbers
    base_mva: float
    # Branches: from bus, to bus, series reactance (pu on base_mva), rating (MW; 0 = unlimited)
    branch_from: np.ndarray
    branch_to: np.ndarray
    branch_x_pu: np.ndarray
    branch_rating_mw: np.ndarray
    # Share of the system load at each bus (sums to 1), so an hour's load maps onto buses.
    load_share: np.ndarray


@dataclass(frozen=True)
class System:
    """A case: network, synchronous units and wind farms."""

    name: str
    f_nominal_hz: float
    units: Units
    wind: WindFarms
    network: Network
    load_damping_pu: float  # load-frequency sensitivity: % load change per % frequency change
    source: str = ""  # the case file it was loaded from
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass
class OperatingPoints:
    """n pre-contingency operating points and the unit each one trips.

    ``tripped[i]`` is the index of the unit lost in sample i (the largest-output unit under
    the paper's criterion, any online unit under ``every-online-unit``).  ``group[i]`` ties
    samples that share one operating point (several trips of the same point).
    """

    commitment: np.ndarray  # int8 [n, G]
    dispatch_mw: np.ndarray  # float64 [n, G]
    wind_mw: np.ndarray  # float64 [n, W], wind actually injected (after curtailment)
    load_mw: np.ndarray  # float64 [n]
    tripped: np.ndarray  # int64 [n]
    group: np.ndarray | None = None  # int64 [n]

    def __len__(self) -> int:
        return int(self.load_mw.shape[0])


@dataclass
class Labels:
    """Simulated post-contingency response, one entry per operating point."""

    nadir_hz: np.ndarray  # the label: minimum frequency over all buses (tripped bus excluded)
    coi_nadir_hz: np.ndarray  # centre-of-inertia nadir
    rocof_hz_s: np.ndarray  # initial COI rate of change of frequency (negative for a loss)
    qss_hz: np.ndarray  # quasi-steady-state frequency at the end of the run
    t_nadir_s: np.ndarray  # time of the nadir after the trip
    nadir_bus: np.ndarray  # int, bus where the nadir occurred
    converged: np.ndarray  # bool
    wall_s: np.ndarray  # simulator wall seconds spent on each sample
    simulator: str = ""
    simulator_version: str = ""


@dataclass(frozen=True)
class Layer:
    """An affine layer y = W x + b (W is [out, in]); ReLU follows every layer but the last."""

    weight: np.ndarray  # float64 [out, in]
    bias: np.ndarray  # float64 [out]


@dataclass
class TrainedModel:
    """A trained predictor reduced to what the MILP embeds and the store keeps.

    Every built-in predictor is a piecewise-linear map of the raw feature vector:
    ``forward(X) = L_k(ReLU(... ReLU(L_1 X)))`` (a single layer is a linear model).  An operating
    point is predicted secure iff ``forward(x) >= bound``.  For ``output == "nadir_hz"`` the
    output is a nadir in Hz and ``bound`` is the study limit plus any margin; for ``"score"``
    (a classifier logit, a kinetic-energy surplus) only the comparison with ``bound`` means
    anything.
    """

    predictor: str  # plugin name
    layers: list[Layer]
    output: Literal["nadir_hz", "score"]
    bound: float
    feature_set: str = "paper"
    margin_hz: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)  # e.g. train seconds, epochs, coverage

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Float64 forward pass; ``x`` is [n, F] (or [F]); returns [n] (or a scalar)."""
        h = np.asarray(x, dtype=np.float64)
        single = h.ndim == 1
        h = np.atleast_2d(h)
        for i, layer in enumerate(self.layers):
            h = h @ layer.weight.T + layer.bias
            if i < len(self.layers) - 1:
                h = np.maximum(h, 0.0)
        out = h[:, 0]
        return out[0] if single else out

    def predict_secure(self, x: np.ndarray) -> np.ndarray:
        return self.forward(x) >= self.bound

    @property
    def hidden(self) -> list[int]:
        return [layer.weight.shape[0] for layer in self.layers[:-1]]

    @property
    def n_parameters(self) -> int:
        return int(sum(layer.weight.size + layer.bias.size for layer in self.layers))


@dataclass
class Day:
    """One UC horizon: hourly system load and available wind per farm."""

    load_mw: np.ndarray  # [T]
    wind_mw: np.ndarray  # [T, W] available wind
    name: str = "day"

    @property
    def hours(self) -> int:
        return int(self.load_mw.shape[0])


@dataclass
class Solution:
    """The outcome of one UC solve; arrays are [T, G] unless noted."""

    status: str  # optimal | feasible | time_limit_no_incumbent | infeasible | error | ...
    objective: float | None
    best_bound: float | None
    gap: float | None  # relative, (objective - bound) / |objective|
    wall_s: float
    first_incumbent_s: float | None
    nodes: int | None
    root_lp: float | None
    n_vars: int
    n_binaries: int
    n_constraints: int
    neurons_total: int = 0
    neurons_folded: int = 0
    commitment: np.ndarray | None = None  # int8 [T, G]
    dispatch_mw: np.ndarray | None = None  # [T, G]
    wind_used_mw: np.ndarray | None = None  # [T, W]
    shed_mw: np.ndarray | None = None  # [T]
    predicted_nadir: np.ndarray | None = None  # [T] (largest-unit) or [T, G] (every-online-unit)
    exactness_err: float | None = None  # max |MILP network output - forward pass|
    message: str = ""
    info: dict[str, Any] = field(default_factory=dict)

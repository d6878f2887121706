"""The ``sfr`` simulator: the classic system-frequency-response model of a unit trip.

The single-machine equivalent of Anderson and Mirheydar (IEEE Trans. Power Syst. 5(3), 1990),
aggregated over the units that stay online after the trip.  With ``y`` the frequency
deviation in pu of nominal and every power in MW::

    2 E dy/dt = dPm - P_trip - D y                    (swing of the aggregate rotor)
    dPm       = -K (1 + F_H T_R s) / (1 + T_R s) y    (droop governors with reheat turbines)

* ``E = sum H_g S_g`` (MW s) of the online units after the trip (plus, with
  ``wind_response = "system"``, the case's synthetic inertia of wind farms that inject);
* ``K = sum Pmax_g / R_g`` (MW per pu) of the same units, ``R_g`` the droop on the MW rating;
* ``T_R`` and ``F_H T_R`` are the K-weighted means of the units' turbine lag ``gov_t3_s`` and
  lead ``gov_t2_s`` (the reheat time constant and high-pressure fraction of the classic model;
  the fast valve lag ``gov_t1_s`` is neglected, as in the classic model);
* ``D = load_damping_pu * load_mw`` (MW per pu), plus the wind farms' droop ``C / R_w`` with
  ``wind_response = "system"`` (an instantaneous response acts as damping);
* ``P_trip`` is the pre-contingency output of ``points.tripped[i]``.

``method = "analytical"`` evaluates the closed-form step response (the model is linear:
two eigenvalues, the first zero of dy/dt after the trip is the nadir); ``method = "ode"``
integrates the same equations with scipy's ``solve_ivp`` and stops at that zero, which also
allows ``headroom = "limit"``: the governors' total response is capped at the online units'
spare capacity ``sum(gov_pmax_pu * Pmax_g - P_g)``.  A system that cannot settle (the cap
binds and there is no damping) is returned unconverged with NaN metrics.

The model has one frequency, so ``nadir_hz == coi_nadir_hz`` and ``nadir_bus = -1`` (no bus).
Times are seconds after the trip; the nadir is the minimum over ``[0, t_end_s]``.
"""
from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

import fscuc.api as fa

PARAMS = ("method", "headroom", "t_end_s", "wind_response")


def aggregate(system: fa.System, points: fa.OperatingPoints, wind_response: bool
              ) -> dict[str, np.ndarray]:
    """The single-machine-equivalent parameters of every sample (arrays of length n)."""
    un = system.units
    u = np.asarray(points.commitment) > 0
    p = np.where(u, np.asarray(points.dispatch_mw, dtype=np.float64), 0.0)
    n = u.shape[0]
    trip = np.asarray(points.tripped, dtype=np.int64)
    rows = np.arange(n)
    has_trip = trip >= 0
    post = u.copy()
    post[rows[has_trip], trip[has_trip]] = False
    p_trip = np.where(has_trip, p[rows, np.maximum(trip, 0)], 0.0)

    energy = (un.h_s * un.mva * post).sum(axis=1)
    k_unit = np.where(post, un.pmax_mw / un.gov_r_pu, 0.0)
    k = k_unit.sum(axis=1)
    k_safe = np.where(k > 0, k, 1.0)
    t_r = np.where(k > 0, (k_unit * un.gov_t3_s).sum(axis=1) / k_safe, 1.0)
    f_h = np.where(k > 0, (k_unit * un.gov_t2_s).sum(axis=1) / k_safe, 0.0) / t_r
    damping = system.load_damping_pu * np.asarray(points.load_mw, dtype=np.float64)
    headroom = (np.maximum(un.gov_pmax_pu * un.pmax_mw - p, 0.0) * post).sum(axis=1)
    if wind_response and len(system.wind.name):
        w = system.wind
        injecting = np.asarray(points.wind_mw, dtype=np.float64) > 0
        energy = energy + (w.synthetic_h_s * w.capacity_mw * injecting).sum(axis=1)
        droop = np.where(w.droop_r_pu > 0, w.capacity_mw / np.where(w.droop_r_pu > 0,
                                                                     w.droop_r_pu, 1.0), 0.0)
        damping = damping + droop.sum()
    return {"energy": energy, "k": k, "t_r": t_r, "f_h": f_h, "damping": damping,
            "p_trip": p_trip, "headroom": headroom, "dead": ~post.any(axis=1)}


def _analytical(a: dict[str, np.ndarray], i: int, t_end: float) -> tuple[float, float]:
    """(nadir deviation in pu, time after the trip) of sample ``i`` in closed form."""
    e, k, t_r, f_h, d, dp = (float(a[key][i]) for key in
                             ("energy", "k", "t_r", "f_h", "damping", "p_trip"))
    y_ss = -dp / (k + d)
    e0, e1 = -y_ss, -dp / (2.0 * e)  # the transient y - y_ss and its slope at t = 0
    # State [y, q] with q = y / (1 + T_R s): dy/dt = -a_ y - b_ q - dp / 2E, dq/dt = (y - q) / T_R
    a_ = (k * f_h + d) / (2.0 * e)
    b_ = k * (1.0 - f_h) / (2.0 * e)
    c_ = 1.0 / t_r
    trace, det = -a_ - c_, c_ * (a_ + b_)
    disc = complex(trace * trace - 4.0 * det)
    root = disc ** 0.5
    lam1, lam2 = (trace + root) / 2.0, (trace - root) / 2.0

    if abs(root) <= 1e-9 * abs(trace):  # critically damped: y - y_ss = (e0 + g t) e^{lam t}
        lam = trace / 2.0
        g = e1 - lam * e0
        t_star = -e1 / (lam * g) if g != 0.0 else -1.0

        def y_at(t: float) -> float:
            return y_ss + (e0 + g * t) * np.exp(lam * t)
    else:
        al1 = (e1 - lam2 * e0) / (lam1 - lam2)
        al2 = e0 - al1
        ratio = -(lam2 * al2) / (lam1 * al1)
        if abs(root.imag) > 0.0:  # oscillatory: e^{2 i w_d t} = ratio, |ratio| = 1
            w_d = root.imag / 2.0
            t_star = float(np.mod(np.angle(ratio), 2.0 * np.pi)) / (2.0 * w_d)
        elif ratio.real > 0.0:  # two real modes: one extremum, if it lies after the trip
            t_star = float(np.log(ratio.real)) / (lam1 - lam2).real
        else:
            t_star = -1.0

        def y_at(t: float) -> float:
            return y_ss + (al1 * np.exp(lam1 * t) + al2 * np.exp(lam2 * t)).real
    # No extremum in (0, t_end]: the frequency falls monotonically over the run.
    t_nadir = t_star if 0.0 < t_star <= t_end else t_end
    return float(y_at(t_nadir)), float(t_nadir)


def _ode(a: dict[str, np.ndarray], i: int, t_end: float, limit: bool) -> tuple[float, float]:
    """(nadir deviation in pu, time after the trip) of sample ``i`` by numerical integration."""
    from scipy.integrate import solve_ivp

    e, k, t_r, f_h, d, dp, cap = (float(a[key][i]) for key in
                                  ("energy", "k", "t_r", "f_h", "damping", "p_trip", "headroom"))

    def rhs(_t: float, x: np.ndarray) -> np.ndarray:
        y, q = x
        pm = -k * f_h * y - k * (1.0 - f_h) * q
        if limit:
            pm = min(pm, cap)
        return np.array([(pm - dp - d * y) / (2.0 * e), (y - q) / t_r])

    def slope(t: float, x: np.ndarray) -> float:
        return rhs(t, x)[0]

    slope.terminal, slope.direction = True, 1.0  # dy/dt crosses zero upwards: the nadir
    sol = solve_ivp(rhs, (0.0, t_end), np.zeros(2), method="RK45", rtol=1e-10, atol=1e-13,
                    events=slope, max_step=min(0.05, t_end / 20.0))
    if not sol.success:
        return float("nan"), float("nan")
    if len(sol.t_events[0]):
        return float(sol.y_events[0][0][0]), float(sol.t_events[0][0])
    return float(sol.y[0, -1]), float(sol.t[-1])


class SfrSimulator:
    """Single-machine-equivalent system frequency response (see the module docstring)."""

    name = "sfr"
    version = "1.0.0"

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """``method`` ("analytical" or "ode"), ``headroom`` ("ignore", or "limit": cap the
        governors at the units' spare capacity; needs ``method = "ode"``), ``t_end_s`` (30, the
        window after the trip in which the nadir is sought) and ``wind_response`` ("system":
        the case's wind synthetic inertia and droop; "none")."""
        p = dict(params or {})
        fa.check_keys(p, PARAMS)
        out = {"method": fa.choice(p, "method", ("analytical", "ode"), "analytical"),
               "headroom": fa.choice(p, "headroom", ("ignore", "limit"), "ignore"),
               "t_end_s": fa.number(p, "t_end_s", 30.0, lo=0.0, lo_open=True, hi=600.0),
               "wind_response": fa.choice(p, "wind_response", ("system", "none"), "system")}
        if out["headroom"] == "limit" and out["method"] != "ode":
            raise fa.ParamError("headroom", "'limit' needs method = \"ode\" (the closed form "
                                            "is linear)")
        return out

    def simulate(
        self,
        system: fa.System,
        points: fa.OperatingPoints,
        params: Mapping[str, Any],
        progress: fa.Progress = fa.no_progress,
    ) -> fa.Labels:
        p = self.check_params(params)
        fa.check_points(system, points)
        n = len(points)
        f0 = system.f_nominal_hz
        agg = aggregate(system, points, p["wind_response"] == "system")
        limit = p["headroom"] == "limit"
        nadir = np.full(n, np.nan)
        t_nadir = np.full(n, np.nan)
        qss = np.full(n, np.nan)
        rocof = np.full(n, np.nan)
        converged = np.zeros(n, dtype=bool)
        wall = np.zeros(n)
        for i in range(n):
            t0 = time.perf_counter()
            dp, k, d = agg["p_trip"][i], agg["k"][i], agg["damping"][i]
            if agg["dead"][i] or agg["energy"][i] <= 0.0:
                pass  # nothing left spinning: unconverged, NaN metrics
            elif dp <= 0.0:  # no event (tripped = -1) or an idle unit: the frequency stays flat
                nadir[i], t_nadir[i], qss[i], rocof[i], converged[i] = f0, 0.0, f0, 0.0, True
            else:
                y_ss = -dp / (k + d) if k + d > 0 else -np.inf
                if limit and -k * y_ss > agg["headroom"][i]:  # the cap binds at equilibrium
                    y_ss = -(dp - agg["headroom"][i]) / d if d > 0 else -np.inf
                if np.isfinite(y_ss):
                    with np.errstate(all="ignore"):
                        y, t = (_ode(agg, i, p["t_end_s"], limit) if p["method"] == "ode"
                                else _analytical(agg, i, p["t_end_s"]))
                    if np.isfinite(y) and np.isfinite(t):
                        nadir[i], t_nadir[i] = f0 * (1.0 + y), t
                        qss[i] = f0 * (1.0 + y_ss)
                        rocof[i] = -f0 * dp / (2.0 * agg["energy"][i])
                        converged[i] = True
            wall[i] = time.perf_counter() - t0
            progress(1, total=n)
        return fa.Labels(
            nadir_hz=nadir, coi_nadir_hz=nadir.copy(), rocof_hz_s=rocof, qss_hz=qss,
            t_nadir_s=t_nadir, nadir_bus=np.full(n, -1, dtype=np.int64), converged=converged,
            wall_s=wall, simulator=self.name, simulator_version=self.version)


@fa.hookimpl
def fscuc_register_simulators(register) -> None:
    register(SfrSimulator())

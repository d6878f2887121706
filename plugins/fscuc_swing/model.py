"""Batched multi-machine swing model of a unit trip (the physics of the ``swing`` simulator).

Model (all powers in MW, speed deviations ``w`` in pu of nominal, angles in rad):

* Network: the linearised (DC, x-only) network of the case plus each online machine's
  transient reactance x'd from its terminal bus to an internal node.  Eliminating the buses
  (Kron reduction, :mod:`fscuc_swing.network`) gives ``Pe = K delta + L P_bus``: ``K`` the reduced [G, G] synchronising
  matrix, ``L`` [G, B] maps bus injections to machine powers.  Bus angles are a linear map of
  the internal angles, ``theta = Gamma delta + Z P_bus``, so bus frequencies are
  ``w_bus = Gamma w`` (rows of Gamma sum to 1: a weighted mean of nearby machine speeds; the
  small term from the rate of change of frequency-dependent injections is neglected).
* Machines: ``2 H_i S_i dw_i/dt = Pm_i - Pe_i - D_i S_i (w_i - w_coi)``,
  ``d delta_i/dt = 2 pi f0 w_i``.  Damping acts on the speed relative to the centre of inertia
  (damper windings see slip against the network, not against 50 Hz), so it damps inter-machine
  swings without adding steady-state frequency support.
* Governor-turbine (TGOV1-like, per unit of the MW rating P_r): valve
  ``T1 dv/dt = P0 - (P_r / R) w - v`` limited to ``[0, gov_pmax * P_r]`` (non-windup),
  turbine lead-lag ``Pm = (1 + s T2) / (1 + s T3) v``.
* Loads: constant power at the case's bus shares, with frequency sensitivity
  ``P_load_b (1 + D_load w_bus_b)``.  Wind farms inject constant power; if the case gives
  ``synthetic_h_s`` / ``droop_r_pu`` they add ``-2 H C dw_bus/dt - (C / R) w_bus``, C the farm
  capacity: inertia only from farms that inject (a still rotor stores nothing), droop limited
  to the farm's unused capacity (curtailed wind) and to its output.
* Event: at ``t_trip_s`` the tripped unit's internal node is removed (its power and inertia
  are lost).  The pre-trip state is the DC power-flow equilibrium, so nothing moves before the
  trip and integration starts at the trip (fixed-step RK4).

Everything is batched: samples are the leading axis of every array (the state's second: it
is [4, n, G], component-major); the only Python loop is over time steps.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fscuc.types import OperatingPoints, System
from fscuc_swing import network


@dataclass
class Prepared:
    """Per-sample matrices of the post-trip system (leading axis: sample)."""

    k1: np.ndarray  # [n, G, G]: Pe = k1 @ delta + dn @ w + c
    dn: np.ndarray  # [n, G, G]
    c: np.ndarray  # [n, G]
    minv: np.ndarray  # [n, G, G] or [n, G] (diagonal) inverse of the inertia matrix, 1/(MW s)
    m: np.ndarray  # [n, G] 2 H S of post-trip online machines (0 otherwise)
    coi_w: np.ndarray  # [n, G] centre-of-inertia weights m / sum(m)
    d_rel: np.ndarray  # [n, G] D S of post-trip online machines
    k_gov: np.ndarray  # [n, G] P_r / R of post-trip online machines
    v_max: np.ndarray  # [n, G]
    p0: np.ndarray  # [n, G] governor set-point (pre-trip dispatch; 0 if off or tripped)
    gamma: np.ndarray  # [n, R, G] bus-frequency map of the R buses watched for the nadir
    bus_mask: np.ndarray  # [n, R] True where a watched bus counts for the nadir
    bus_row: np.ndarray  # [R] index (into network.bus) of each watched bus
    dead: np.ndarray  # [n] no machine left after the trip (reported unconverged)
    delta0: np.ndarray  # [n, G]
    lw: np.ndarray | None  # [n, G, W] wind-bus columns of L (droop)
    gamma_w: np.ndarray | None  # [n, W, G]
    droop_k: np.ndarray | None  # [n, W] C / R (MW per pu), 0 where off
    droop_lo: np.ndarray | None  # [n, W]
    droop_hi: np.ndarray | None  # [n, W]
    p_trip: np.ndarray  # [n] MW lost
    headroom: np.ndarray  # [n, G] governor headroom (MW) of post-trip online machines
    load_eff: np.ndarray  # [n] MW of load (after absorbing the small balance mismatch)


def prepare(system: System, points: OperatingPoints, *, wind_response: bool = True,
            all_buses: bool = False, method: str | None = None) -> Prepared:
    """Post-trip matrices for a batch (``method``: see :func:`fscuc_swing.network.terms`).

    ``all_buses=False`` watches only the terminal buses of the machines online after the trip:
    every other bus angle solves ``sum_j y_bj (theta_b - theta_j) = P_b``, so its frequency is a
    weighted mean of its neighbours' and cannot be the strict minimum (discrete maximum
    principle).  The nadir is therefore the same as over all buses (tested), at G/B the cost.
    """
    units, net, wind = system.units, system.network, system.wind
    index = {b: i for i, b in enumerate(net.bus.tolist())}
    u0 = points.commitment.astype(np.float64)
    n, g = u0.shape
    rows = np.arange(n)
    tripped = points.tripped.astype(np.int64)
    has_trip = tripped >= 0
    u1 = u0.copy()
    u1[rows[has_trip], tripped[has_trip]] = 0.0
    dead = u1.sum(axis=1) == 0
    u1[dead] = u0[dead]  # keep the matrices regular; these samples are reported unconverged
    p = points.dispatch_mw * u0
    w_mw = np.asarray(points.wind_mw, dtype=np.float64).reshape(n, -1)
    # Absorb the (tolerated) balance mismatch into the load so the pre-trip state is exact.
    load_eff = p.sum(axis=1) + w_mw.sum(axis=1)
    p_bus = -load_eff[:, None] * net.load_share[None, :]
    wb = np.array([index[b] for b in wind.bus.tolist()], dtype=np.int64)
    if len(wb):
        np.add.at(p_bus.T, wb, w_mw.T)
    nt = network.terms(system, u0, u1, p, p_bus, load_eff, wb, all_buses, method)
    gb = nt.gb

    m = 2.0 * units.h_s * units.mva * u1
    m_safe = np.where(u1 > 0, m, 1.0)
    lw = gamma_w = droop_k = droop_lo = droop_hi = None
    minv: np.ndarray = 1.0 / m_safe
    if wind_response and len(wb):
        injecting = w_mw > 0
        h_w = wind.synthetic_h_s[None, :] * injecting
        r_w = wind.droop_r_pu
        k_w = np.where(r_w > 0, wind.capacity_mw / np.where(r_w > 0, r_w, 1.0), 0.0)
        lw, gamma_w = nt.lw, nt.gamma_w
        if np.any(h_w > 0):
            a = -np.einsum("ngw,nw,nwk->ngk", lw, 2.0 * h_w * wind.capacity_mw[None, :], gamma_w)
            minv = np.linalg.inv(np.eye(g)[None] * m_safe[:, :, None] + a * u1[:, :, None]
                                 * u1[:, None, :])
        if np.any(k_w > 0):
            droop_k = k_w[None, :] * np.ones((n, 1))
            droop_lo = -w_mw
            droop_hi = wind.capacity_mw[None, :] - w_mw
        else:
            lw = gamma_w = None

    p0 = p * u1
    v_max = np.maximum(units.gov_pmax_pu * units.pmax_mw, 0.0)[None, :] * u1
    v_max = np.maximum(v_max, p0)  # a set-point above the limit is not clipped at t = 0
    k_gov = units.pmax_mw / units.gov_r_pu * u1
    p_trip = np.where(has_trip, p[rows, np.maximum(tripped, 0)], 0.0)
    if all_buses:
        bus_row = np.arange(len(net.bus))
        bus_mask = np.ones((n, len(net.bus)), dtype=bool)
    else:
        bus_row = gb
        bus_mask = u1 > 0
    # The tripped unit's bus never counts (a bus shared with another unit included).
    trip_bus = np.where(has_trip, gb[np.maximum(tripped, 0)], -1)
    bus_mask &= bus_row[None, :] != trip_bus[:, None]
    return Prepared(
        k1=np.ascontiguousarray(nt.k1), dn=np.ascontiguousarray(nt.dn), c=nt.c, minv=minv, m=m,
        coi_w=m / np.maximum(m.sum(axis=1, keepdims=True), 1e-12),
        d_rel=units.d_pu * units.mva * u1, k_gov=k_gov, v_max=v_max, p0=p0,
        gamma=nt.gamma_watch, bus_mask=bus_mask, bus_row=bus_row, dead=dead,
        delta0=nt.delta0 * u1, lw=lw, gamma_w=gamma_w,
        droop_k=droop_k, droop_lo=droop_lo, droop_hi=droop_hi, p_trip=p_trip,
        headroom=np.maximum(v_max - p0, 0.0) * u1, load_eff=load_eff,
    )


#: Every RK4 stage reads each sample's [G, 2G] coupling matrix; batches whose matrices fit in
#: this much cache run faster per sample on wecc179-wind (29 units, 10,000 points on one
#: thread: 19.8 s CPU in batches of 311 against 26.8 s in batches of 2048) and give the same
#: labels (each sample's arithmetic is its own).
CACHE_BYTES = 4 * 2**20


def cache_batch(g: int) -> int:
    """Samples per batch for G units: the coupling matrices within CACHE_BYTES (ieee39-wind,
    10 units: 2,621, above the default batch_size)."""
    return max(128, CACHE_BYTES // (16 * g * g))


def _take(pr: Prepared, keep: np.ndarray) -> Prepared:
    return Prepared(**{k: (v if v is None or k == "bus_row" else v[keep])
                       for k, v in pr.__dict__.items()})


def equilibrium_w(pr: Prepared, load_damping_pu: float) -> np.ndarray:
    """Exact post-trip equilibrium speed deviation (pu) of the model, per sample.

    With all speeds equal to ``w = -x`` (x >= 0), governors give ``min(k_i x, h_i)`` (h the
    headroom to the valve limit), loads relieve ``D_load P_load x`` and wind droop
    ``min(k_w x, h_w)``: solve ``sum = P_trip`` on the piecewise-linear increasing function.
    """
    k = pr.k_gov
    h = pr.headroom
    lin = load_damping_pu * pr.load_eff
    if pr.droop_k is not None:
        k = np.concatenate([k, pr.droop_k], axis=1)
        h = np.concatenate([h, np.maximum(pr.droop_hi, 0.0)], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        bp = np.where(k > 0, h / np.where(k > 0, k, 1.0), np.inf)  # [n, J] breakpoints
    bp = np.sort(np.where(np.isfinite(bp), bp, np.inf), axis=1)
    bp_f = np.where(np.isfinite(bp), bp, 0.0)

    def f(x):  # x [n, P] -> [n, P]
        return np.minimum(k[:, None, :] * x[:, :, None], h[:, None, :]).sum(axis=2) \
            + lin[:, None] * x

    fb = np.where(np.isfinite(bp), f(bp_f), np.inf)
    target = pr.p_trip[:, None]
    # Segment: the last breakpoint with f <= target (or 0); slope beyond it is constant.
    below = fb <= target
    j = below.sum(axis=1)  # number of breakpoints below the target
    x_lo = np.where(j > 0, np.take_along_axis(bp_f, np.maximum(j - 1, 0)[:, None], 1)[:, 0], 0.0)
    f_lo = f(x_lo[:, None])[:, 0]
    # Slope just above x_lo: governors not yet at their limit plus the load term.
    free = (k * (x_lo[:, None] + 1e-12) < h) & (k > 0)
    slope = (k * free).sum(axis=1) + lin
    with np.errstate(divide="ignore", invalid="ignore"):
        x = x_lo + (pr.p_trip - f_lo) / slope
    x = np.where(pr.p_trip > 0, x, 0.0)
    return -x


def _derivative(system: System) -> Callable[[Prepared, np.ndarray], np.ndarray]:
    """``deriv(c, x)``: d/dt of the state x = [delta, w, v, x2] ([4, n, G]) of the post-trip
    system ``c`` (the Prepared arrays of the samples still running).

    Component-major, so every elementwise step runs on contiguous [n, G] blocks, in place
    where it can: on wecc179-wind (29 units, batches of 311) that is 23 % less time per call
    than the sample-major [n, 4G] layout, whose column slices are strided."""
    two_pi_f0 = 2.0 * np.pi * system.f_nominal_hz
    t3 = system.units.gov_t3_s[None, :]
    lead = system.units.gov_t2_s[None, :] / t3
    inv_t1, inv_t3 = 1.0 / system.units.gov_t1_s[None, :], 1.0 / t3

    def deriv(c: Prepared, x: np.ndarray) -> np.ndarray:
        delta, w, v, x2 = x
        out = np.empty_like(x)
        pe = np.matmul(c.k1, delta[:, :, None])[:, :, 0]
        pe += np.matmul(c.dn, w[:, :, None])[:, :, 0]
        pe += c.c
        if c.droop_k is not None:
            w_w = np.matmul(c.gamma_w, w[:, :, None])[:, :, 0]
            dp_w = np.clip(-c.droop_k * w_w, c.droop_lo, c.droop_hi)
            pe += np.matmul(c.lw, dp_w[:, :, None])[:, :, 0]
        w_coi = np.einsum("ng,ng->n", c.coi_w, w)[:, None]
        lag = np.subtract(v, x2, out=out[3])  # scaled by 1/T3 at the end: dx2/dt
        # acc = Pm - Pe - D (w - w_coi), Pm = x2 + (T2/T3)(v - x2); offline rows are all zero
        acc = lead * lag
        acc += x2
        acc -= pe
        damp = np.subtract(w, w_coi, out=pe)
        damp *= c.d_rel
        acc -= damp
        np.multiply(w, two_pi_f0, out=out[0])
        if c.minv.ndim == 2:  # diagonal inertia matrix
            np.multiply(acc, c.minv, out=out[1])
        else:
            out[1] = np.matmul(c.minv, acc[:, :, None])[:, :, 0]
        dv = np.multiply(c.k_gov, w, out=out[2])  # (P0 - k w - v) / T1
        np.subtract(c.p0, dv, out=dv)
        dv -= v
        dv *= inv_t1
        dv[((v >= c.v_max) & (dv > 0)) | ((v <= 0.0) & (dv < 0))] = 0.0  # non-windup limits
        lag *= inv_t3
        return out

    return deriv


class _Track:
    """The running minima of every sample (``nadir`` ...) and of the samples still running
    (``a_nad`` ...; written back when samples finish)."""

    def __init__(self, n: int, f0: float, ok: np.ndarray):
        self.nadir, self.t_nadir = np.full(n, f0), np.zeros(n)
        self.nadir_bus_idx = np.zeros(n, dtype=np.int64)
        self.coi_nadir, self.w_end = np.full(n, f0), np.zeros(n)
        self.ok = ok
        self.active = np.arange(n)
        self.a_nad, self.a_tn = self.nadir.copy(), self.t_nadir.copy()
        self.a_bus = self.nadir_bus_idx.copy()
        self.a_coi, self.a_wend = self.coi_nadir.copy(), self.w_end.copy()

    def write_back(self, sel: np.ndarray) -> None:
        idx = self.active[sel]
        self.nadir[idx], self.t_nadir[idx] = self.a_nad[sel], self.a_tn[sel]
        self.nadir_bus_idx[idx] = self.a_bus[sel]
        self.coi_nadir[idx], self.w_end[idx] = self.a_coi[sel], self.a_wend[sel]

    def keep(self, keep: np.ndarray) -> None:
        """Only the samples ``keep`` go on."""
        self.active = self.active[keep]
        self.a_nad, self.a_tn, self.a_bus = self.a_nad[keep], self.a_tn[keep], self.a_bus[keep]
        self.a_coi, self.a_wend = self.a_coi[keep], self.a_wend[keep]


def _integrate(pr: Prepared, deriv, x: np.ndarray, tr: _Track, *, f0: float, steps: int,
               h: float, stop_after_nadir: bool, hold_s: float, settle_hz: float) -> None:
    """Fixed-step RK4 from the trip, tracking each sample's nadir (bus and COI).

    Stops a sample once its nadir lies hold_s behind, frequency has recovered (settle_hz, or
    5 % of the dip if smaller) and the COI is rising; finished samples leave the arrays, so
    later steps cost less.
    """
    cur = pr
    for step in range(1, steps + 1):
        t = step * h
        k1 = deriv(cur, x)
        k2 = deriv(cur, x + 0.5 * h * k1)
        k3 = deriv(cur, x + 0.5 * h * k2)
        k4 = deriv(cur, x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        np.clip(x[2], 0.0, cur.v_max, out=x[2])
        w = x[1]
        f_bus = np.matmul(cur.gamma, w[:, :, None])[:, :, 0]
        f_bus[~cur.bus_mask] = np.inf
        j = np.argmin(f_bus, axis=1)
        f_min = f0 * (1.0 + f_bus[np.arange(len(j)), j])
        w_coi = (cur.coi_w * w).sum(axis=1)
        lower = f_min < tr.a_nad
        tr.a_nad[lower], tr.a_tn[lower], tr.a_bus[lower] = f_min[lower], t, j[lower]
        np.minimum(tr.a_coi, f0 * (1.0 + w_coi), out=tr.a_coi)
        tr.a_wend[:] = w_coi
        if step % 10 == 0 or step == steps:
            bad = ~np.isfinite(f_min) | (np.abs(w).max(axis=1) > 0.5)
            tr.ok[tr.active[bad]] = False
            if not stop_after_nadir:
                continue
            dcoi = (cur.coi_w * k4[1]).sum(axis=1)
            settle = np.minimum(settle_hz, 0.05 * (f0 - tr.a_nad))
            done = bad | ((t - tr.a_tn >= hold_s) & (dcoi >= 0.0) & (f_min - tr.a_nad >= settle))
            if done.any():
                tr.write_back(done)
                if done.all():
                    tr.active = tr.active[:0]
                    break
                keep = ~done
                tr.keep(keep)
                cur, x = _take(cur, keep), x[:, keep]
    if len(tr.active):
        tr.write_back(np.ones(len(tr.active), dtype=bool))


def simulate_arrays(system: System, points: OperatingPoints, *, t_end_s: float, dt_s: float,
                    t_trip_s: float, stop_after_nadir: bool, hold_s: float, settle_hz: float,
                    qss: str, wind_response: bool, all_buses: bool = False,
                    method: str | None = None) -> dict[str, np.ndarray]:
    """Simulate one batch; returns label arrays (see :class:`fscuc.types.Labels`)."""
    start = time.perf_counter()
    f0 = system.f_nominal_hz
    pr = prepare(system, points, wind_response=wind_response, all_buses=all_buses,
                 method=method)
    n, g = pr.m.shape
    deriv = _derivative(system)
    x = np.stack([pr.delta0, np.zeros((n, g)), pr.p0, pr.p0])
    d0 = deriv(pr, x)
    rocof = f0 * (pr.coi_w * d0[1]).sum(axis=1)
    tr = _Track(n, f0, ok=~pr.dead)
    _integrate(pr, deriv, x, tr, f0=f0, steps=int(round((t_end_s - t_trip_s) / dt_s)), h=dt_s,
               stop_after_nadir=stop_after_nadir, hold_s=hold_s, settle_hz=settle_hz)
    nadir, ok = tr.nadir, tr.ok
    w_eq = equilibrium_w(pr, system.load_damping_pu)
    qss_hz = f0 * (1.0 + w_eq) if qss == "equilibrium" else f0 * (1.0 + tr.w_end)
    nadir_bus = system.network.bus[pr.bus_row[tr.nadir_bus_idx]]
    no_trip = pr.p_trip <= 0
    # With nothing lost the trajectory stays flat: report the nadir time as 0 (at the event).
    t_nadir = np.where(no_trip & (nadir >= f0), 0.0, tr.t_nadir)
    wall = time.perf_counter() - start
    out = dict(nadir_hz=nadir, coi_nadir_hz=tr.coi_nadir, rocof_hz_s=rocof, qss_hz=qss_hz,
               t_nadir_s=t_nadir, nadir_bus=nadir_bus.astype(np.int64), converged=ok,
               wall_s=np.full(n, wall / max(n, 1)))
    for key in ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s"):
        out[key] = np.where(ok, out[key], np.nan)
    return out

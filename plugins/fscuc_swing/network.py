"""The network terms of the swing model: Kron reduction to the machines' internal nodes.

With ``x = Z E^T`` ([n, B, G], Z the inverse of the bus susceptance matrix with each online
machine's 1/x'd on its terminal bus) the machines see ``Pe = K delta + L P_bus`` and the buses
``theta = Gamma delta + ...`` (see :mod:`fscuc_swing.model`).  Two ways to get the terms:

* ``direct``: one [B, B] solve per sample.  Networks of up to :data:`DIRECT_MAX_BUSES` buses
  keep it: the stored ieee39-wind labels are its results, bit for bit.
* ``reduced``: the buses without a machine are eliminated once per batch (their block does not
  depend on the commitment), leaving one [Gb, Gb] solve per sample over the Gb machine buses;
  x at any other bus is a fixed linear map of x there.  The same terms to rounding
  (``tests/test_wecc_case.py``) at a fraction of the cost on wecc179-wind (131 buses, 29 units).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fscuc.types import System

#: Networks with more buses take the reduced path.
DIRECT_MAX_BUSES = 64
METHODS = ("direct", "reduced")


@dataclass
class Terms:
    """Network terms of a batch (leading axis: sample)."""

    delta0: np.ndarray  # [n, G] pre-trip internal angles
    k1: np.ndarray  # [n, G, G] post-trip synchronising matrix (MW per rad)
    c: np.ndarray  # [n, G] machine powers from the bus injections (MW)
    dn: np.ndarray  # [n, G, G] load-damping coupling (MW per pu speed)
    gamma_watch: np.ndarray  # [n, R, G] bus-frequency map of the watched buses
    lw: np.ndarray | None  # [n, G, W] wind-bus columns of L
    gamma_w: np.ndarray | None  # [n, W, G] bus-frequency map of the wind buses
    gb: np.ndarray  # [G] bus index of each unit


def bus_matrix(system: System) -> tuple[np.ndarray, np.ndarray]:
    """The [B, B] bus susceptance matrix (system pu) and each unit's bus index."""
    net = system.network
    nb = len(net.bus)
    index = {b: i for i, b in enumerate(net.bus.tolist())}
    fb = np.array([index[b] for b in net.branch_from.tolist()])
    tb = np.array([index[b] for b in net.branch_to.tolist()])
    yb = 1.0 / net.branch_x_pu
    bbus = np.zeros((nb, nb))
    np.add.at(bbus, (fb, fb), yb)
    np.add.at(bbus, (tb, tb), yb)
    np.add.at(bbus, (fb, tb), -yb)
    np.add.at(bbus, (tb, fb), -yb)
    return bbus, np.array([index[b] for b in system.units.bus.tolist()])


def machine_admittance(system: System) -> np.ndarray:
    """1 / x'd of each unit on the system base, [G]."""
    units = system.units
    return units.mva / (units.xd1_pu * system.network.base_mva)


def terms(system: System, u0: np.ndarray, u1: np.ndarray, p: np.ndarray, p_bus: np.ndarray,
          load_eff: np.ndarray, wb: np.ndarray, all_buses: bool,
          method: str | None = None) -> Terms:
    """The network terms for pre-trip commitments ``u0``, post-trip ``u1`` [n, G], dispatch
    ``p`` and bus injections ``p_bus`` (MW), by ``method`` (default: by network size)."""
    if method is None:
        method = "direct" if len(system.network.bus) <= DIRECT_MAX_BUSES else "reduced"
    if method not in METHODS:
        raise ValueError(f"method {method!r}; allowed: {', '.join(METHODS)}")
    if method == "direct":
        return _direct(system, u0, u1, p, p_bus, load_eff, wb, all_buses)
    return _Reduction(system).terms(u0, u1, p, p_bus, load_eff, wb, all_buses)


def _angles(base: float, u0: np.ndarray, p: np.ndarray, uy0: np.ndarray, zgg0: np.ndarray,
            xtp: np.ndarray) -> np.ndarray:
    """DC power-flow internal angles before the trip from ``K0 delta = P / base - L0 P_bus``
    pinned by ``u^T delta = 0``; ``xtp`` = x^T P_bus (pu)."""
    g = u0.shape[1]
    k0 = uy0[:, :, None] * np.eye(g)[None] - uy0[:, :, None] * zgg0 * uy0[:, None, :]
    k0 = np.where(np.eye(g, dtype=bool)[None], k0 * u0[:, :, None] + (1.0 - u0[:, :, None]), k0)
    l0p = -uy0 * xtp
    rhs = (p / base - l0p) * u0
    scale = np.abs(k0).max(axis=(1, 2), keepdims=True)
    delta0 = np.linalg.solve(k0 + scale * u0[:, :, None] * u0[:, None, :], rhs[..., None])[..., 0]
    return delta0 * u0


def _unique_states(u0: np.ndarray, p: np.ndarray, p_bus_pu: np.ndarray):
    """Samples sharing a pre-trip state (every-online-unit expansion) are solved once."""
    key = np.concatenate([u0, p, p_bus_pu], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


# -- direct ------------------------------------------------------------------------------------


def _direct_x(system: System, online: np.ndarray):
    """For online masks [n, G]: X = Z E^T [n, B, G] and the machine admittances (system pu)."""
    bbus, gb = bus_matrix(system)
    nb = bbus.shape[0]
    uy = online * machine_admittance(system)[None, :]  # [n, G]
    n = online.shape[0]
    bbb = np.broadcast_to(bbus, (n, nb, nb)).copy()
    # Several machines may share a bus: accumulate their admittances on the diagonal.
    diag = np.zeros((n, nb))
    np.add.at(diag.T, gb, uy.T)
    bbb[:, np.arange(nb), np.arange(nb)] += diag
    # Buses unreachable from any online machine cannot occur (the network is connected and at
    # least one machine is online), so B_bb is non-singular.
    e_t = np.zeros((nb, len(gb)))
    e_t[gb, np.arange(len(gb))] = 1.0
    x = np.linalg.solve(bbb, np.broadcast_to(e_t, (n, nb, len(gb))))  # Z E^T
    return x, uy, gb


def _direct(system, u0, u1, p, p_bus, load_eff, wb, all_buses) -> Terms:
    base = system.network.base_mva
    g = u0.shape[1]
    p_bus_pu = p_bus / base
    first, inverse = _unique_states(u0, p, p_bus_pu)
    x0, uy0, gb = _direct_x(system, u0[first])
    delta0 = _angles(base, u0[first], p[first], uy0, x0[:, gb, :],
                     np.einsum("nbg,nb->ng", x0, p_bus_pu[first]))[inverse]
    x1, uy1, gb = _direct_x(system, u1)
    zgg1 = x1[:, gb, :]
    k1 = (uy1[:, :, None] * np.eye(g)[None] - uy1[:, :, None] * zgg1 * uy1[:, None, :]) * base
    gamma = x1 * uy1[:, None, :]  # [n, B, G]
    lmat = -uy1[:, :, None] * np.transpose(x1, (0, 2, 1))  # [n, G, B]
    c = np.einsum("ngb,nb->ng", lmat, p_bus)
    load_bus = load_eff[:, None] * system.network.load_share[None, :]
    dn = -np.einsum("ngb,nb,nbk->ngk", lmat, system.load_damping_pu * load_bus, gamma)
    return Terms(delta0=delta0, k1=k1, c=c, dn=dn,
                 gamma_watch=gamma if all_buses else gamma[:, gb, :],
                 lw=lmat[:, :, wb] if len(wb) else None,
                 gamma_w=gamma[:, wb, :] if len(wb) else None, gb=gb)


# -- reduced -----------------------------------------------------------------------------------


class _Reduction:
    """The buses without a machine (n-set) eliminated from the bus matrix once.

    With ``A`` the bus matrix split into machine buses (g) and the others (n), the n-rows of
    ``(A + diag(y_g)) x = E^T`` give ``x_n = M x_g`` with ``M = -A_nn^-1 A_ng`` (fixed), and
    the g-rows ``(S0 + diag(y_g)) x_g = E_g^T`` with ``S0 = A_gg + A_gn M``.  ``A_nn`` is
    non-singular: each part of the n-set touches a machine bus in a connected network.
    """

    def __init__(self, system: System):
        self.system = system
        bbus, gb = bus_matrix(system)
        nb = bbus.shape[0]
        self.gb = gb
        self.gset = np.unique(gb)
        self.nset = np.setdiff1d(np.arange(nb), self.gset)
        self.unit_pos = np.searchsorted(self.gset, gb)  # each unit's row in x_g
        a_ng = bbus[np.ix_(self.nset, self.gset)]
        if len(self.nset):
            self.m = -np.linalg.solve(bbus[np.ix_(self.nset, self.nset)], a_ng)
        else:
            self.m = np.zeros((0, len(self.gset)))
        self.s0 = bbus[np.ix_(self.gset, self.gset)] + bbus[np.ix_(self.gset, self.nset)] @ self.m
        share = system.network.load_share
        # x^T diag(share) x = x_g^T W x_g (the load-damping coupling's bus sum).
        self.w = np.diag(share[self.gset]) + self.m.T @ (share[self.nset][:, None] * self.m)
        self.y = machine_admittance(system)

    def solve(self, online: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x at the machine buses [n, Gb, G] and the machine admittances [n, G]."""
        uy = online * self.y[None, :]
        n, g = uy.shape
        s = np.broadcast_to(self.s0, (n,) + self.s0.shape).copy()
        diag = np.zeros((n, len(self.gset)))
        np.add.at(diag.T, self.unit_pos, uy.T)
        k = np.arange(len(self.gset))
        s[:, k, k] += diag
        e = np.zeros((len(self.gset), g))
        e[self.unit_pos, np.arange(g)] = 1.0
        return np.linalg.solve(s, np.broadcast_to(e, (n,) + e.shape)), uy

    def inject(self, xg: np.ndarray, p_bus: np.ndarray) -> np.ndarray:
        """x^T P_bus [n, G]: the n-set injections moved onto the machine buses by M^T."""
        p_red = p_bus[:, self.gset] + p_bus[:, self.nset] @ self.m
        return np.einsum("nkg,nk->ng", xg, p_red)

    def rows(self, xg: np.ndarray, buses: np.ndarray) -> np.ndarray:
        """x at the bus indices ``buses`` [n, len(buses), G]."""
        full = np.zeros((len(self.gset) + len(self.nset), len(self.gset)))
        full[self.gset, np.arange(len(self.gset))] = 1.0
        full[self.nset] = self.m
        return np.matmul(full[buses], xg)

    def terms(self, u0, u1, p, p_bus, load_eff, wb, all_buses) -> Terms:
        system = self.system
        base = system.network.base_mva
        g = u0.shape[1]
        p_bus_pu = p_bus / base
        first, inverse = _unique_states(u0, p, p_bus_pu)
        xg0, uy0 = self.solve(u0[first])
        delta0 = _angles(base, u0[first], p[first], uy0, xg0[:, self.unit_pos, :],
                         self.inject(xg0, p_bus_pu[first]))[inverse]
        xg1, uy1 = self.solve(u1)
        zgg1 = xg1[:, self.unit_pos, :]
        k1 = (uy1[:, :, None] * np.eye(g)[None] - uy1[:, :, None] * zgg1 * uy1[:, None, :]) * base
        c = -uy1 * self.inject(xg1, p_bus)
        quad = np.matmul(np.transpose(xg1, (0, 2, 1)), np.matmul(self.w, xg1))
        dn = (system.load_damping_pu * load_eff)[:, None, None] * (
            uy1[:, :, None] * quad * uy1[:, None, :])
        watch = self.rows(xg1, np.arange(len(system.network.bus))) if all_buses else zgg1
        lw = gamma_w = None
        if len(wb):
            xw = self.rows(xg1, wb)  # [n, W, G]
            lw = -uy1[:, :, None] * np.transpose(xw, (0, 2, 1))
            gamma_w = xw * uy1[:, None, :]
        return Terms(delta0=delta0, k1=k1, c=c, dn=dn, gamma_watch=watch * uy1[:, None, :],
                     lw=lw, gamma_w=gamma_w, gb=self.gb)

"""The enumerated, exact bounds of the tight formulation (fscuc.milp.bounds): the largest
secure output per commitment, layer bounds over commitment segments, and — end to end —
that no secure operating point is cut off by the caps, envelope cuts and big-M they set."""
from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from fscuc.milp import embed as em
from fscuc.milp import kinks
from fscuc.milp.build import build
from fscuc.milp.copy_bounds import gated_copy_bounds
from fscuc.milp.settings import check_uc_settings
from fscuc.system.features import features
from fscuc.types import Layer
from fscuc_mip.plugin import HighsBackend

from test_milp_exact import random_net, small_day, small_system


def _net(seed: int, hidden: list[int]) -> list[Layer]:
    rng = np.random.default_rng(seed)
    dims = [3] + hidden + [1]
    return [Layer(rng.normal(size=(dims[i + 1], dims[i])), rng.normal(size=dims[i + 1]))
            for i in range(len(dims) - 1)]


def _dense(layers, z0, ws, lo, hi, n=20001):
    """Brute force: every layer's pre-activation on a dense grid of each row's segment."""
    s = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, n)[None, :]
    return s, [kinks.pts_forward(layers, z0, ws, s, l) for l in range(len(layers))]


@pytest.mark.parametrize("hidden", [[5], [4, 6], [3, 4, 3]])
def test_max_secure_output_matches_brute_force(hidden):
    rng = np.random.default_rng(len(hidden))
    layers = _net(sum(hidden), hidden)
    rows = 40
    z0 = rng.normal(size=(rows, hidden[0])) * 2
    ws = layers[0].weight[:, 0]
    lo = rng.uniform(-2, 0, rows)
    hi = lo + rng.uniform(0, 3, rows)
    hi[0] = lo[0]  # a one-point segment
    lo[1], hi[1] = np.inf, 1.0  # an empty row (as an unreachable commitment gives)
    got = kinks.max_secure_1d(layers, z0, ws, lo, hi, 0.0)
    lo_d, hi_d = np.where(np.isfinite(lo), lo, 0.0), np.where(np.isfinite(lo), hi, 0.0)
    s, z = _dense(layers, z0, ws, lo_d, hi_d)
    y = z[-1][..., 0]
    step = (hi_d - lo_d).max() / 20000
    assert got[1] == -np.inf
    for r in range(2, rows):
        ok = y[r] >= 0.0
        truth = s[r][ok].max() if ok.any() else -np.inf
        if np.isinf(truth):
            # no grid point is secure: at most a sliver between grid points may be
            assert got[r] == -np.inf or got[r] - lo[r] >= 0.0
            continue
        assert got[r] >= truth - 1e-12  # valid: never below a secure output
        assert got[r] <= truth + step + 1e-5  # and exact up to the grid


@pytest.mark.parametrize("hidden", [[6], [5, 4], [3, 4, 3]])
def test_enumerated_bounds_contain_and_attain(hidden):
    rng = np.random.default_rng(7)
    layers = _net(3 + len(hidden), hidden)
    rows = 30
    z0 = rng.normal(size=(rows, hidden[0]))
    ws = layers[0].weight[:, 0]
    lo = rng.uniform(-1, 0, rows)
    hi = lo + rng.uniform(0, 2, rows)
    hi[:3] = lo[:3] - 1.0  # empty rows are ignored
    got = kinks.enum_bounds(layers, z0, ws, lo, hi)
    keep = lo <= hi
    _, z = _dense(layers, z0[keep], ws, lo[keep], hi[keep])
    for (b_lo, b_hi), zl in zip(got, z):
        assert np.all(zl.min(axis=(0, 1)) >= b_lo) and np.all(zl.max(axis=(0, 1)) <= b_hi)
        assert np.allclose(zl.min(axis=(0, 1)), b_lo, atol=1e-3)  # exact, not just valid
        assert np.allclose(zl.max(axis=(0, 1)), b_hi, atol=1e-3)
    assert kinks.enum_bounds(layers, z0[:3], ws, lo[:3], hi[:3]) is None


@pytest.mark.parametrize("bounds", ["enumerate", "lp"])
@pytest.mark.parametrize("criterion", ["every-online-unit", "largest-unit"])
@pytest.mark.parametrize("seed", range(2))
def test_no_secure_point_is_cut_off(criterion, seed, bounds):
    """Fix one hour of the full tight model (caps, envelope cuts, folded neurons, big-M
    from the enumerated bounds) to a random operating point that the float64 forward pass
    calls secure: the model must stay feasible.  Points it calls insecure must not."""
    system, day = small_system(), small_day(4)
    un, G = system.units, system.units.count
    net = random_net(2 * G, [6], 30 + seed, G)
    cfg = check_uc_settings({"criterion": criterion, "min_up_down": False, "ramps": False,
                             "initial_state": False, "time_limit_s": 10, "threads": 1,
                             "bounds": bounds})
    be = HighsBackend()
    rng = np.random.default_rng(seed)
    points = []  # random balanced points of random hours, with their predicted nadir
    while len(points) < 60:
        h = int(rng.integers(day.hours))
        u = (rng.random(G) < 0.7).astype(int)
        p = np.where(u > 0, rng.uniform(un.pmin_mw, un.pmax_mw), 0.0)
        wind = day.load_mw[h] - p.sum()  # the wind farm (curtailable) closes the balance
        if not u.any() or not 0.0 <= wind <= day.wind_mw[h, 0]:
            continue
        if criterion == "largest-unit":
            y = float(net.forward(features(u[None], p[None])[0]))
        else:
            y = min(float(net.forward(features(u[None], p[None], np.array([g]))[0]))
                    for g in range(G) if u[g])
        points.append((h, u, p, y))
    # A limit at the median prediction: half the points are secure, half are not.
    net = dataclasses.replace(net, bound=float(np.median([y for *_, y in points])))
    checked = {True: 0, False: 0}
    for h, u, p, y in points:
        secure = y >= net.bound + em.FEAS_EPS_HZ
        if checked[secure] >= 8 or abs(y - net.bound) < 1e-4:
            continue
        uc, emb, _ = build(system, day, net, cfg, be)
        for g in range(G):
            uc.u[h][g].lb = uc.u[h][g].ub = float(u[g])
            uc.p[h][g].lb = uc.p[h][g].ub = float(p[g])
        res = be.optimize(uc.model, time_limit_s=10, mip_gap=1e-3, threads=1)
        feasible = res["objective"] is not None
        assert feasible == secure, (h, u, p, y, res["status"])
        checked[secure] += 1
    assert checked[True] >= 5 and checked[False] >= 5, checked


def test_gated_copy_bounds_hold_on_the_enumerated_region():
    """Every integer commitment and output of the hour that the model admits with a copy
    active lies inside that copy's ``on`` bounds; the inactive points inside ``off``."""
    system, day = small_system(), small_day(4)
    un, G = system.units, system.units.count
    net = random_net(2 * G, [5, 3], 11, G)
    cfg = check_uc_settings({"min_up_down": False, "ramps": False, "initial_state": False})
    uc, _, _ = build(system, day, None, cfg, HighsBackend())
    poly = em.hour_polytopes(uc)[2]
    need = net.bound + em.FEAS_EPS_HZ
    for g in range(G):
        cb = gated_copy_bounds(net.layers, poly, g, need, largest=False,
                                  tie_mw=em.TIE_BELOW)
        if cb.on is None:
            continue
        for bits in itertools.product([0, 1], repeat=G):
            u = np.array(bits, float)
            x = np.zeros(2 * G)
            x[:G] = u
            x[g] = 1.0
            if not u[g]:  # inactive: slot at Pmin_g
                rest_ok = (u @ un.pmin_mw <= poly.load_mw - poly.wind_lo_mw
                           and u @ un.pmax_mw + poly.wind_hi_mw + poly.shed_max_mw
                           >= poly.load_mw)
                if rest_ok:
                    x[G + g] = un.pmin_mw[g]
                    _inside(net.layers, x, cb.off)
                continue
            for p_g in np.linspace(un.pmin_mw[g], min(un.pmax_mw[g], cb.cap), 25):
                others = [k for k in range(G) if k != g]
                lo = p_g + u[others] @ un.pmin_mw[others]
                hi = p_g + u[others] @ un.pmax_mw[others]
                if lo > poly.load_mw - poly.wind_lo_mw or \
                        hi + poly.wind_hi_mw + poly.shed_max_mw < poly.load_mw:
                    continue
                if cb.envelope is not None and p_g > cb.envelope[0] + cb.envelope[1] @ u:
                    continue  # cut off by the envelope row
                x[G + g] = p_g
                _inside(net.layers, x, cb.on)


def _inside(layers, x, bounds):
    h = x
    for layer, (lo, hi) in zip(layers, bounds):
        z = layer.weight @ h + layer.bias
        assert np.all(z >= lo - 1e-9) and np.all(z <= hi + 1e-9)
        h = np.maximum(z, 0.0)

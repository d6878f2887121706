"""Certified static rows for check-lazy beyond 12 units (fscuc.milp.headroom_caps): the
certification MILP over (commitment, every unit's headroom, load) bounds every secure point
of the region and attains its answer at a point the forward pass calls secure."""
from __future__ import annotations

import numpy as np
import pytest

from fscuc.milp.certify import Region, solve_inputs
from fscuc.milp.headroom_caps import headroom_inputs, max_secure_headroom
from fscuc.system.features import feature_layout, features
from fscuc.types import Layer


def _layers(rng, G: int, hidden: int) -> list[Layer]:
    w = rng.normal(size=(hidden, 3 * G + 1))
    w[:, G:3 * G] *= 0.01  # MW inputs: the trip slot and the headroom
    w[:, 3 * G] *= 0.002  # the load
    return [Layer(w, rng.normal(size=hidden)), Layer(rng.normal(size=(1, hidden)),
                                                     rng.normal(size=1))]


def _forward(layers, x: np.ndarray) -> np.ndarray:
    h = np.maximum(x @ layers[0].weight.T + layers[0].bias, 0.0)
    return (h @ layers[1].weight.T + layers[1].bias)[:, 0]


def _samples(rng, n, G, g, pmin, pmax, region, loads):
    u = (rng.random((n, G)) < rng.random((n, 1))).astype(float)
    u[:, g] = 1.0
    p = u * (pmin + rng.random((n, G)) * (pmax - pmin))
    load = rng.uniform(*loads, size=n)
    keep = (p.sum(axis=1) >= region.cover_mw) & (p.sum(axis=1) <= region.floor_mw)
    return u[keep], p[keep], load[keep]


def test_headroom_certified_maximum_bounds_every_secure_point_and_is_attained():
    rng = np.random.default_rng(5)
    G = 5
    pmin, pmax = rng.uniform(5, 40, G), rng.uniform(100, 300, G)
    lay = feature_layout("headroom", pmax)
    seen = {"finite": 0, "none": 0, "binding_samples": 0}
    for trial in range(10):
        layers = _layers(rng, G, 8)
        g = trial % G
        total = float(pmax.sum())
        cover = float(rng.uniform(0.2, 0.5) * total)
        region = Region(tuple(pmin), tuple(pmax), cover, cover + float(rng.uniform(50, 300)))
        loads = (1000.0, 1100.0)
        beta, sign = rng.normal(size=G) * 20, (1.0, -1.0)[trial % 2]
        inp = headroom_inputs(layers, lay, g, pmin, pmax, region, *loads, beta, sign)
        point: list = []
        got, proven = solve_inputs(layers, inp, 0.0, 60.0, point=point)
        assert proven
        u, p, load = _samples(rng, 20000, G, g, pmin, pmax, region, loads)
        x = features(u, p, np.full(len(u), g), feature_set="headroom", load_mw=load,
                     pmax_mw=pmax)
        ok = _forward(layers, x) >= 0.0
        vals = sign * p[ok, g] - u[ok] @ beta
        if not np.isfinite(got):
            assert got == -np.inf and not ok.any()
            seen["none"] += 1
            continue
        assert (vals <= got + 1e-6).all()  # valid at every sampled secure point
        seen["binding_samples"] += bool(ok.any() and vals.max() > got - 0.05 * abs(got) - 1)
        # attained: the MILP's own point is a secure dispatch inside the region
        (xs,) = point
        ub = np.rint(xs[:G])
        pb = pmax * ub - xs[G:2 * G]
        assert ub[g] == 1
        assert np.all(pb >= pmin * ub - 1e-6) and np.all(pb <= pmax * ub + 1e-6)
        assert cover - 1e-6 <= pb.sum() <= region.floor_mw + 1e-6
        assert loads[0] - 1e-9 <= xs[-1] <= loads[1] + 1e-9
        xf = features(ub[None], pb[None], np.array([g]), feature_set="headroom",
                      load_mw=np.array([xs[-1]]), pmax_mw=pmax)
        assert _forward(layers, xf)[0] >= -1e-5
        assert sign * pb[g] - ub @ beta == pytest.approx(got, abs=1e-5 * (1 + abs(got)))
        # the cached entry point gives the same answer
        assert max_secure_headroom(layers, lay, g, pmin, pmax, 0.0, region, *loads, beta,
                                   sign) == pytest.approx(got, abs=1e-9 * (1 + abs(got)))
        seen["finite"] += 1
    assert seen["finite"] >= 6
    assert seen["binding_samples"] >= 3  # the samples come near the answer, not far below


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_check_lazy_with_the_certified_rows_reaches_the_embedded_optimum(criterion,
                                                                        monkeypatch):
    """The rows forced onto a small system (they apply beyond 12 units): rows go in, the
    master stays a relaxation, and check-lazy still proves the tight model's optimum."""
    from fscuc.milp import headroom_caps
    from fscuc.milp.solve import solve_uc
    from fscuc_mip.plugin import CbcBackend
    from test_headroom import headroom_net
    from test_milp_exact import small_day, small_system

    system, day = small_system(), small_day(6)
    G = system.units.count
    net = headroom_net(G, [6], 3)
    free = solve_uc(system, day, None, {"time_limit_s": 30, "criterion": criterion},
                    CbcBackend())
    x = features(free.commitment, free.dispatch_mw, feature_set="headroom",
                 load_mw=day.load_mw, pmax_mw=system.units.pmax_mw)
    net.bound = float(np.quantile(net.forward(x), 0.6))
    cfg = {"time_limit_s": 60, "criterion": criterion, "mip_gap": 0.0}
    tight = solve_uc(system, day, net, {**cfg, "formulation": "tight"}, CbcBackend())
    monkeypatch.setattr(headroom_caps, "MAX_UNITS", 0)
    lazy = solve_uc(system, day, net, {**cfg, "formulation": "check", "commit_costs": False},
                    CbcBackend())
    assert tight.status == lazy.status == "optimal", (tight.message, lazy.message)
    assert lazy.info["formulation"] == "check-lazy"
    assert lazy.info["caps"] + lazy.info["envelopes"] > 0
    assert lazy.objective == pytest.approx(tight.objective, rel=1e-6)
    assert lazy.exactness_err == 0.0

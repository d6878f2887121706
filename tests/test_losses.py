"""Loss components (fscuc_losses): eqs. (9)-(12), pinball, parameter checks."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from fscuc.errors import ParamError
from fscuc.plugins import load_registry
from fscuc.protocols import Loss
from fscuc_losses.plugin import LOSSES

BY_NAME = {loss.name: loss for loss in LOSSES}


def _make(name, **params):
    return BY_NAME[name].make(params)


def _pair(n=257, seed=0):
    g = torch.Generator().manual_seed(seed)
    y = 49.0 + torch.rand(n, generator=g, dtype=torch.float64)
    y_hat = y + 0.2 * torch.randn(n, generator=g, dtype=torch.float64)
    return y, y_hat


def test_registered_through_entry_points():
    reg = load_registry()
    for name in ("mae", "mse", "linlin", "quadquad", "pinball"):
        assert isinstance(reg.get("loss", name), Loss)


@pytest.mark.parametrize("c", [1.0, 2.5, 7.0])
def test_equal_costs_reduce_to_symmetric_losses_exactly(c):
    y, y_hat = _pair()
    mae, mse = _make("mae")(y, y_hat), _make("mse")(y, y_hat)
    assert torch.equal(_make("linlin", c_plus=c, c_minus=c)(y, y_hat),
                       (c * (y_hat - y).abs()).mean())
    assert torch.equal(_make("quadquad", c_plus=c, c_minus=c)(y, y_hat),
                       (c * (y_hat - y).square()).mean())
    if c == 1.0:
        assert torch.equal(_make("linlin")(y, y_hat), mae)  # defaults are C+ = C- = 1
        assert torch.equal(_make("quadquad")(y, y_hat), mse)
    assert mae == pytest.approx(float(np.mean(np.abs((y_hat - y).numpy()))), rel=1e-14)
    assert mse == pytest.approx(float(np.mean(((y_hat - y) ** 2).numpy())), rel=1e-14)


def test_pinball_is_linlin_with_one_minus_tau_and_tau():
    y, y_hat = _pair()
    for tau in (0.05, 0.3, 0.5, 0.9):
        assert torch.equal(_make("pinball", tau=tau)(y, y_hat),
                           _make("linlin", c_plus=1 - tau, c_minus=tau)(y, y_hat))


@pytest.mark.parametrize("name,params,slope_over,slope_under", [
    ("mae", {}, 1.0, -1.0),
    ("mse", {}, 2 * 0.3, -2 * 0.3),
    ("linlin", {"c_plus": 5.0, "c_minus": 1.0}, 5.0, -1.0),
    ("quadquad", {"c_plus": 5.0, "c_minus": 1.0}, 5 * 2 * 0.3, -2 * 0.3),
    ("pinball", {"tau": 0.1}, 0.9, -0.1),
])
def test_gradient_sign_and_size_on_each_side(name, params, slope_over, slope_under):
    fn = _make(name, **params)
    y = torch.full((4,), 49.5, dtype=torch.float64)
    for offset, slope in ((0.3, slope_over), (-0.3, slope_under)):
        y_hat = (y + offset).requires_grad_(True)
        fn(y, y_hat).backward()
        # batch mean: each sample's gradient is the slope / n; over-prediction pushes ŷ down
        np.testing.assert_allclose(y_hat.grad.numpy(), slope / 4, rtol=1e-12)
        assert np.all(np.sign(y_hat.grad.numpy()) == np.sign(offset))


def test_asymmetry_penalises_over_prediction_more():
    y = torch.zeros(1, dtype=torch.float64)
    lin = _make("linlin", c_plus=5, c_minus=1)
    quad = _make("quadquad", c_plus=5, c_minus=1)
    assert lin(y, y + 0.1) == pytest.approx(5 * lin(y, y - 0.1))
    assert quad(y, y + 0.1) == pytest.approx(5 * quad(y, y - 0.1))


@pytest.mark.parametrize("tau", [0.1, 0.5, 0.8])
def test_pinball_fits_the_tau_quantile(tau):
    rng = np.random.default_rng(3)
    sample = rng.exponential(0.2, 4000)
    y = torch.from_numpy(sample)
    c = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    fn = _make("pinball", tau=tau)
    opt = torch.optim.Adam([c], lr=0.02)
    sched = torch.optim.lr_scheduler.StepLR(opt, 300, gamma=0.1)
    for _ in range(900):
        opt.zero_grad()
        fn(y, c.expand_as(y)).backward()
        opt.step()
        sched.step()
    fitted = c.detach().item()
    exact = -0.2 * np.log(1 - tau)  # quantile of Exp(mean 0.2)
    assert fitted == pytest.approx(np.quantile(sample, tau), abs=3e-3)
    assert fitted == pytest.approx(exact, abs=0.03)


@pytest.mark.parametrize("name,params,key", [
    ("linlin", {"c_plus": 0}, "c_plus"),
    ("linlin", {"c_minus": -1.0}, "c_minus"),
    ("quadquad", {"c_plus": "5"}, "c_plus"),
    ("quadquad", {"cplus": 5}, "cplus"),
    ("pinball", {"tau": 0.0}, "tau"),
    ("pinball", {"tau": 1.0}, "tau"),
    ("pinball", {"tau": 1.5}, "tau"),
    ("pinball", {"quantile": 0.1}, "quantile"),
    ("mae", {"c_plus": 2}, "c_plus"),
    ("mse", {"scale": 2}, "scale"),
])
def test_bad_params_rejected_with_one_line(name, params, key):
    with pytest.raises(ParamError) as info:
        BY_NAME[name].check_params(params)
    assert info.value.key == key
    assert "\n" not in str(info.value)
    with pytest.raises(ParamError):
        BY_NAME[name].make(params)


def test_range_and_suggestion_in_messages():
    with pytest.raises(ParamError, match=r"allowed \(0.0, 1.0\)"):
        BY_NAME["pinball"].check_params({"tau": 2})
    with pytest.raises(ParamError, match="did you mean 'c_plus'"):
        BY_NAME["linlin"].check_params({"cplus": 5})


def test_made_losses_pickle():
    y, y_hat = _pair()
    for loss in LOSSES:
        fn = loss.make({})
        assert torch.equal(pickle.loads(pickle.dumps(fn))(y, y_hat), fn(y, y_hat))

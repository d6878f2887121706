"""The huber loss equals torch's huber_loss and is picklable, as the runner needs."""
from __future__ import annotations

import pickle

import pytest
import torch

import fscuc.api as fa
from fscuc_example.huber import HuberLoss

LOSS = HuberLoss()


@pytest.mark.parametrize("delta", [0.01, 0.05, 0.5])
def test_matches_torch_huber_loss(delta):
    gen = torch.Generator().manual_seed(0)
    y = 49.0 + 0.5 * torch.randn(257, generator=gen, dtype=torch.float64)
    y_hat = y + 0.2 * torch.randn(257, generator=gen, dtype=torch.float64)
    fn = LOSS.make(LOSS.check_params({"delta_hz": delta}))
    expected = torch.nn.functional.huber_loss(y_hat, y, delta=delta)
    assert torch.allclose(fn(y, y_hat), expected, rtol=1e-12, atol=0)


def test_gradient_matches_torch():
    y = torch.tensor([49.0, 49.1, 48.7, 49.5], dtype=torch.float64)
    a = torch.tensor([49.02, 49.5, 48.0, 49.5], dtype=torch.float64, requires_grad=True)
    b = a.detach().clone().requires_grad_(True)
    LOSS.make({"delta_hz": 0.1})(y, a).backward()
    torch.nn.functional.huber_loss(b, y, delta=0.1).backward()
    assert torch.allclose(a.grad, b.grad, rtol=1e-12, atol=0)


def test_default_params_and_pickle():
    assert LOSS.check_params({}) == {"delta_hz": 0.05}
    fn = pickle.loads(pickle.dumps(LOSS.make({})))
    y = torch.zeros(3, dtype=torch.float64)
    assert float(fn(y, y + 1.0)) == pytest.approx(0.05 * (1.0 - 0.025))


@pytest.mark.parametrize("params, key", [({"delta_hz": 0}, "delta_hz"),
                                         ({"delta_hz": "big"}, "delta_hz"),
                                         ({"delta": 0.1}, "delta")])
def test_bad_params_are_param_errors(params, key):
    with pytest.raises(fa.ParamError) as exc:
        LOSS.check_params(params)
    assert exc.value.key == key

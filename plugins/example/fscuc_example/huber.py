"""The ``huber`` loss: squared error near the label, absolute error beyond ``delta_hz``.

``L(e) = e²/2 if |e| <= delta else delta (|e| - delta/2)``, ``e = ŷ - y`` in Hz, averaged over
the batch -- the same value as ``torch.nn.functional.huber_loss(y_hat, y, delta=delta)``.  It
is quadratic for the many small errors and linear for the few large ones (trips whose nadir
the features explain poorly), so those do not dominate training the way they do under ``mse``.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import partial
from typing import Any

import fscuc.api as fa


def huber(y, y_hat, *, delta_hz: float):
    """Batch-mean Huber loss of torch tensors ``y`` and ``y_hat`` (module level: picklable)."""
    import torch

    e = y_hat - y
    a = e.abs()
    return torch.where(a <= delta_hz, 0.5 * e.square(), delta_hz * (a - 0.5 * delta_hz)).mean()


class HuberLoss:
    name = "huber"
    version = "1.0.0"

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """``delta_hz`` (0.05): the error, in Hz, where the loss turns from quadratic to linear."""
        p = dict(params or {})
        fa.check_keys(p, ["delta_hz"])
        return {"delta_hz": fa.number(p, "delta_hz", 0.05, lo=0.0, lo_open=True, hi=10.0)}

    def make(self, params: Mapping[str, Any]) -> Callable[[Any, Any], Any]:
        return partial(huber, **self.check_params(params))


@fa.hookimpl
def fscuc_register_losses(register) -> None:
    register(HuberLoss())

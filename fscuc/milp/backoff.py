"""The bound of each hour: the predictor's ``bound`` plus the hour's ``[uc] backoff_hz``.

Iterative back-off (after Roald & Andersson, IEEE TPWRS 2018): a closed loop raises a
violating hour's requirement by its simulated shortfall, so hour t asks
``prediction >= bound + backoff_hz[t]``.  Every comparison with the bound in the MILP paths
(rows, cut tables, envelopes, copies, starts and repairs, the forward-pass checks and the
stored counts) reads the hour's entry of :func:`hour_bounds`; without a back-off every entry
is ``net.bound`` itself, so such solves are unchanged to the bit.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fscuc.errors import ParamError
from fscuc.types import TrainedModel


def length_problem(backoff_hz: Sequence[float], hours: int) -> str | None:
    """Why a (non-empty) back-off does not fit a day of ``hours`` hours, or None."""
    if len(backoff_hz) and len(backoff_hz) != hours:
        return f"{len(backoff_hz)} values for a day of {hours} hours; give one per hour (or none)"
    return None


def hour_bounds(net: TrainedModel, cfg, system, day) -> np.ndarray:
    """[hours] float64: ``net.bound + cfg.backoff_hz[t]`` (``net.bound`` in every hour when
    ``backoff_hz`` is empty), each pinned hour's entry lowered to the network's prediction at
    its pinned point (:func:`fscuc.milp.pins.pinned_bounds`).  ``cfg``: the solve's
    :class:`~fscuc.milp.settings.UCSettings`.  A back-off of another length than the day, or
    on a score model (a back-off in Hz means nothing there), raises :class:`ParamError`."""
    from fscuc.milp.pins import pinned_bounds

    backoff_hz, hours = cfg.backoff_hz, day.hours
    bound = np.full(hours, net.bound, dtype=np.float64)
    if len(backoff_hz):
        wrong = length_problem(backoff_hz, hours)
        if wrong:
            raise ParamError("backoff_hz", wrong)
        if net.output != "nadir_hz" and any(v > 0 for v in backoff_hz):
            raise ParamError("backoff_hz", f"the predictor's output is {net.output!r}, not a "
                                           "nadir in Hz: a back-off in Hz applies only to "
                                           "'nadir_hz' models; leave backoff_hz empty")
        bound = bound + np.asarray(backoff_hz, dtype=np.float64)
    return pinned_bounds(net, system, day, cfg.pinned, bound)

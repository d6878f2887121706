"""Secure dispatch at a fixed commitment for free-shape networks, by DC linearisation.

The repair and the polish fix the commitment and ask for the cheapest dispatch whose trips
the network calls secure.  With a ``concave-dispatch`` network that is an LP; with the
default ``free`` shape every unstable neuron of every copy is a binary, and on the Fig. 5 day
([32] headroom networks, CBC) the base repair's one day MILP ran 72 s and returned a
schedule that shed 9.23 M worth of load, so the solve kept the all-online start (+21.9 %).

A one-hidden-layer network at a fixed commitment is, in the dispatch,
``y = b2 + sum_{w_n > 0} w_n relu(z_n) + sum_{w_n < 0} w_n relu(z_n)`` with every ``z_n``
affine: a convex plus a concave part.  Since ``relu(z) >= a z`` for ``a`` in {0, 1}, for any
pattern ``a`` the *linearisation*
``b2 + sum_{w_n > 0} w_n a_n z_n + sum_{w_n < 0} w_n relu(z_n)`` is at most ``y`` at every
dispatch, and it is concave: with the hypograph rows of the negative-weight neurons (no
binary, :func:`fscuc.milp.embed.hypograph_neurons`), ``linearisation >= bound`` is a set of
LP rows, and every dispatch that keeps them is secure by the forward pass.  With
``a_n = [z_n > 0]`` at a dispatch the linearisation equals ``y`` there, so each round,
linearised at the last round's dispatch, costs (fuel plus priced shortfall) no more than the
last: the convex-concave procedure.  Only a local optimum, but every schedule it returns is
checked by the forward pass like any other.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from fscuc.milp import bounds as bd
from fscuc.milp.trips import trip_features, trip_outputs
from fscuc.types import Layer, TrainedModel

#: The ``info["shape"]`` of a linearisation: its negative-weight neurons get hypograph rows.
SHAPE = "dc-linearised"
#: Rounds of re-linearisation per polish; the quick and Fig. 5 days' repairs settle in 2-4.
MAX_ROUNDS = 6
#: A round that improves the penalised cost by less than this (relative) ends the polish.
REL_TOL = 1e-6


def applies(net: TrainedModel) -> bool:
    """Whether the polish should linearise ``net``: one hidden layer, not already concave in
    the dispatch (a deeper network keeps the exact MILP)."""
    return len(net.layers) == 2 and net.info.get("shape") not in ("concave-dispatch", SHAPE)


def linearised(net: TrainedModel, active: np.ndarray, x_lo: np.ndarray,
               x_hi: np.ndarray) -> TrainedModel:
    """The network with each positive-weight neuron replaced by ``a_n z_n`` (``active``
    [N] bool): an active one kept linear (its bias shifted so it is on over the feature box
    ``[x_lo, x_hi]`` and the shift taken off the output bias, so the embedding folds it), an
    inactive one dropped.  Negative-weight neurons stay, for hypograph rows."""
    w1 = np.array(net.layers[0].weight, dtype=np.float64)
    b1 = np.array(net.layers[0].bias, dtype=np.float64)
    w2 = np.asarray(net.layers[1].weight, dtype=np.float64)
    b2 = np.array(net.layers[1].bias, dtype=np.float64)
    lo = bd.interval_forward(net.layers[:1], x_lo, x_hi)[0][0]
    pos = w2[0] > 0
    on, off = pos & active, pos & ~active
    shift = np.where(on, np.maximum(0.0, -lo) + 1.0, 0.0)
    b1 = b1 + shift
    b2[0] -= float(w2[0] @ shift)
    w1[off] = 0.0
    b1[off] = -1.0  # stably off: contributes 0 <= w relu(z)
    return dataclasses.replace(net, layers=[Layer(w1, b1), Layer(w2.copy(), b2)],
                               info={**net.info, "shape": SHAPE})


def feature_box(system, day, feature_set: str) -> tuple[np.ndarray, np.ndarray]:
    """A box holding every feature vector of the day: all features are >= 0; the commitment
    <= 1, slots and headroom <= Pmax, the load and the injected wind <= the day's largest."""
    pmax = np.asarray(system.units.pmax_mw, float)
    hi = [np.ones(len(pmax)), pmax]
    if feature_set == "headroom":
        hi += [pmax, [float(np.max(day.load_mw))]]
    elif feature_set == "paper+context":
        wind = np.asarray(day.wind_mw, float).reshape(day.hours, -1).sum(axis=1)
        hi += [[float(np.max(day.load_mw))], [float(np.max(wind))]]
    hi = np.concatenate([np.asarray(h, float) for h in hi])
    return np.zeros_like(hi), hi


def pre_activations(net: TrainedModel, system, day, u: np.ndarray, p: np.ndarray,
                    wind: np.ndarray, pairs: list) -> np.ndarray:
    """First-layer pre-activations [len(pairs), N] of each (hour, tripped unit) at the point
    ``(u, p, wind)``; a unit online at an output below its Pmin reads Pmin (a unit the repair
    just started)."""
    if not pairs:
        return np.zeros((0, net.layers[0].weight.shape[0]))
    pmin = np.asarray(system.units.pmin_mw, float)
    on = np.asarray(u, float) > 0.5
    point = {"commitment": on.astype(float), "wind_used_mw": wind,
             "dispatch_mw": np.where(on, np.maximum(np.asarray(p, float), pmin), 0.0)}
    x = trip_features(net, system, day, point, pairs)
    return x @ np.asarray(net.layers[0].weight, float).T + np.asarray(net.layers[0].bias, float)


def shortfall(net: TrainedModel, system, day, sched: dict, bound_t: np.ndarray,
              pairs: list) -> np.ndarray:
    """Per hour, how far the worst of ``pairs``'s trips falls below its bound (forward pass)."""
    out = np.zeros(len(bound_t))
    y = trip_outputs(net, system, day, sched, pairs)
    for (t, _), v in zip(pairs, y):
        out[t] = max(out[t], float(bound_t[t]) - float(v))
    return out


def polish(solve_at, secured, net: TrainedModel, system, day, u: np.ndarray, point: dict,
           bound_t: np.ndarray, slack_price: float, deadline: float):
    """Re-linearise at the last dispatch and re-solve until the penalised cost stops falling.

    ``solve_at(nets, limit_s)``: the caller's dispatch model at commitment ``u`` with copy
    ``(t, g)`` built from ``nets[(t, g)]``; returns ``(schedule, fuel objective, shortfall
    [T])`` or None.  ``point``: the first linearisation point (``dispatch_mw``,
    ``wind_used_mw``).  ``secured(schedule)``: the (hour, unit) trips the model secures
    there.  Returns the best round's ``(schedule, fuel objective, true shortfall [T])``
    (by the forward pass) or None.
    """
    pairs = [(t, g) for t in range(u.shape[0]) for g in np.flatnonzero(u[t] > 0.5)]
    box = feature_box(system, day, net.feature_set)
    p, wind = point["dispatch_mw"], point["wind_used_mw"]
    best, seen = None, set()
    for _ in range(MAX_ROUNDS):
        left = deadline - time.perf_counter()
        if left < 0.3:
            break
        z = pre_activations(net, system, day, u, p, wind, pairs)
        key = (z > 0).tobytes()
        if key in seen:
            break
        seen.add(key)
        nets = {pq: linearised(net, z[i] > 0, *box) for i, pq in enumerate(pairs)}
        out = solve_at(nets, left)
        if out is None:
            break
        sched, fuel, _ = out
        short = shortfall(net, system, day, sched, bound_t, secured(sched))
        cost = fuel + slack_price * float(short.sum())
        if best is not None and cost > best[3] * (1 - REL_TOL) - 1e-9:
            break
        best = (sched, fuel, short, cost)
        p, wind = sched["dispatch_mw"], sched["wind_used_mw"]
    return None if best is None else best[:3]

"""Neurons shared by every copy of an hour (``tight`` with multi-input features).

A one-hidden-layer neuron that reads only the commitment and the hour's load (a
``concave-dispatch`` network's commitment neurons) equals, in every active copy of the hour,
the same neuron at the real commitment (copy g reads the constant 1 for u_g and is active
only when u_g = 1): it is built once per hour (:func:`add_shared`) and the gate's big-M then
comes from :func:`output_floor`.
"""
from __future__ import annotations

import mip
import numpy as np

from fscuc.milp.embed import Envelope, hypograph_neurons, lin_expr
from fscuc.milp.envelopes import fit_envelope
from fscuc.system.features import FeatureLayout
from fscuc.types import TrainedModel


def shared_neurons(net: TrainedModel, lay: FeatureLayout) -> list[int]:
    """Neurons of a one-hidden-layer network that read only the commitment and the hour's
    load (a ``concave-dispatch`` network's commitment neurons).

    A gated copy for unit g reads the constant 1 for u_g and the real commitment elsewhere,
    so whenever the copy is active (u_g = 1) such a neuron equals the same neuron evaluated
    at the real commitment: one neuron per hour, shared by all the hour's copies, is exact
    where it matters (the inactive copies are relaxed by their big-M), and it gives the hour
    one set of binaries instead of one per copy."""
    if len(net.layers) != 2:
        return []
    w = np.asarray(net.layers[0].weight)
    allowed = np.zeros(w.shape[1], dtype=bool)
    allowed[:lay.n_units] = True
    if lay.load_col is not None:
        allowed[lay.load_col] = True
    hypo = hypograph_neurons(net)
    return [n for n in range(w.shape[0]) if n not in hypo and not np.any(w[n, ~allowed])]

def commitment_interval(bias: float, wn: np.ndarray,
                        drop: int | None = None) -> tuple[float, float]:
    """Bounds of ``bias + wn . u`` over binary u (``drop``: that unit offline)."""
    if drop is not None:
        wn = np.where(np.arange(len(wn)) == drop, 0.0, wn)
    return bias + float(np.minimum(wn, 0).sum()), bias + float(np.maximum(wn, 0).sum())


def add_shared(m: mip.Model, net: TrainedModel, lay: FeatureLayout, u: list, load_mw: float,
                neurons: list[int], name: str) -> dict:
    """The hour's shared neurons (eqs. 8c-8e, interval bounds over the commitments its units
    can take): ``{neuron: (kind, term, binary, bias, weights)}`` (kind as in NetCopy)."""
    w, b = np.asarray(net.layers[0].weight), np.asarray(net.layers[0].bias)
    can_on = np.array([v.ub >= 0.5 for v in u])
    out = {}
    for n in neurons:
        bias = float(b[n]) + (float(w[n, lay.load_col]) * float(load_mw)
                              if lay.load_col is not None else 0.0)
        wn = w[n, :lay.n_units] * can_on
        lo, hi = commitment_interval(bias, wn)
        z_pre = lin_expr(wn, bias, u)
        if hi <= 0:
            out[n] = ("off", 0.0, None, bias, wn)
        elif lo >= 0:
            out[n] = ("on", z_pre, None, bias, wn)
        else:
            z = m.add_var(f"{name}_z{n}", lb=0.0, ub=hi)
            a = m.add_var(f"{name}_a{n}", var_type=mip.BINARY)
            m.add_constr(z >= z_pre)
            m.add_constr(z <= z_pre - lo * (1 - a))
            m.add_constr(z <= hi * a)
            out[n] = ("relu", z, a, bias, wn)
    return out


def output_floor(net: TrainedModel, off: list, shared: dict, off_unit: int | None) -> float:
    """A lower bound of a one-hidden-layer copy's output while its gate is off (the big-M of
    the gate): its own neurons' bounds over the inactive region ``off``, the shared neurons'
    over the commitments left (``off_unit``: the unit then offline, every-online-unit)."""
    w2, b2 = np.asarray(net.layers[-1].weight[0]), float(net.layers[-1].bias[0])
    lo_off, hi_off = off[0]
    total = b2
    for n, wgt in enumerate(w2):
        if n in shared:
            lo, hi = commitment_interval(shared[n][3], shared[n][4], off_unit)
        else:
            lo, hi = lo_off[n], hi_off[n]
        lo, hi = max(lo, 0.0), max(hi, 0.0)
        total += wgt * (lo if wgt >= 0 else hi)
    return float(total)


#: Violations of a shared-part cut below this are not worth a row (Hz).
SHARED_CUT_TOL_HZ = 1e-4


def shared_envelope(m: mip.Model, net: TrainedModel, shared: dict, u: list,
                    us: np.ndarray | None) -> Envelope | None:
    """Cuts ``S_t <= alpha + beta . u`` on the hour's shared part of the output,
    ``S_t = sum_n w2_n relu(bias_n + w_n . u)``, valid at every integer commitment ``us`` the
    hour allows (where the shared neurons are exact).  The relu relaxation lets a fractional
    commitment overstate S_t, i.e. buy predicted security with fractions of units; the cut
    fitted lowest at the LP point is S_t's concave envelope there.  Adds the overall closest
    fit and returns the family for root separation; None if nothing to cut."""
    w2 = np.asarray(net.layers[-1].weight[0])
    if us is None or not len(us) or not shared:
        return None
    terms, h = [], np.zeros(len(us))
    for n, (kind, term, _binary, bias, wn) in shared.items():
        if kind == "off" or w2[n] == 0.0:
            continue
        terms.append(float(w2[n]) * term)
        h += float(w2[n]) * np.maximum(bias + us @ wn, 0.0)
    if not terms:
        return None
    scale = max(1.0, float(np.abs(h).max()))
    env = Envelope(mip.xsum(terms), None, list(u), us, h, scale, tol=SHARED_CUT_TOL_HZ)
    fit = fit_envelope(us, h, scale)
    if fit is None:
        return None
    env.add(m, *fit)
    return env

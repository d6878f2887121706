"""The ``mlp`` predictor: a ReLU multilayer perceptron regressing the frequency nadir (Hz).

Trained with torch on CPU with whatever loss component the study names (eqs. 9-12, pinball,
or a third party's).  Features and target are scaled during training and the scaling is then
folded into the first and last layers, so the returned :class:`fscuc.types.TrainedModel`
maps raw eq. (2) features straight to Hz and the MILP embeds it as is (eqs. 8a-8h).

Params (all optional): ``hidden`` (list of layer widths, default [32]), ``epochs`` (500),
``batch_size`` (64), ``lr`` (1e-3), ``weight_decay`` (0, AdamW's decoupled decay),
``patience`` (50 epochs without a better validation loss stop training), ``scale_features``
("system": centre on the training mean and divide by the physical range -- 1 for a
commitment, the unit's Pmax for its trip slot, total capacity for load and wind -- so a trip
slot seen only a few times in training cannot blow up to tens of standard deviations;
"standard": training mean and standard deviation; "none"), ``scale_target`` (true: standardise
the nadir), ``threads`` (1: results do not depend on the machine's core count).
"""
from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

import fscuc
from fscuc.errors import ParamError, check_keys, choice, number
from fscuc.checks import check_training_data, feature_set_of
from fscuc.protocols import Progress, no_progress
from fscuc.types import Layer, System, TrainedModel

SCALINGS = ("system", "standard", "none")
#: ``free``: any ReLU MLP.  ``concave-dispatch``: one hidden layer, half of its neurons read
#: only the commitment and the hour's load (any output weight), the other half read
#: everything with negative output weights, plus a linear term on the dispatch inputs: for each
#: commitment the nadir is concave in the dispatch (slot, headroom, wind), so the MILP needs
#: binaries only for the commitment neurons (``fscuc.milp.embed.hypograph_neurons``).
SHAPES = ("free", "concave-dispatch")

DEFAULTS: dict[str, Any] = {
    "hidden": [32],
    "epochs": 500,
    "batch_size": 64,
    "lr": 1e-3,
    "weight_decay": 0.0,
    "patience": 50,
    "scale_features": "system",
    "scale_target": True,
    "threads": 1,
    "shape": "free",
    "monotone": False,
}


def _flag(p: dict, key: str) -> bool:
    value = p.get(key, DEFAULTS[key])
    if not isinstance(value, bool):
        raise ParamError(key, f"expected true or false, got {value!r}")
    return value


def check_hidden(value: Any) -> list[int]:
    """Validate a topology: a non-empty list of positive integer widths, e.g. [32] or [8, 16, 8]."""
    if isinstance(value, int) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, (list, tuple)) or not value:
        raise ParamError("hidden", f"expected a non-empty list of layer widths such as [32] or "
                                   f"[8, 16, 8], got {value!r}")
    out = []
    for w in value:
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not float(w).is_integer() \
                or w < 1:
            raise ParamError("hidden", f"layer widths must be integers >= 1, got {value!r}")
        out.append(int(w))
    return out


def feature_ranges(system: System, n_cols: int) -> np.ndarray:
    """Physical size of each feature: 1 per commitment, Pmax per trip slot and per headroom,
    and total unit and wind capacity for the load and wind columns."""
    u = system.units
    pmax = np.asarray(u.pmax_mw, dtype=np.float64)
    slot = np.where(pmax > 0, pmax, 1.0)
    wind = float(np.sum(system.wind.capacity_mw))
    load = max(float(pmax.sum()) + wind, 1.0)
    fs = feature_set_of(n_cols, system)
    parts = [np.ones(u.count), slot]
    if fs == "paper+context":
        parts.append([load, max(wind, 1.0)])
    elif fs == "headroom":
        parts += [slot, [load]]
    return np.concatenate(parts)


def check_samples(x_train, y_train, x_val, y_val, system: System) -> tuple[np.ndarray, ...]:
    x_train, y_train, _ = check_training_data(x_train, y_train, system)
    x_val = np.asarray(x_val, dtype=np.float64).reshape(-1, x_train.shape[1])
    x_val, y_val, _ = check_training_data(x_val, y_val, system, what="validation",
                                          min_samples=0)
    return x_train, y_train, x_val, y_val


def fold_scaling(layers: list[Layer], x_mean: np.ndarray, x_std: np.ndarray, y_mean: float,
                 y_std: float) -> list[Layer]:
    """Fold x_s = (x - x_mean) / x_std into the first layer and y = y_std·out + y_mean into the
    last, so the network maps raw features to raw targets (exact up to float64 rounding)."""
    out = [Layer(layer.weight.copy(), layer.bias.copy()) for layer in layers]
    w1 = out[0].weight / x_std  # scales column j by 1 / x_std[j]
    out[0] = Layer(w1, out[0].bias - w1 @ x_mean)
    last = out[-1]
    out[-1] = Layer(last.weight * y_std, last.bias * y_std + y_mean)
    return out


def _shape(p: dict) -> dict:
    """``shape`` is only written when it is not the default, so the cache keys of existing
    ``free`` models stay what they were."""
    shape = choice(p, "shape", SHAPES, DEFAULTS["shape"])
    if shape == "concave-dispatch" and len(check_hidden(p.get("hidden", DEFAULTS["hidden"]))) != 1:
        raise ParamError("shape", "'concave-dispatch' needs one hidden layer, e.g. hidden = [16]")
    out = {} if shape == "free" else {"shape": shape}
    if _flag(p, "monotone"):
        if shape != "concave-dispatch":
            raise ParamError("monotone", "monotone = true needs shape = \"concave-dispatch\"")
        out["monotone"] = True
    return out


def monotone_signs(system: System, feature_set: str) -> np.ndarray:
    """Per feature column, the sign the nadir must have along it (``monotone = true``):
    -1 on the trip slots (more power lost, a deeper nadir), +1 on the headroom columns (more
    headroom left, a shallower one), 0 where physics gives no sign (commitment, load, wind)."""
    from fscuc.system.features import feature_layout, n_features

    g = system.units.count
    lay = feature_layout(feature_set, system.units.pmax_mw)
    sign = np.zeros(n_features(g, feature_set))
    sign[g:2 * g] = -1.0
    if lay.headroom_col is not None:
        sign[lay.headroom_col:lay.headroom_col + g] = 1.0
    return sign


def data_columns(system: System, feature_set: str) -> np.ndarray:
    """Columns that are data or binary in the UC (commitment, the hour's load): bool mask."""
    g = system.units.count
    from fscuc.system.features import feature_layout, n_features

    lay = feature_layout(feature_set, system.units.pmax_mw)
    mask = np.zeros(n_features(g, feature_set), dtype=bool)
    mask[:g] = True
    if lay.load_col is not None:
        mask[lay.load_col] = True
    return mask


class MLP:
    name = "mlp"
    version = "1"
    uses_loss = True

    def check_params(self, params: Mapping[str, Any]) -> dict[str, Any]:
        p = dict(params or {})
        check_keys(p, DEFAULTS)
        return {
            "hidden": check_hidden(p.get("hidden", DEFAULTS["hidden"])),
            "epochs": number(p, "epochs", DEFAULTS["epochs"], lo=1, integer=True),
            "batch_size": number(p, "batch_size", DEFAULTS["batch_size"], lo=1, integer=True),
            "lr": number(p, "lr", DEFAULTS["lr"], lo=0.0, lo_open=True),
            "weight_decay": number(p, "weight_decay", DEFAULTS["weight_decay"], lo=0.0),
            "patience": number(p, "patience", DEFAULTS["patience"], lo=1, integer=True),
            "scale_features": choice(p, "scale_features", SCALINGS, DEFAULTS["scale_features"]),
            "scale_target": _flag(p, "scale_target"),
            "threads": number(p, "threads", DEFAULTS["threads"], lo=1, integer=True),
            **_shape(p),
        }

    def fit(
        self,
        x_train: np.ndarray,
        y_train: np.ndarray,
        x_val: np.ndarray,
        y_val: np.ndarray,
        *,
        params: Mapping[str, Any],
        loss: Callable[[Any, Any], Any] | None,
        limit_hz: float,
        system: System,
        seed: int,
        progress: Progress = no_progress,
    ) -> TrainedModel:
        import torch

        p = self.check_params(params)
        if loss is None:
            raise ParamError("loss", "the mlp predictor needs a loss (e.g. mae, linlin)")
        x_train, y_train, x_val, y_val = check_samples(x_train, y_train, x_val, y_val, system)
        feature_set = feature_set_of(x_train.shape[1], system)

        if p["scale_features"] == "system":
            x_mean = x_train.mean(axis=0)
            x_std = feature_ranges(system, x_train.shape[1])
        elif p["scale_features"] == "standard":
            # a constant column (a unit always on) keeps scale 1: folding never divides by 0
            x_mean = x_train.mean(axis=0)
            x_std = x_train.std(axis=0)
            x_std[x_std < 1e-12] = 1.0
        else:
            x_mean = np.zeros(x_train.shape[1])
            x_std = np.ones(x_train.shape[1])
        if p["scale_target"]:
            y_mean = float(y_train.mean())
            y_std = float(y_train.std()) or 1.0
        else:
            y_mean, y_std = 0.0, 1.0

        threads_before = torch.get_num_threads()
        deterministic_before = torch.are_deterministic_algorithms_enabled()
        t0 = time.perf_counter()
        try:
            torch.set_num_threads(p["threads"])
            torch.use_deterministic_algorithms(True)
            # A private RNG stream: the caller's global torch RNG state is left untouched.
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                xs = ((x_train - x_mean) / x_std, y_train, (x_val - x_mean) / x_std, y_val)
                if p.get("shape") == "concave-dispatch":
                    box = (-x_mean / x_std, (feature_ranges(system, x_train.shape[1])
                                             - x_mean) / x_std)
                    signs = monotone_signs(system, feature_set) if p.get("monotone") \
                        else np.zeros(x_train.shape[1])
                    layers, history = _train_concave(*xs, y_mean, y_std, p, loss, seed,
                                                     progress, data_columns(system, feature_set),
                                                     box, signs)
                else:
                    layers, history = _train(*xs, y_mean, y_std, p, loss, seed, progress)
        finally:
            torch.set_num_threads(threads_before)
            torch.use_deterministic_algorithms(deterministic_before)
        train_s = time.perf_counter() - t0

        return TrainedModel(
            predictor=self.name,
            layers=fold_scaling(layers, x_mean, x_std, y_mean, y_std),
            output="nadir_hz",
            bound=float(limit_hz),
            feature_set=feature_set,
            params=p,
            info={"train_s": train_s, "seed": int(seed), "n_train": int(x_train.shape[0]),
                  "n_val": int(x_val.shape[0]), "shape": p.get("shape", "free"),
                  **({"monotone": True} if p.get("monotone") else {}), **history},
        )


def _train(xs_train, y_train, xs_val, y_val, y_mean, y_std, p, loss, seed, progress):
    """Adam(W) on standardised features; the loss sees predictions in Hz, as its contract says.

    Returns the layers (in scaled coordinates) of the epoch with the best validation loss.
    """
    import torch

    dt = torch.float64  # small nets: float64 costs little and keeps the fold exact
    widths = [xs_train.shape[1], *p["hidden"], 1]
    mods: list[Any] = []
    for i in range(len(widths) - 1):
        mods.append(torch.nn.Linear(widths[i], widths[i + 1], dtype=dt))
        if i < len(widths) - 2:
            mods.append(torch.nn.ReLU())
    net = torch.nn.Sequential(*mods)
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    xt = torch.from_numpy(xs_train)
    yt = torch.from_numpy(y_train)
    # Without a validation split, early stopping watches the training loss.
    xv = torch.from_numpy(xs_val) if len(y_val) else xt
    yv = torch.from_numpy(y_val) if len(y_val) else yt
    state, history = _epochs(net, net.parameters(), xt, yt, xv, yv, p, loss, seed, progress,
                             lambda x: net(x).squeeze(-1) * y_std + y_mean)
    net.load_state_dict(state)
    layers = [Layer(m.weight.detach().numpy().astype(np.float64),
                    m.bias.detach().numpy().astype(np.float64)) for m in linears]
    return layers, history


def _epochs(net, params, xt, yt, xv, yv, p, loss, seed, progress, predict_hz):
    """The training loop both shapes share: AdamW, shuffled batches, early stopping on the
    validation loss.  Returns the best epoch's parameters (a state dict) and the history."""
    import torch

    opt = torch.optim.AdamW(params, lr=p["lr"], weight_decay=p["weight_decay"])
    n = xt.shape[0]
    bs = min(p["batch_size"], n)
    gen = torch.Generator().manual_seed(int(seed))  # batch order
    best, best_epoch, epochs_run = float("inf"), 0, 0
    best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    for epoch in range(1, p["epochs"] + 1):
        perm = torch.randperm(n, generator=gen)
        for start in range(0, n, bs):
            idx = perm[start:start + bs]
            opt.zero_grad(set_to_none=True)
            loss(yt[idx], predict_hz(xt[idx])).backward()
            opt.step()
        with torch.no_grad():
            val = float(loss(yv, predict_hz(xv)))
        epochs_run = epoch
        progress(1, total=p["epochs"])
        if val < best:
            best, best_epoch = val, epoch
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        elif epoch - best_epoch >= p["patience"]:
            break
    return best_state, {"epochs_run": epochs_run, "best_epoch": best_epoch,
                        "best_val_loss": best, "stopped_early": epochs_run < p["epochs"]}


def _train_concave(xs_train, y_train, xs_val, y_val, y_mean, y_std, p, loss, seed, progress,
                   data_cols: np.ndarray, box: tuple[np.ndarray, np.ndarray],
                   signs: np.ndarray):
    """``shape = "concave-dispatch"``: out = v . relu(A_d x_d + a) - softplus(w) . relu(C x + c)
    + l . x_dispatch + b, with x_d the data columns.  Exported as one hidden layer (the
    linear term as a neuron whose bias keeps it active over the feature ``box``, scaled).

    ``signs`` (``monotone = true``): along a column with sign s != 0 the output moves only
    in direction s — C's entries there are -s·softplus(.) and l's s·softplus(.) — so the
    optimiser cannot gain by trading headroom for a prediction (positive features scale)."""
    import torch

    dt = torch.float64
    n_in = xs_train.shape[1]
    h = p["hidden"][0]
    h_u, h_c = max(1, h // 2), max(1, h - h // 2)
    d_mask = torch.from_numpy(data_cols.astype(np.float64))
    sign = torch.from_numpy(np.asarray(signs, dtype=np.float64))
    free = (sign == 0).to(dt)
    net = torch.nn.ModuleDict({"u": torch.nn.Linear(n_in, h_u, dtype=dt),
                               "v": torch.nn.Linear(h_u, 1, dtype=dt),
                               "c": torch.nn.Linear(n_in, h_c, dtype=dt)})
    w_raw = torch.nn.Parameter(torch.zeros(h_c, dtype=dt))
    lin = torch.nn.Parameter(torch.zeros(n_in, dtype=dt))
    net.register_parameter("w_raw", w_raw)
    net.register_parameter("lin", lin)
    sp = torch.nn.functional.softplus
    if bool((sign != 0).any()):
        with torch.no_grad():  # signed entries start near their free init's magnitude
            w = net["c"].weight
            w.copy_(torch.where(sign != 0, torch.log(torch.expm1(w.abs() + 1e-6)), w))
            lin.copy_(torch.where(sign != 0, torch.full_like(lin, -5.0), lin))

    def c_weight():
        return net["c"].weight * free - sign * sp(net["c"].weight) * (1 - free)

    def l_vec_of():
        return (net.lin * free + sign * sp(net.lin) * (1 - free)) * (1 - d_mask)

    def raw(x):  # scaled output
        hu = torch.relu(x @ (net["u"].weight * d_mask).T + net["u"].bias)
        hc = torch.relu(torch.nn.functional.linear(x, c_weight(), net["c"].bias))
        return net["v"](hu).squeeze(-1) - hc @ sp(net.w_raw) + x @ l_vec_of()

    xt, yt = torch.from_numpy(xs_train), torch.from_numpy(y_train)
    xv = torch.from_numpy(xs_val) if len(y_val) else xt
    yv = torch.from_numpy(y_val) if len(y_val) else yt
    state, history = _epochs(net, net.parameters(), xt, yt, xv, yv, p, loss, seed, progress,
                             lambda x: raw(x) * y_std + y_mean)
    net.load_state_dict(state)
    with torch.no_grad():
        a_u = (net["u"].weight * d_mask).numpy()
        l_vec = l_vec_of().numpy()
        lo, hi = box
        big = 1.0 - float(np.minimum(l_vec * lo, l_vec * hi).sum())  # l.x + big >= 1 on the box
        w1 = np.vstack([a_u, c_weight().numpy(), l_vec[None, :]])
        b1 = np.concatenate([net["u"].bias.numpy(), net["c"].bias.numpy(), [big]])
        w2 = np.concatenate([net["v"].weight.numpy()[0], -sp(net.w_raw).numpy(), [1.0]])
        b2 = float(net["v"].bias.numpy()[0]) - big
    return [Layer(w1.astype(np.float64), b1.astype(np.float64)),
            Layer(w2[None, :].astype(np.float64), np.array([b2]))], history


@fscuc.hookimpl
def fscuc_register_predictors(register):
    register(MLP())

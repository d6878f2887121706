"""Export and import of trained models: a JSON layer description and a torch state dict.

The JSON keeps every float64 bit: layer arrays are base64 of their little-endian bytes and the
scalars ``bound`` / ``margin_hz`` are ``float.hex`` strings (which also carry inf and nan), so
``model_from_json(model_to_json(m))`` reproduces ``m.forward`` exactly.  ``params`` and ``info``
are stored as plain JSON (numpy scalars and arrays become numbers and lists).
"""
from __future__ import annotations

import base64
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fscuc.errors import FscucError
from fscuc.types import Layer, TrainedModel

FORMAT = "fscuc-model/1"


def _array_to_json(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"shape": list(a.shape), "f8": base64.b64encode(a.tobytes()).decode("ascii")}


def _array_from_json(d: dict[str, Any]) -> np.ndarray:
    raw = base64.b64decode(d["f8"])
    return np.frombuffer(raw, dtype="<f8").astype(np.float64).reshape(d["shape"])


def _plain(value: Any) -> Any:
    """JSON-safe copy of params/info values; non-finite floats become strings."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)  # 'nan', 'inf', '-inf'
    return value


def model_to_json(model: TrainedModel) -> str:
    """A self-contained JSON description of ``model`` (layers bit-exact)."""
    doc = {
        "format": FORMAT,
        "predictor": model.predictor,
        "output": model.output,
        "bound": float(model.bound).hex(),
        "margin_hz": float(model.margin_hz).hex(),
        "feature_set": model.feature_set,
        "layers": [{"weight": _array_to_json(layer.weight), "bias": _array_to_json(layer.bias)}
                   for layer in model.layers],
        "params": _plain(model.params),
        "info": _plain(model.info),
    }
    return json.dumps(doc, sort_keys=True, allow_nan=False)


def model_from_json(text: str) -> TrainedModel:
    """Inverse of :func:`model_to_json`."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FscucError(f"model JSON is not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise FscucError(f"not an fscuc model (expected format {FORMAT!r})")
    return TrainedModel(
        predictor=doc["predictor"],
        layers=[Layer(_array_from_json(d["weight"]), _array_from_json(d["bias"]))
                for d in doc["layers"]],
        output=doc["output"],
        bound=float.fromhex(doc["bound"]),
        feature_set=doc["feature_set"],
        margin_hz=float.fromhex(doc["margin_hz"]),
        params=doc["params"],
        info=doc["info"],
    )


def to_torch(model: TrainedModel):
    """The model as a float64 ``torch.nn.Sequential`` of Linear and ReLU layers."""
    import torch

    mods: list[Any] = []
    for i, layer in enumerate(model.layers):
        lin = torch.nn.Linear(layer.weight.shape[1], layer.weight.shape[0], dtype=torch.float64)
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(np.asarray(layer.weight, dtype=np.float64)))
            lin.bias.copy_(torch.from_numpy(np.asarray(layer.bias, dtype=np.float64)))
        mods.append(lin)
        if i < len(model.layers) - 1:
            mods.append(torch.nn.ReLU())
    return torch.nn.Sequential(*mods)


def save_torch(model: TrainedModel, path: str | Path) -> None:
    """``torch.save`` the network's state dict together with the JSON description."""
    import torch

    torch.save({"format": FORMAT, "model_json": model_to_json(model),
                "state_dict": to_torch(model).state_dict()}, str(path))


def load_torch(path: str | Path) -> TrainedModel:
    """Load a :func:`save_torch` file; the layers come from the state dict tensors."""
    import torch

    doc = torch.load(str(path), weights_only=True)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise FscucError(f"{path}: not an fscuc torch model (expected format {FORMAT!r})")
    model = model_from_json(doc["model_json"])
    sd = doc["state_dict"]
    linear_keys = sorted({k.rsplit(".", 1)[0] for k in sd}, key=int)
    model.layers = [Layer(sd[f"{k}.weight"].numpy().astype(np.float64),
                          sd[f"{k}.bias"].numpy().astype(np.float64)) for k in linear_keys]
    return model

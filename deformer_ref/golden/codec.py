"""Encoding golden-case inputs into arrays + JSON, and flattening outputs into named arrays."""
from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from ..mano import MANOConfig, MANOModel, synthetic

_CACHE: dict = {}   # (side, seed) -> model
_ORIGIN: dict = {}  # id(model) -> (side, seed)


def synth(side="right", seed=0) -> MANOModel:
    """mano.synthetic(side, seed), remembered so a case stores a reference instead of 2.5 MB."""
    if (side, seed) not in _CACHE:
        m = synthetic(side, seed)
        _CACHE[(side, seed)] = m
        _ORIGIN[id(m)] = (side, seed)
    return _CACHE[(side, seed)]


def model_digest(m: MANOModel) -> str:
    h = hashlib.sha256()
    for k, v in m.arrays().items():
        h.update(k.encode())
        h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()


def encode(value, name, arrays):
    """value -> JSON-able spec; arrays (name -> ndarray) filled in place."""
    from ..model import DeformerConfig
    if isinstance(value, np.ndarray):
        arrays[name] = value
        return {"kind": "array"}
    if isinstance(value, MANOModel):
        from .builders import synthetic_model
        origin = [(s, 0) for s in ("right", "left") if value is synthetic_model(s)]
        if not origin:
            raise ValueError(f"{name}: golden cases may only use MANO models made by golden.builders.synthetic_model()")
        side, seed = origin[0]
        return {"kind": "mano_model", "side": side, "seed": seed, "sha256": model_digest(value)}
    if isinstance(value, MANOConfig):
        return {"kind": "mano_config", "fields": dataclasses.asdict(value)}
    if isinstance(value, DeformerConfig):
        return {"kind": "deformer_config", "fields": dataclasses.asdict(value)}
    if isinstance(value, dict):
        return {"kind": "dict", "items": {k: encode(v, f"{name}/{k}", arrays) for k, v in value.items()}}
    if isinstance(value, list) and any(isinstance(v, (dict, np.ndarray)) for v in value):
        return {"kind": "list", "items": [encode(v, f"{name}/{i}", arrays) for i, v in enumerate(value)]}
    if value is None or isinstance(value, (bool, int, float, str, list, tuple)):
        return {"kind": "json", "value": value}
    raise TypeError(f"{name}: cannot store a {type(value).__name__} in a golden case")


def decode(spec, name, arrays):
    from ..model import DeformerConfig
    kind = spec["kind"]
    if kind == "array":
        return arrays[name]
    if kind == "mano_model":
        from .builders import synthetic_model
        m = synthetic_model(spec["side"], spec["seed"])
        if model_digest(m) != spec["sha256"]:
            raise ValueError(f"{name}: mano.synthetic({spec['side']!r}, {spec['seed']}) no longer matches the "
                             f"model the case was made with (regenerate)")
        return m
    if kind == "mano_config":
        f = dict(spec["fields"])
        if f.get("coord_change") is not None:
            f["coord_change"] = tuple(map(tuple, f["coord_change"]))
        return MANOConfig(**f)
    if kind == "deformer_config":
        return DeformerConfig(**spec["fields"])
    if kind == "dict":
        return {k: decode(v, f"{name}/{k}", arrays) for k, v in spec["items"].items()}
    if kind == "list":
        return [decode(v, f"{name}/{i}", arrays) for i, v in enumerate(spec["items"])]
    return spec["value"]


def flatten(value, prefix="out"):
    """Output structure -> [(name, path, ndarray)] in order (dict insertion order, tuple order)."""
    out = []

    def walk(v, name, path):
        if v is None:
            return
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, f"{name}.{k}", path + [k])
        elif isinstance(v, tuple) and hasattr(v, "_fields"):
            for k in v._fields:
                walk(getattr(v, k), f"{name}.{k}", path + [k])
        elif isinstance(v, (tuple, list)):
            for i, x in enumerate(v):
                walk(x, f"{name}.{i}", path + [i])
        else:
            out.append((name, path, np.asarray(v)))

    walk(value, prefix, [])
    return out


def resolve(value, path):
    """Follow a stored output path into a backend's result (mapping keys, attributes, indices)."""
    for step in path:
        if isinstance(step, int):
            value = value[step]
        elif hasattr(value, "keys"):
            value = value[step]
        else:
            value = getattr(value, step)
    return value

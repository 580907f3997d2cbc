"""Deformer parameters keyed by the official state_dict names: shapes, init, I/O, checkpoint import.

Spec: spec/model.md (PARAM-1 .. PARAM-5).
"""
from __future__ import annotations

import numpy as np

from . import _checks as C
from . import _io

__all__ = ["param_shapes", "init_params", "load_params", "save_params", "from_state_dict", "IGNORED_PREFIXES"]

POSE6D = 16 * 6

# PARAM-4: names in official checkpoints that are not parameters of the oracle
IGNORED_PREFIXES = ("base_net.", "hand_hm_layer.uu", "hand_hm_layer.vv", "mano_branch.coord_change_mat",
                    "mano_branch.mano_layer_right.", "mano_branch.mano_layer_left.")
_STRIP = ("honet.module.", "honet.", "module.")


def _mha(prefix, c):
    return {f"{prefix}.in_proj_weight": (3 * c, c), f"{prefix}.in_proj_bias": (3 * c,),
            f"{prefix}.out_proj.weight": (c, c), f"{prefix}.out_proj.bias": (c,)}


def _layer(prefix, c, ff, decoder):
    s = _mha(f"{prefix}.self_attn", c)
    if decoder:
        s.update(_mha(f"{prefix}.multihead_attn", c))
    s.update({f"{prefix}.linear1.weight": (ff, c), f"{prefix}.linear1.bias": (ff,),
              f"{prefix}.linear2.weight": (c, ff), f"{prefix}.linear2.bias": (c,)})
    for n in (("norm1", "norm2", "norm3") if decoder else ("norm1", "norm2")):
        s.update({f"{prefix}.{n}.weight": (c,), f"{prefix}.{n}.bias": (c,)})
    return s


def _stack(prefix, n, c, ff, decoder, norm):
    s = {}
    for i in range(n):
        s.update(_layer(f"{prefix}.layers.{i}", c, ff, decoder))
    if norm:
        s.update({f"{prefix}.norm.weight": (c,), f"{prefix}.norm.bias": (c,)})
    return s


def param_shapes(config) -> dict:
    """PARAM-1. Every official DeformerNet parameter name (no backbone, no buffers) -> shape, in a
    fixed order. Paper scale: 207 tensors, 7,451,733 values (official state_dicts add the buffers
    hand_hm_layer.uu/vv: 209 tensors, 7,453,781 values)."""
    from .model import DeformerConfig
    if not isinstance(config, DeformerConfig):
        raise TypeError(f"config: expected a DeformerConfig, got {type(config).__name__}")
    c, ff, j = config.channels, config.dim_feedforward, config.num_joints
    s = {"hand_query_embed.weight": (1, c)}
    s.update(_stack("hand_transformer.encoder", config.spatial_layers, c, ff, False, False))
    s.update(_stack("hand_transformer.decoder", config.spatial_layers, c, ff, True, True))
    s.update(_stack("temporal_hand_transformer_encoder", config.temporal_layers, c, ff, False, False))
    s["temporal_hand_query_embed.weight"] = (1, c)
    s.update(_stack("temporal_hand_transformer_decoder", config.temporal_layers, c, ff, True, True))
    for i, (o, n) in enumerate([(c, c), (c, c), (j, c)]):
        s[f"hand_hm_embed.layers.{i}.weight"], s[f"hand_hm_embed.layers.{i}.bias"] = (o, n), (o,)
    s["hand_hm_layer.betas"] = (j, 1)
    sizes = [c + 2 * j] + list(config.mano_neurons)
    for i, (n, o) in enumerate(zip(sizes[:-1], sizes[1:])):
        s[f"mano_branch.mano_base_layer.{2 * i}.weight"] = (o, n)
        s[f"mano_branch.mano_base_layer.{2 * i}.bias"] = (o,)
    last = sizes[-1]
    for head, out in (("pose_reg", POSE6D), ("shape_reg", 10), ("fw_dynamic_pose_reg", POSE6D),
                      ("bw_dynamic_pose_reg", POSE6D), ("confidence_reg", 1)):
        fan_in = c if head == "shape_reg" else last
        s[f"mano_branch.{head}.weight"], s[f"mano_branch.{head}.bias"] = (out, fan_in), (out,)
    return s


def init_params(config, seed=0) -> dict:
    """PARAM-2. Deterministic random params (one numpy Generator(seed), names in param_shapes order).

    2-D weights: Xavier uniform U(+-sqrt(6 / (fan_in + fan_out))); biases U(+-1/sqrt(fan_in)) of
    their layer; LayerNorm weight 1 + 0.1 N(0, 1), bias 0.1 N(0, 1); query embeddings N(0, 1);
    heatmap betas 1 + 0.1 N(0, 1). Post-norm layers keep activations O(1).
    """
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an int >= 0, got {seed!r:.40}")
    rng = np.random.default_rng(seed)
    shapes = param_shapes(config)
    out = {}
    for name, shape in shapes.items():
        if name.endswith("query_embed.weight"):
            v = rng.normal(size=shape)
        elif name == "hand_hm_layer.betas":
            v = 1.0 + 0.1 * rng.normal(size=shape)
        elif ".norm" in name:
            v = (1.0 if name.endswith(".weight") else 0.0) + 0.1 * rng.normal(size=shape)
        elif len(shape) == 2:
            a = np.sqrt(6.0 / (shape[0] + shape[1]))
            v = rng.uniform(-a, a, size=shape)
        else:
            fan_in = shapes[name[:-len("bias")] + "weight"][1] if name.endswith(".bias") \
                else shapes[name.replace("_bias", "_weight")][1]
            v = rng.uniform(-1, 1, size=shape) / np.sqrt(fan_in)
        out[name] = v
    return out


def _checked(params, config, where):
    """PARAM-5. Every expected name present with its shape, finite; one error listing every problem."""
    shapes = param_shapes(config)
    missing = [k for k in shapes if k not in params]
    unexpected = [k for k in params if k not in shapes]
    out, bad, nonfinite = {}, [], []
    for k, shape in shapes.items():
        if k in params:
            v = C.as_float(params[k], f"{where}['{k}']")
            if v.shape != tuple(shape):
                bad.append(f"{k}: expected {tuple(shape)}, got {tuple(v.shape)}")
            elif not np.all(np.isfinite(v)):
                nonfinite.append(k)
            out[k] = v
    problems = []
    if missing:
        problems.append(f"missing {len(missing)}: {', '.join(missing[:20])}{' ...' if len(missing) > 20 else ''}")
    if unexpected:
        problems.append(f"unexpected {len(unexpected)}: {', '.join(unexpected[:20])}{' ...' if len(unexpected) > 20 else ''}")
    if bad:
        problems.append(f"mis-shaped {len(bad)}: " + "; ".join(bad[:20]))
    if nonfinite:
        problems.append(f"non-finite {len(nonfinite)}: {', '.join(nonfinite[:20])}")
    if problems:
        raise ValueError(f"{where} does not match {config!r}:\n  " + "\n  ".join(problems))
    return out


# PARAM-3: read limits (the paper-scale params are 7.45 M values, 60 MB; the largest tensor 305 k)
MAX_PARAMS_FILE_BYTES = 2**30
MAX_PARAM_ELEMENTS = 2**25
MAX_PARAMS_TOTAL = 2**27


def save_params(params, path) -> None:
    """PARAM-3. Write params as an uncompressed .npz (names as keys) at exactly `path` (no
    '.npz' appended), atomically (temporary file in the same directory, then os.replace)."""
    if not hasattr(params, "items"):
        raise TypeError(f"params: expected a dict of arrays, got {type(params).__name__}")
    arrays = {}
    for k, v in params.items():
        if not isinstance(k, str) or not k:
            raise TypeError(f"params: names must be non-empty strings, got {k!r:.40}")
        arrays[k] = C.as_float(v, f"params['{k}']")
    _io.save_npz_exact(C.as_path(path, "path"), arrays)


def load_params(path, config=None) -> dict:
    """PARAM-3. Read params from .npz: a regular file only, no pickles, every member's header and
    size checked before it is read (INPUT-11); checked against config if given."""
    path = C.as_path(path, "path")
    params = _io.read_npz(path, ValueError, max_bytes=MAX_PARAMS_FILE_BYTES,
                          max_elements=MAX_PARAM_ELEMENTS, max_total=MAX_PARAMS_TOTAL)
    params = {k: C.as_float(v, f"params file {path}: member '{k}'") for k, v in params.items()}
    return params if config is None else _checked(params, config, f"params file {path}")


def from_state_dict(state_dict, config) -> dict:
    """PARAM-4. Official checkpoint dict (arrays or anything np.asarray takes, e.g. CPU tensors) -> params.

    Strips `honet.module.`, `honet.`, `module.` prefixes; ignores the backbone (`base_net.*`) and the
    buffers `hand_hm_layer.uu/vv`, `mano_branch.coord_change_mat`, `mano_branch.mano_layer_*`;
    a nested {"state_dict": {...}} is unwrapped. One ValueError lists every missing, unexpected,
    mis-shaped or non-finite name.
    """
    if hasattr(state_dict, "keys") and "state_dict" in state_dict and hasattr(state_dict["state_dict"], "keys"):
        state_dict = state_dict["state_dict"]
    if not hasattr(state_dict, "items"):
        raise TypeError(f"state_dict: expected a mapping of names to arrays, got {type(state_dict).__name__}")
    params = {}
    for k, v in state_dict.items():
        name = str(k)
        for p in _STRIP:
            if name.startswith(p):
                name = name[len(p):]
                break
        if name.startswith(IGNORED_PREFIXES):
            continue
        if hasattr(v, "detach"):
            v = v.detach().cpu().numpy()
        params[name] = C.as_float(v, f"state_dict['{k}']")
    return _checked(params, config, "state_dict")

"""Tensor glue of the torch adapter (spec/porting.md PORT-2..5), re-exported by
`deformer_ref.adapters.torch` (import it from there): `PROFILE_DTYPES` (the torch dtype of each
checker profile, PORT-3), `to_torch` / `to_numpy` (conversions with an explicit dtype, PORT-2),
`load_state_dict` (the module converted to the dtype first, then loaded; silent rounding refused,
PORT-4) and `capture` / `Captured` (forward hooks collecting named submodules' outputs, PORT-5).
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch

# PORT-3: the torch dtype a backend runs in for each checker profile
PROFILE_DTYPES = {"float64": torch.float64, "float32": torch.float32, "bfloat16": torch.bfloat16}


# ------------------------------------------------------------------------------------ conversion
def _check_dtype(dtype, name="dtype"):
    if not isinstance(dtype, torch.dtype):
        raise TypeError(f"{name}: expected a torch.dtype (e.g. torch.float32), got {dtype!r}")
    return dtype


def to_torch(x, dtype) -> "torch.Tensor":
    """PORT-2. numpy array / scalar / tensor (any shape) -> a new tensor of exactly `dtype` (required).

    float64 sources are rounded once, directly to `dtype` (round-to-nearest).
    """
    _check_dtype(dtype)
    if isinstance(x, torch.Tensor):
        return x.detach().to(dtype=dtype, copy=True)
    a = np.asarray(x)
    if a.dtype.kind not in "biuf":
        raise TypeError(f"x: expected a numeric array, got dtype {a.dtype} ({type(x).__name__})")
    return torch.from_numpy(np.array(a, copy=True)).to(dtype)


def to_numpy(t) -> np.ndarray:
    """PORT-2. tensor (any shape) -> a numpy copy in the tensor's own precision (float64 stays
    float64, float32 stays float32); bfloat16/float16 widen exactly to float32 (numpy has no
    bfloat16). Non-tensors go through np.asarray."""
    if isinstance(t, torch.Tensor):
        t = t.detach().cpu()
        if t.dtype in (torch.bfloat16, torch.float16):
            t = t.to(torch.float32)
        return t.numpy().copy()
    return np.asarray(t)


# -------------------------------------------------------------------------------------- loading
def load_state_dict(module, state, dtype, *, allow_missing=()):
    """PORT-4. Load `state` (name -> numpy array or tensor) into `module` in `dtype`; returns module.

    Order: module.to(dtype) FIRST, then copy every value (converted once to dtype). Every module
    parameter must be in `state` except those under an `allow_missing` prefix (e.g. "base_net."
    for an official DeformerNet that keeps its backbone); buffers may be absent (they keep the
    module's values); every name in `state` must exist in the module with the same shape.
    Refuses silent rounding: raises ValueError if any floating parameter or buffer is not `dtype`
    after loading, or if a value given in float64 does not arrive bit-exact while `dtype` is float64.
    """
    _check_dtype(dtype)
    if not dtype.is_floating_point:
        raise TypeError(f"dtype: expected a floating dtype, got {dtype}")
    module.to(dtype)
    own = module.state_dict()
    params = {n for n, _ in module.named_parameters()}
    missing = sorted(n for n in params - set(state) if not n.startswith(tuple(allow_missing)))
    unexpected = sorted(set(state) - set(own))
    shapes = [
        f"{k}: given {tuple(np.shape(v))}, module {tuple(own[k].shape)}"
        for k, v in state.items()
        if k in own and tuple(np.shape(v)) != tuple(own[k].shape)
    ]
    if missing or unexpected or shapes:
        raise ValueError(
            "state: does not fit the module: "
            + "; ".join(
                x
                for x in (
                    f"missing {missing}" if missing else "",
                    f"unexpected {unexpected}" if unexpected else "",
                    f"mis-shaped {shapes}" if shapes else "",
                )
                if x
            )
        )
    converted = {k: to_torch(v, own[k].dtype if not own[k].is_floating_point() else dtype) for k, v in state.items()}
    with torch.no_grad():
        for k, v in converted.items():
            own[k].copy_(v)
    wrong = [
        f"{n} ({t.dtype})"
        for n, t in list(module.named_parameters()) + list(module.named_buffers())
        if t.is_floating_point() and t.dtype != dtype
    ]
    if wrong:
        raise ValueError(
            f"module: after .to({dtype}) and loading, these tensors are not {dtype} (their values "
            f"would be rounded or mixed): {wrong[:8]}{' ...' if len(wrong) > 8 else ''}"
        )
    if dtype == torch.float64:
        after = module.state_dict()
        rounded = [
            k
            for k, v in state.items()
            if np.asarray(to_numpy(v)).dtype == np.float64 and not np.array_equal(to_numpy(after[k]), to_numpy(v))
        ]
        if rounded:
            raise ValueError(f"state: float64 values were rounded on the way into the module: {rounded[:8]}")
    return module


# -------------------------------------------------------------------------------------- capture
class Captured(dict):
    """name -> [output of each call, as numpy (tuples stay tuples)]; `.inputs[name]` -> [first
    positional input of each call] for the names asked as inputs."""

    def __init__(self):
        super().__init__()
        self.inputs = {}


def _as_numpy_tree(x):
    if isinstance(x, torch.Tensor):
        return to_numpy(x)
    if isinstance(x, (tuple, list)):
        return tuple(_as_numpy_tree(v) for v in x)
    if isinstance(x, dict):
        return {k: _as_numpy_tree(v) for k, v in x.items()}
    return x


@contextlib.contextmanager
def capture(module, names, *, inputs=(), strict=True):
    """PORT-5. Forward hooks on the submodules `names` (dotted names of module.named_modules()):
    yields a Captured dict filled while the block runs; hooks are removed on exit.

    `inputs`: submodule names whose first positional input is collected too (Captured.inputs).
    strict: a name that is not a submodule raises KeyError (else it is skipped).
    """
    mods = dict(module.named_modules())
    absent = [n for n in list(names) + list(inputs) if n not in mods]
    if absent and strict:
        raise KeyError(f"names: no submodule {absent} in {type(module).__name__}")
    got, handles = Captured(), []
    for n in names:
        if n in mods:
            handles.append(
                mods[n].register_forward_hook(lambda m, a, out, n=n: got.setdefault(n, []).append(_as_numpy_tree(out)))
            )
    for n in inputs:
        if n in mods:
            handles.append(
                mods[n].register_forward_hook(
                    lambda m, a, out, n=n: got.inputs.setdefault(n, []).append(_as_numpy_tree(a[0]) if a else None)
                )
            )
    try:
        yield got
    finally:
        for h in handles:
            h.remove()

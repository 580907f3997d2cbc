"""PyTorch glue for checking a torch port of Deformer against the golden store (spec/porting.md).

Needs the optional extra `torch` (`pip install "deformer-ref[torch]"`, torch==2.13.0); the rest of
deformer_ref never imports torch. Contents (PORT-2..6):

- `to_torch(x, dtype)` / `to_numpy(t)`: conversions with an explicit dtype, never a default one;
- `load_state_dict(module, state, dtype)`: converts the module to `dtype` first, then loads, and
  refuses silent rounding (the "weights loaded before .to(float64)" bug);
- `capture(module, names)`: forward hooks collecting named submodules' outputs as numpy arrays;
- `official_mano_arrays(model)`: the dict MANO's `ready_arguments` returns, built from a MANOModel,
  so the official (manopth-style) MANO layers can be built without the licensed files;
- `write_smplx_pkl(model, directory)`: the same model as the plain-array MANO_*.pkl that
  `smplx.MANO(model_path=...)` reads (PORT-12);
- `model_backend(build, dtype)`: a backend for the model/* golden cases from a function that
  builds an official-layout DeformerNet (attribute names of deformer-official.md section 6).
"""

from __future__ import annotations

import contextlib
import types

import numpy as np

try:
    import torch
except ImportError as exc:  # pragma: no cover - exercised only without torch
    raise ImportError(
        "deformer_ref.adapters.torch needs PyTorch: pip install 'deformer-ref[torch]' (torch==2.13.0)"
    ) from exc

from ..mano import MANOModel

__all__ = [
    "PROFILE_DTYPES",
    "to_torch",
    "to_numpy",
    "load_state_dict",
    "capture",
    "Captured",
    "default_dtype",
    "official_mano_arrays",
    "write_smplx_pkl",
    "ChLike",
    "model_backend",
    "ModelBackend",
    "intermediate_hooks",
]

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


# ------------------------------------------------------------------------------------------ MANO
class ChLike:
    """A stand-in for a chumpy array: `.r` is the value (what the official MANO code reads; a
    fresh writable float64 copy each time, so `torch.Tensor(obj.r)` neither warns nor aliases),
    `np.asarray(obj)`, `.shape`, `obj[idx]` (another ChLike) and `.dot` work."""

    def __init__(self, value):
        self._r = np.array(value, dtype=np.float64)
        self._r.setflags(write=False)

    @property
    def r(self):
        return self._r.copy()

    @property
    def shape(self):
        return self._r.shape

    def __array__(self, dtype=None, copy=None):
        return self._r if dtype is None else self._r.astype(dtype)

    def __getitem__(self, idx):
        return ChLike(self._r[idx])

    def __len__(self):
        return len(self._r)

    def dot(self, other):
        return ChLike(self._r.dot(np.asarray(other)))

    def __repr__(self):
        return f"ChLike(shape={self._r.shape})"


def official_mano_arrays(model: MANOModel) -> dict:
    """PORT-6. MANOModel -> the dict `ready_arguments(MANO_*.pkl)` returns (reference/mano.md 1).

    ChLike (`.r`): v_template (778, 3), shapedirs (778, 3, 10), posedirs (778, 3, 135), weights
    (778, 16), J (16, 3) = J_regressor @ v_template, betas (10,) zeros, pose (48,) zeros, trans
    (3,) zeros, v_shaped (= v_template), v_posed (= v_template). J_regressor: scipy.sparse
    csc_matrix (16, 778) (`.toarray()`). Plain numpy: kintree_table (2, 16) int64 with the root
    stored as 4294967295, f (1538, 3) uint32, hands_components (45, 45), hands_mean (45,),
    hands_coeffs (1554, 45) zeros (not part of a MANOModel; no layer reads it). bs_style "lbs",
    bs_type "lrotmin".
    """
    import scipy.sparse

    if not isinstance(model, MANOModel):
        raise TypeError(f"model: expected a MANOModel, got {type(model).__name__}")
    parents = np.asarray(model.parents, dtype=np.int64).copy()
    parents[parents < 0] = 4294967295
    kintree = np.stack([parents, np.arange(parents.shape[0], dtype=np.int64)])
    zeros3 = np.zeros(3)
    return {
        "v_template": ChLike(model.v_template),
        "shapedirs": ChLike(model.shapedirs),
        "posedirs": ChLike(model.posedirs),
        "weights": ChLike(model.weights),
        "J_regressor": scipy.sparse.csc_matrix(model.J_regressor),
        "J": ChLike(model.J_regressor @ model.v_template),
        "kintree_table": kintree,
        "f": np.asarray(model.faces, dtype=np.uint32),
        "hands_components": np.array(model.hands_components),
        "hands_mean": np.array(model.hands_mean),
        "hands_coeffs": np.zeros((1554, 45)),
        "betas": ChLike(np.zeros(model.shapedirs.shape[-1])),
        "pose": ChLike(np.zeros(3 * parents.shape[0])),
        "trans": ChLike(zeros3),
        "v_shaped": ChLike(model.v_template),
        "v_posed": ChLike(model.v_template),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


def write_smplx_pkl(model: MANOModel, directory) -> str:
    """PORT-12. Write `model` as `<directory>/MANO_RIGHT.pkl` (or `MANO_LEFT.pkl` for a left model):
    the MANO pkl keys with plain numpy arrays (no chumpy), which `smplx.MANO(model_path=that path,
    is_rhand=...)` reads. kintree_table stores the root's parent as 4294967295. Returns the path.
    """
    import os
    import pickle

    if not isinstance(model, MANOModel):
        raise TypeError(f"model: expected a MANOModel, got {type(model).__name__}")
    arrays = {
        "v_template": model.v_template,
        "shapedirs": model.shapedirs,
        "posedirs": model.posedirs,
        "J_regressor": model.J_regressor,
        "weights": model.weights,
        "f": model.faces,
        "kintree_table": np.stack([np.where(model.parents < 0, 4294967295, model.parents), np.arange(16)]),
        "hands_components": model.hands_components,
        "hands_mean": model.hands_mean,
    }
    path = os.path.join(os.fspath(directory), f"MANO_{model.side.upper()}.pkl")
    with open(path, "wb") as fh:
        pickle.dump({k: np.array(v) for k, v in arrays.items()}, fh)
    return path


# ------------------------------------------------------------------------------ model backend
@contextlib.contextmanager
def default_dtype(dtype):
    """torch's default dtype set to `dtype` (float32 for dtypes torch cannot make the default,
    e.g. bfloat16) inside the block: tensors a module builds from Python or numpy values
    (`torch.Tensor(array)`, `nn.Linear`) are then made in the run's precision instead of being
    rounded to float32 first (the official MANO layers' `th_*` buffers are made that way)."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(dtype if dtype in (torch.float32, torch.float64) else torch.float32)
    try:
        yield
    finally:
        torch.set_default_dtype(old)


def _tokens(B, T):  # (HW, B*T, C) sequence-first -> (B, T, HW, C)
    return lambda a: a.transpose(1, 0, 2).reshape(B, T, a.shape[0], a.shape[2])


def _squeeze_query(a):  # DETR decoder stack (L, 1, N, C) or (L, N, 1, C) -> (L, N, C)
    if a.ndim == 4 and a.shape[1] == 1:
        return a[:, 0]
    if a.ndim == 4 and a.shape[2] == 1:
        return a[:, :, 0]
    return a


def _mapping(cfg, B, T):
    """PORT-7: submodule (official name) -> (oracle intermediate, converter to the oracle's shape)."""
    c, r, J = cfg.channels, cfg.roi_res, cfg.num_joints
    m = {"position_embedding": ("spatial_pos", lambda a: a[0].reshape(c, r * r).T)}
    for i in range(cfg.spatial_layers):
        m[f"hand_transformer.encoder.layers.{i}"] = (f"spatial_encoder.{i}", _tokens(B, T))
    m["hand_transformer.decoder"] = ("spatial_decoder", lambda a: _squeeze_query(a).reshape(-1, B, T, c))
    m["hand_hm_embed"] = ("heatmap_logits", lambda a: a.transpose(1, 2, 0).reshape(B, T, J, r, r))
    m["hand_hm_layer.softmax"] = ("heatmaps", lambda a: a.reshape(B, T, J, r, r))
    m["temporal_position_embedding"] = ("temporal_pos", lambda a: a[0].T)
    for i in range(cfg.temporal_layers):
        m[f"temporal_hand_transformer_encoder.layers.{i}"] = (f"temporal_encoder.{i}", lambda a: a.transpose(1, 0, 2))
    m["temporal_hand_transformer_decoder"] = ("shape_feature", lambda a: _squeeze_query(a)[-1].reshape(B, c))
    m["mano_branch.mano_base_layer"] = ("pose_features", lambda a: a.reshape(B, T, -1))
    for mod, key in (("pose_reg", "pose6d"), ("fw_dynamic_pose_reg", "d_fw"), ("bw_dynamic_pose_reg", "d_bw")):
        m[f"mano_branch.{mod}"] = (key, lambda a: a.reshape(B, T, 96))
    m["mano_branch.confidence_reg"] = ("confidence_logits", lambda a: a.reshape(B, T))
    return m


# the oracle's intermediates in pipeline order (model.md MODEL-3..11); used to order the result
_ORDER = (
    "spatial_pos",
    "spatial_encoder",
    "spatial_decoder",
    "heatmap_logits",
    "heatmaps",
    "temporal_pos",
    "temporal_encoder",
    "shape_feature",
    "pose_input",
    "pose_features",
    "pose6d",
    "d_fw",
    "d_bw",
    "confidence_logits",
    "confidences",
    "fused_pose6d",
)


def intermediate_hooks(config, B, T) -> dict:
    """PORT-7. {official submodule name: oracle intermediate name} for a config and batch (the
    table of spec/porting.md; `pose_input` is mano_branch's first input, `confidences` the eval
    output, `fused_pose6d` is never captured)."""
    return {mod: key for mod, (key, _) in _mapping(config, B, T).items()}


def _models(mano):
    if isinstance(mano, MANOModel):
        return {mano.side: mano}
    if hasattr(mano, "items") and all(isinstance(v, MANOModel) for v in mano.values()):
        return dict(mano)
    raise TypeError(
        f"mano: expected a MANOModel or {{'right': MANOModel, 'left': MANOModel}}, got {type(mano).__name__}"
    )


class ModelBackend:
    """PORT-8. A checker backend exposing `model.forward` (the oracle's signature) on top of a
    torch DeformerNet built by `build(config, mano_models) -> torch.nn.Module`."""

    def __init__(self, build, dtype, allow_missing=("base_net.",)):
        if not callable(build):
            raise TypeError(f"build: expected a callable (config, mano) -> torch.nn.Module, got {type(build).__name__}")
        self.build, self.dtype, self.allow_missing = build, _check_dtype(dtype), tuple(allow_missing)
        self.__name__ = f"model_backend({getattr(build, '__qualname__', type(build).__name__)})"
        self.model = types.SimpleNamespace(forward=self.forward)

    def set_profile(self, profile):
        """PORT-3: the checker's hook; the profile picks the torch dtype (PROFILE_DTYPES)."""
        if profile not in PROFILE_DTYPES:
            raise ValueError(f"profile: expected one of {sorted(PROFILE_DTYPES)}, got {profile!r}")
        self.dtype = PROFILE_DTYPES[profile]

    def forward(
        self, features, params, config, mano, *, side=None, roots3d=None, mode="eval", return_intermediates=False
    ) -> dict:
        """model.forward's signature (spec/model.md): features (B, T, C, H, W) -> the oracle's dict."""
        if mode not in ("eval", "train"):
            raise ValueError(f"mode: expected 'eval' or 'train', got {mode!r}")
        feats = np.asarray(features)
        B, T = feats.shape[:2]
        models = _models(mano)
        side = np.full((B, T), 0 if "right" in models else 1) if side is None else np.asarray(side)
        if mode == "eval":  # the official DynamicFusionModule takes the eval path iff roots3d is given
            roots3d = np.zeros((B, T, 3)) if roots3d is None else roots3d
        else:
            roots3d = None
        with default_dtype(self.dtype):
            net = self.build(config, models)
        load_state_dict(net, params, self.dtype, allow_missing=self.allow_missing)
        net.eval()
        hooks = _mapping(config, B, T)
        with torch.no_grad(), capture(net, list(hooks), inputs=["mano_branch"], strict=False) as got:
            res = net.net_forward(
                to_torch(feats, self.dtype),
                None,
                mano_side=to_torch(side, torch.long),
                roots3d=None if roots3d is None else to_torch(roots3d, self.dtype),
            )
        joints2d, preds = res[0], res[1]
        preds = preds[-1] if isinstance(preds, (list, tuple)) else preds
        out = {"joints2d": to_numpy(joints2d).reshape(B, T, -1, 2)}
        for k, v in preds.items():
            a = to_numpy(v)
            per_frame = mode == "train" and not k.startswith(("t_", "expanded_")) and a.ndim and a.shape[0] == B * T
            out[k] = a.reshape((B, T) + a.shape[1:]) if per_frame else a
        if return_intermediates:
            out["intermediates"] = self._intermediates(got, hooks, out, B, T)
        return out

    @staticmethod
    def _intermediates(got, hooks, out, B, T):
        inter = {}
        for mod, (key, conv) in hooks.items():
            calls = got.get(mod, [])
            if len(calls) != 1:
                continue  # absent or called more than once: not provided (the checker skips it)
            a = calls[0][0] if isinstance(calls[0], tuple) else calls[0]
            try:
                inter[key] = conv(a)
            except (ValueError, IndexError):
                inter[key] = a  # a layout the mapping does not know: the checker reports the shape
        pin = got.inputs.get("mano_branch", [])
        if len(pin) == 1 and pin[0] is not None:
            inter["pose_input"] = pin[0].reshape(B, T, -1)
        if "confidences" in out and out["confidences"].shape == (B, T):
            inter["confidences"] = out["confidences"]
        rank = {k: i for i, k in enumerate(_ORDER)}

        def order(kv):
            stem, _, idx = kv[0].partition(".")
            return rank.get(stem, len(rank)), int(idx) if idx.isdigit() else -1

        return dict(sorted(inter.items(), key=order))


def model_backend(build, dtype=torch.float32, *, allow_missing=("base_net.",)) -> ModelBackend:
    """PORT-8. A backend for the model/* cases: `deformer-ref check mypkg.backend:BACKEND`.

    build(config: DeformerConfig, mano: {"right"/"left": MANOModel}) -> torch.nn.Module with the
    official DeformerNet attribute names and `net_forward(rois (B, T, C, H, W), bbox_hand=None, *,
    mano_side (B, T) long, roots3d (B, T, 3) or None)` returning (joints2d (B*T, 21, 2),
    [pred_mano_results dict], gt) like the official net_forward minus the backbone. roots3d None
    selects the official training outputs (mode="train"). `build` may raise NotImplementedError
    for a variant it lacks (the case is skipped); it runs with torch's default dtype set to the
    run's dtype (`default_dtype`). dtype: the default precision; the checker's profile overrides
    it through `set_profile`. allow_missing: parameter prefixes the golden params do not hold
    (the backbone).
    """
    return ModelBackend(build, dtype, allow_missing)

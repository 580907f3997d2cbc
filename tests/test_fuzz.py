"""Fuzz every public function (spec/inputs.md INPUT-1..INPUT-11).

Each public callable of every component's __all__ has a recipe: valid keyword arguments, and for
each argument its kind. Hypothesis mutates one argument at a time (dtype, values, shape, type)
and the call must end in
  - a result (for value-preserving mutations: the same result as the float64 call), or
  - a ValueError / TypeError whose message names one of the function's arguments,
never another exception (IndexError, ZeroDivisionError, AxisError is a ValueError but must
still name the argument, LinAlgError, KeyError, AttributeError, ...). Complex, object, string,
bool-for-float and None-for-required inputs must be refused, never silently converted.
"""

import inspect
import os
import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import deformer_ref
from deformer_ref import (
    mano,
    model,
    params,
    rotation,
)
from deformer_ref.golden.cases.builders import layer_params, mha_params, stack_params

# objects of __all__ that are data or types without a call contract of their own
EXEMPT = {
    "mano.MANOOutput",
    "mano.MANOLoadError",
    "mano.PRESETS",
    "mano.TIPS",
    "mano.MANOPTH21_FROM_MANO",
    "mano.MANO_PARENTS",
    "losses.MANO_LOSS_LAMBDAS",
    "losses.DYNAMIC_LOSS_LAMBDAS",
    "metrics.JOINT_ORDERS",
    "params.IGNORED_PREFIXES",
}

R = np.random.default_rng(2024)
MODEL_R = mano.synthetic("right", 0)
MODEL_L = mano.synthetic("left", 0)
TINY = model.DeformerConfig.tiny()
TINY_PARAMS = params.init_params(TINY, seed=1)
TINY_FULL = params.init_params(TINY, seed=1, backbone=True)
NARROW_FPN = params.init_backbone(np.random.default_rng(3), params.backbone_shapes(1, 4, (1, 1, 1, 1)))
BLOCK = {
    k[len("layer1.0.0.") :]: v
    for k, v in params.init_backbone(np.random.default_rng(4), params.backbone_shapes(2, 4, (1, 1, 1, 1))).items()
    if k.startswith("layer1.0.0.")
}


def n(*shape, scale=1.0):
    return R.normal(scale=scale, size=shape)


def gru_params(i, h, layers=1, bi=False):
    p = {}
    for k in range(layers):
        for sfx in [""] + (["_reverse"] if bi else []):
            ins = i if k == 0 else h * (2 if bi else 1)
            p.update(
                {
                    f"weight_ih_l{k}{sfx}": n(3 * h, ins, scale=0.3),
                    f"weight_hh_l{k}{sfx}": n(3 * h, h, scale=0.3),
                    f"bias_ih_l{k}{sfx}": n(3 * h, scale=0.1),
                    f"bias_hh_l{k}{sfx}": n(3 * h, scale=0.1),
                }
            )
    return p


def pool_params(f, layers=2):
    p = {}
    for i in range(layers):
        o = 1 if i == layers - 1 else f
        p[f"attention.{3 * i}.weight"], p[f"attention.{3 * i}.bias"] = n(o, f, scale=0.3), n(o, scale=0.1)
    return p


def disc_params(h=6):
    p = {f"gru.{k}": v for k, v in gru_params(46, h, 2).items()}
    p.update({f"attention.{k}": v for k, v in pool_params(h, 3).items()})
    p["fc.weight"], p["fc.bias"] = n(1, h), n(1)
    return p


def loss_dicts(B=2, T=3):
    def d(prefix=""):
        return {
            f"{prefix}verts3d": n(B * T, 778, 3, scale=0.05),
            f"{prefix}joints3d": n(B * T, 21, 3, scale=0.05),
            f"{prefix}mano_pose": rotation.axis_angle_to_matrix(n(B * T, 16, 3)),
        }

    pred = {
        **d(),
        **d("fw_"),
        **d("bw_"),
        "mano_shape": n(B * T, 10),
        "t_verts3d": n(B, 778, 3, scale=0.05),
        "t_joints3d": n(B, 21, 3, scale=0.05),
        "t_mano_pose": rotation.axis_angle_to_matrix(n(B, 16, 3)),
    }
    return pred, {**d(), "mano_shape": n(B * T, 10)}


# A = float array, M = attention mask (bool or float), V = bool mask, I = integer array,
# P = params dict, S = other (scalars, flags, strings, objects): mutated by type only
def recipes(tmp):
    lp, dp = layer_params(R, 8, 12), layer_params(R, 8, 12, decoder=True)
    pred_seq, gt_seq = loss_dicts()
    npz = tmp / "m.npz"
    mano.save_npz(MODEL_R, npz)
    pfile = tmp / "p.npz"
    params.save_params(TINY_PARAMS, pfile)
    ma = MODEL_R.arrays()
    return {
        "nn.linear": dict(x=("A", n(2, 3)), weight=("A", n(4, 3)), bias=("A", n(4))),
        "nn.layer_norm": dict(x=("A", n(2, 5)), weight=("A", n(5)), bias=("A", n(5)), eps=("S", 1e-5)),
        "nn.relu": dict(x=("A", n(3, 4))),
        "nn.leaky_relu": dict(x=("A", n(3, 4)), negative_slope=("S", 0.1)),
        "nn.softmax": dict(x=("A", n(3, 4)), axis=("S", -1)),
        "nn.mlp": dict(
            x=("A", n(2, 3)),
            params=(
                "P",
                {"layers.0.weight": n(4, 3), "layers.0.bias": n(4), "layers.1.weight": n(2, 4), "layers.1.bias": n(2)},
            ),
            num_layers=("S", 2),
            activation=("S", "relu"),
        ),
        "nn.scope": dict(params=("P", {"a.b": n(2), "a.c": n(3)}), prefix=("S", "a")),
        "attention.scaled_dot_product_attention": dict(
            q=("A", n(2, 3, 4)), k=("A", n(2, 5, 4)), v=("A", n(2, 5, 6)), mask=("M", R.random((3, 5)) < 0.3)
        ),
        "attention.multi_head_attention": dict(
            query=("A", n(2, 3, 8)),
            key=("A", n(2, 5, 8)),
            value=("A", n(2, 5, 8)),
            params=("P", mha_params(R, 8)),
            num_heads=("S", 2),
            key_padding_mask=("M", np.array([[False] * 4 + [True]] * 2)),
            attn_mask=("M", n(3, 5)),
            need_weights=("S", True),
        ),
        "transformer.encoder_layer": dict(
            src=("A", n(2, 4, 8)),
            params=("P", lp),
            num_heads=("S", 2),
            pos=("A", n(4, 8)),
            key_padding_mask=("M", np.zeros((2, 4), bool)),
            normalize_before=("S", False),
        ),
        "transformer.decoder_layer": dict(
            tgt=("A", n(2, 1, 8)),
            memory=("A", n(2, 4, 8)),
            params=("P", dp),
            num_heads=("S", 2),
            pos=("A", n(4, 8)),
            query_pos=("A", n(1, 8)),
            memory_key_padding_mask=("M", np.zeros((2, 4), bool)),
            normalize_before=("S", True),
        ),
        "transformer.encoder": dict(
            src=("A", n(2, 4, 8)),
            params=("P", stack_params(R, 8, 12, 2, norm=False)),
            num_layers=("S", 2),
            num_heads=("S", 2),
            pos=("A", n(4, 8)),
            key_padding_mask=("M", np.zeros((2, 4), bool)),
            normalize_before=("S", False),
        ),
        "transformer.decoder": dict(
            tgt=("A", n(2, 1, 8)),
            memory=("A", n(2, 4, 8)),
            params=("P", stack_params(R, 8, 12, 2, decoder=True)),
            num_layers=("S", 2),
            num_heads=("S", 2),
            pos=("A", n(4, 8)),
            query_pos=("A", n(1, 8)),
            memory_key_padding_mask=("M", np.zeros((2, 4), bool)),
            normalize_before=("S", False),
            return_intermediate=("S", True),
        ),
        "posenc.sine_2d": dict(
            height=("S", 3),
            width=("S", 4),
            num_pos_feats=("S", 6),
            temperature=("S", 100.0),
            normalize=("S", True),
            scale=("S", 6.28),
            eps=("S", 1e-6),
        ),
        "posenc.sine_1d": dict(
            length=("S", 5),
            num_pos_feats=("S", 8),
            temperature=("S", 100.0),
            normalize=("S", False),
            scale=("S", 1.0),
            eps=("S", 0.0),
        ),
        "heatmap.spatial_soft_argmax": dict(logits=("A", n(2, 3, 4, 5)), betas=("A", 1 + n(3, 1, scale=0.1))),
        "rotation.axis_angle_to_matrix": dict(aa=("A", n(4, 3)), compat=("S", "manopth")),
        "rotation.matrix_to_axis_angle": dict(R=("A", rotation.axis_angle_to_matrix(n(4, 3))), compat=("S", None)),
        "rotation.rot6d_to_matrix": dict(x=("A", n(4, 6))),
        "rotation.matrix_to_rot6d": dict(R=("A", rotation.axis_angle_to_matrix(n(4, 3)))),
        "rotation.axis_angle_to_quaternion": dict(aa=("A", n(4, 3))),
        "rotation.quaternion_to_matrix": dict(q=("A", n(4, 4))),
        "rotation.matrix_to_quaternion": dict(R=("A", rotation.axis_angle_to_matrix(n(4, 3)))),
        "rotation.quaternion_to_axis_angle": dict(q=("A", n(4, 4))),
        "mano.MANOModel": {
            **{k: ("A" if k not in ("parents", "faces") else "I", v) for k, v in ma.items()},
            "side": ("S", "right"),
        },
        "mano.load": dict(path=("S", str(npz)), side=("S", "right")),
        "mano.save_npz": dict(model=("S", MODEL_R), path=("S", str(tmp / "out.npz"))),
        "mano.synthetic": dict(side=("S", "left"), seed=("S", 3)),
        "mano.forward": dict(
            model=("S", MODEL_R),
            pose=("A", n(2, 48, scale=0.3)),
            betas=("A", n(2, 10)),
            trans=("A", n(2, 3)),
            config=("S", mano.MANOConfig()),
        ),
        "mano.MANOConfig": dict(
            pose_space=("S", "pca"),
            ncomps=("S", 12),
            flat_hand_mean=("S", False),
            fix_left_shapedirs=("S", True),
            tips=("S", "ho3d"),
            joint_order=("S", "manopth21"),
            center_idx=("S", 3),
            center_mode=("S", "always"),
            units=("S", "mm"),
            rodrigues=("S", "smplx"),
            coord_change=("A", np.diag([1.0, -1.0, -1.0])),
        ),
        "mano.pca_coefficients": dict(
            model=("S", MODEL_R), hand_pose=("A", n(2, 45)), ncomps=("S", 10), flat_hand_mean=("S", False)
        ),
        "mano.mirror_pose": dict(pose=("A", n(2, 48))),
        "fusion.warp_poses": dict(theta=("A", n(2, 3, 5)), d_fw=("A", n(2, 3, 5)), d_bw=("A", n(2, 3, 5))),
        "fusion.fusion_weights": dict(confidences=("A", n(2, 3))),
        "fusion.fuse": dict(warped=("A", n(2, 3, 3, 5)), confidences=("A", n(2, 3))),
        "fusion.fuse_center": dict(
            theta=("A", n(2, 3, 5)), d_fw=("A", n(2, 3, 5)), d_bw=("A", n(2, 3, 5)), confidences=("A", n(2, 3))
        ),
        "losses.max_mse": dict(pred=("A", n(2, 6, 3)), target=("A", n(2, 6, 3)), reduction=("S", "none")),
        "losses.max_mse_weights": dict(pred=("A", n(2, 6, 3)), target=("A", n(2, 6, 3))),
        "losses.mse": dict(pred=("A", n(2, 6, 3)), target=("A", n(2, 6, 3))),
        "losses.joint2d_loss": dict(pred=("A", n(2, 21, 2)), gt=("A", n(2, 21, 2)), weight=("S", 100.0)),
        "losses.lsgan_generator_loss": dict(d_fake=("A", n(4, 1)), weight=("S", 10.0)),
        "losses.lsgan_discriminator_loss": dict(d_real=("A", n(4, 1)), d_fake=("A", n(5, 1))),
        "losses.smooth_loss": dict(theta=("A", n(2, 5, 4)), lambda_vel=("S", 1.0), lambda_acc=("S", 0.5)),
        "losses.mano_loss": dict(
            pred=("S", pred_seq), gt=("S", gt_seq), lambdas=("S", {"regulshape": 1.0}), loss_base=("S", "maxmse")
        ),
        "losses.dynamic_mano_loss": dict(
            pred=("S", pred_seq),
            gt=("S", gt_seq),
            batch=("S", 2),
            T=("S", 3),
            lambdas=("S", None),
            loss_base=("S", "mse"),
            temporal_constrained=("S", True),
        ),
        "discriminator.gru": dict(
            x=("A", n(2, 4, 3)),
            params=("P", gru_params(3, 5, 2, True)),
            num_layers=("S", 2),
            bidirectional=("S", True),
            h0=("A", n(4, 2, 5)),
        ),
        "discriminator.attention_pool": dict(h=("A", n(2, 4, 6)), params=("P", pool_params(6)), num_layers=("S", 2)),
        "discriminator.motion_discriminator": dict(
            motion=("A", n(2, 4, 46)),
            params=("P", disc_params()),
            num_layers=("S", 2),
            bidirectional=("S", False),
            feature_pool=("S", "attention"),
            attention_layers=("S", 3),
        ),
        "metrics.procrustes_align": dict(
            pred=("A", n(2, 7, 3)), gt=("A", n(2, 7, 3)), scale=("S", True), allow_reflection=("S", False)
        ),
        "metrics.mpjpe": dict(pred=("A", n(2, 7, 3)), gt=("A", n(2, 7, 3))),
        "metrics.pa_mpjpe": dict(pred=("A", n(2, 7, 3)), gt=("A", n(2, 7, 3))),
        "metrics.root_aligned_mpjpe": dict(pred=("A", n(2, 7, 3)), gt=("A", n(2, 7, 3)), root=("S", 2)),
        "metrics.pck_auc": dict(
            pred=("A", n(5, 4, 3, scale=0.02)),
            gt=("A", n(5, 4, 3, scale=0.02)),
            thresholds=("A", np.linspace(0, 0.05, 11)),
            visible=("V", R.random((5, 4)) < 0.8),
        ),
        "metrics.f_score": dict(
            pred_verts=("A", n(30, 3, scale=0.05)), gt_verts=("A", n(20, 3, scale=0.05)), threshold=("S", 0.01)
        ),
        "metrics.accel_error": dict(
            pred=("A", n(6, 4, 3)), gt=("A", n(6, 4, 3)), visible=("V", np.array([True, True, False, True, True, True]))
        ),
        "metrics.reorder_joints": dict(joints=("A", n(2, 21, 3)), src=("S", "ho3d"), dst=("S", "manopth21")),
        "params.param_shapes": dict(config=("S", TINY)),
        "params.init_params": dict(config=("S", TINY), seed=("S", 2)),
        "params.load_params": dict(path=("S", str(pfile)), config=("S", TINY)),
        "params.save_params": dict(params=("P", {"a": n(2, 3), "b.c": n(4)}), path=("S", str(tmp / "sp.bin"))),
        "params.from_state_dict": dict(
            state_dict=("P", {f"module.{k}": v for k, v in TINY_PARAMS.items()}), config=("S", TINY)
        ),
        "model.DeformerConfig": dict(
            channels=("S", 16),
            roi_res=("S", 2),
            num_joints=("S", 21),
            num_heads=("S", 2),
            spatial_layers=("S", 1),
            temporal_layers=("S", 1),
            dim_feedforward=("S", 8),
            mano_neurons=("S", (8,)),
            mano_preset=("S", "deformer_ho3d"),
            fusion=("S", "all"),
            temporal_heads=("S", 4),
        ),
        "model.forward": dict(
            features=("A", n(1, 2, 16, 4, 4)),
            params=("P", TINY_PARAMS),
            config=("S", TINY),
            mano=("S", {"right": MODEL_R, "left": MODEL_L}),
            side=("I", np.array([[1, 1]])),
            roots3d=("A", n(1, 2, 3, scale=0.1)),
            mode=("S", "train"),
            return_intermediates=("S", False),
        ),
        "model.decode_pose6d": dict(pose6d=("A", n(2, 96))),
        "model.forward_images": dict(
            images=("A", n(1, 2, 3, 16, 12)),
            boxes=("A", np.array([[[1.0, 2, 11, 14], [-3, -1, 9, 8]]])),
            params=("P", TINY_FULL),
            config=("S", TINY),
            mano=("S", MODEL_R),
            side=("I", np.array([[0, 0]])),
            roots3d=("A", n(1, 2, 3, scale=0.1)),
            mode=("S", "eval"),
            return_intermediates=("S", True),
        ),
        "roi.roi_align": dict(
            features=("A", n(2, 3, 7, 9)),
            boxes=("A", np.array([[0, 1.0, 1.5, 6, 5], [1, -3, -2, 4, 3], [0, 3, 3, 3, 3], [1, 6, 5, 2, 1]])),
            output_size=("S", (2, 3)),
            spatial_scale=("S", 0.5),
            sampling_ratio=("S", -1),
            aligned=("S", False),
        ),
        "backbone.conv2d": dict(
            x=("A", n(1, 2, 5, 6)), weight=("A", n(3, 2, 3, 3)), bias=("A", n(3)), stride=("S", 1), padding=("S", 1)
        ),
        "backbone.batch_norm": dict(
            x=("A", n(2, 3, 4)),
            running_mean=("A", n(3)),
            running_var=("A", 1 + R.uniform(size=3)),
            weight=("A", n(3)),
            bias=("A", n(3)),
            eps=("S", 1e-5),
        ),
        "backbone.max_pool2d": dict(x=("A", n(1, 2, 5, 6)), kernel_size=("S", 3), stride=("S", 2), padding=("S", 1)),
        "backbone.resize_bilinear": dict(x=("A", n(1, 2, 3, 4)), size=("S", (5, 7))),
        "backbone.bottleneck": dict(
            x=("A", n(1, 2, 5, 5)), params=("P", BLOCK), stride=("S", 2), negative_slope=("S", 0.01)
        ),
        "backbone.fpn": dict(images=("A", n(1, 3, 16, 12)), params=("P", NARROW_FPN), negative_slope=("S", 0.01)),
    }


def public_names():
    out = []
    for comp in deformer_ref.COMPONENTS:
        mod = getattr(deformer_ref, comp)
        out += [f"{comp}.{name}" for name in mod.__all__ if f"{comp}.{name}" not in EXEMPT]
    return sorted(out)


def resolve(qual):
    comp, name = qual.split(".")
    return getattr(getattr(deformer_ref, comp), name)


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")
    cwd = os.getcwd()
    os.chdir(tmp)  # mutated relative paths ("abc", "1") of the save functions land here
    try:
        yield recipes(tmp)
    finally:
        os.chdir(cwd)


def test_every_public_function_has_a_recipe(table):
    assert sorted(table) == public_names()
    for qual, recipe in table.items():
        sig = inspect.signature(resolve(qual))
        assert set(recipe) <= set(sig.parameters), qual


# ---- mutations ----------------------------------------------------------------------------------

SAME = "same values"  # a mutation that keeps the values: the result must equal the float64 call's


def array_mutations(kind):
    """(label, must_raise, fn(array) -> new value). must_raise: the call has to be refused."""
    float_like = kind in ("A", "M")
    m = [
        ("list", SAME, lambda a: a.tolist()),
        ("float32", SAME, lambda a: a.astype(np.float32) if a.dtype.kind == "f" else a),
        ("complex", True, lambda a: a.astype(np.complex128) + 0.5j),
        ("object", True, lambda a: a.astype(object)),
        ("str", True, lambda a: a.astype(str)),
        ("numeric str", True, lambda a: "1.0"),
        ("None", None, lambda a: None),
        ("nan", False, lambda a: _poke(a, np.nan)),
        ("inf", False, lambda a: _poke(a, -np.inf)),
        ("huge", False, lambda a: _poke(a, 1e300)),
        ("tiny", False, lambda a: _poke(a, 1e-300)),
        ("empty axis", False, None),
        ("drop dim", False, lambda a: a[0] if a.ndim else a),
        ("add dim", False, lambda a: a[None]),
        ("scalar", False, lambda a: 1.5),
    ]
    if float_like:
        m.append(("bool", kind == "A", lambda a: a != 0 if a.dtype.kind != "b" else a))
    if kind == "M":
        m.append(("int mask", True, lambda a: (a.astype(bool) if a.dtype.kind == "b" else a > 0).astype(np.int64)))
    if kind == "V":
        m.append(("int mask", True, lambda a: a.astype(np.int64)))
    if kind == "A":
        m.append(("int", SAME, lambda a: np.round(a * 4)))
    return m


def _poke(a, value):
    a = np.array(a, dtype=np.float64 if a.dtype.kind in "biu" else a.dtype, copy=True)
    if a.size:
        a.flat[a.size // 2] = value
    return a


SCALARS = [
    None,
    "abc",
    "1",
    1.5,
    -1,
    0,
    7,
    True,
    1 + 2j,
    float("nan"),
    float("inf"),
    np.int64(3),
    np.float64(2.0),
    (0,),
    (2.7,),
    [],
    {},
    object(),
]


def names_an_argument(msg, sig, arg, value):
    words = set(re.findall(r"[A-Za-z_][A-Za-z_0-9]*", msg))
    if arg == "path" and isinstance(value, str) and msg.startswith(value + ":"):
        return True  # file errors name the file (MANO-17)
    return arg in words or bool(words & set(sig.parameters))


def call(fn, kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with np.errstate(all="ignore"):
            return fn(**kwargs)


def same(a, b):
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)) and not isinstance(a, str):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, mano.MANOModel):
        return all(same(v, getattr(b, k)) for k, v in a.arrays().items()) and a.side == b.side
    if a is None or isinstance(a, (str, model.DeformerConfig, mano.MANOConfig)):
        return a == b
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


# FUZZ_EXAMPLES=500 for a deeper local run; the default keeps the file at ~10 s of CPU
FUZZ = settings(
    max_examples=int(os.environ.get("FUZZ_EXAMPLES", "60")),
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@pytest.mark.parametrize("qual", public_names())
@FUZZ
@given(data=st.data())
def test_fuzz(table, qual, data):
    fn, recipe = resolve(qual), table[qual]
    sig = inspect.signature(fn)
    arg = data.draw(st.sampled_from(sorted(recipe)), label="argument")
    kind, value = recipe[arg]
    base = {k: v for k, (_, v) in recipe.items()}
    if kind in ("A", "M", "V", "I"):
        label, must_raise, mut = data.draw(st.sampled_from(array_mutations(kind)), label="mutation")
        arr = np.asarray(value)
        if label == "empty axis":
            if arr.ndim == 0:
                return
            ax = data.draw(st.integers(0, arr.ndim - 1), label="axis")
            new = np.take(arr, np.arange(0), axis=ax)
        elif label in ("float32", "int") and arr.dtype.kind != "f":
            return  # not value-preserving for a bool / integer array
        else:
            new = mut(arr)
        if label == "None":
            must_raise = sig.parameters[arg].default is inspect.Parameter.empty
    else:
        label, must_raise = "scalar", False
        new = data.draw(st.sampled_from(SCALARS), label="value")
        if kind == "P":
            new = data.draw(
                st.sampled_from(
                    [None, 3, "p", [1, 2], {}, {"junk": np.zeros(2)}, {k: v.astype(complex) for k, v in value.items()}]
                ),
                label="params",
            )
    kwargs = {**base, arg: new}
    try:
        out = call(fn, kwargs)
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        assert names_an_argument(msg, sig, arg, new), f"{qual}({arg} <- {label}): message names no argument: {msg!r}"
        assert must_raise is not SAME or label == "int" or label == "float32", (
            f"{qual}({arg} <- {label}): a value-preserving mutation was refused: {msg!r}"
        )
        return
    except Exception as exc:
        pytest.fail(f"{qual}({arg} <- {label}): {type(exc).__name__}: {exc}")
    assert must_raise is not True, f"{qual}({arg} <- {label}): accepted instead of refused"
    if must_raise is SAME and label == "list":
        assert same(call(fn, base), out), f"{qual}({arg} <- list): result differs from the array call"
    if must_raise is SAME and label in ("float32", "int"):
        ref = call(fn, {**base, arg: np.asarray(new, dtype=np.float64)})
        assert same(ref, out), f"{qual}({arg} <- {label}): result differs from the float64 call on the same values"

"""Invariants of mano (spec/mano.md) on the synthetic model pair, INV-21..26 and INV-43..44 in spec/invariants.md."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import strategies as st

from ...mano import MANOConfig
from ..cases.builders import synthetic_model
from ._core import invariant
from ._draw import a64, arrays, close
from ._ref import rodrigues

_PARENTS = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)  # MANO-1 kintree
# MANO-11 fingertip vertices (thumb, index, middle, ring, pinky), written out from the spec table
_TIPS = {
    "manopth": {"right": (745, 317, 444, 556, 673), "left": (745, 317, 445, 556, 673)},
    "smplx": {"right": (744, 320, 443, 554, 671), "left": (744, 320, 443, 554, 671)},
    "ho3d": {"right": (728, 353, 442, 576, 694), "left": (728, 353, 442, 576, 694)},
}
_TIP_SLOTS = {"mano16": (16, 17, 18, 19, 20), "manopth21": (4, 8, 12, 16, 20)}  # MANO-12
_M = 1e-5  # metres: float32 keeps ~1e-7 relative on coordinates of ~0.2 m; bugs move vertices by mm

_sides = st.sampled_from(["right", "left"])
_fingers = arrays((45,), -0.6, 0.6)
_betas = arrays((10,), -2, 2)
_orient = arrays((3,), -3, 3)
_trans = arrays((3,), -0.2, 0.2)


def _fwd(be, model, pose, betas, trans=None, config=MANOConfig()):
    out = be.mano.forward(model, pose, betas, trans, config)
    return a64(out.vertices), a64(out.joints), a64(out.joints16), a64(out.transforms)


@invariant(
    "MANO-8",
    "INV-21",
    "mano_rigid_global_motion",
    ["mano.forward"],
    examples=0.7,
    side=_sides,
    fingers=_fingers,
    betas=_betas,
    g=_orient,
    trans=_trans,
)
def _(be, ctx, side, fingers, betas, g, trans):
    """MANO-8/10: the global orientation rotates everything about the root joint J_0 and trans translates:
    out(g, trans) = (out(0) - J_0) R(g)^T + J_0 + trans for vertices, joints and joints16."""
    model = synthetic_model(side)
    base = _fwd(be, model, np.concatenate([np.zeros(3), fingers]), betas)
    moved = _fwd(be, model, np.concatenate([g, fingers]), betas, trans)
    R, j0 = rodrigues(g), base[2][0]
    for name, a, b in zip(("vertices", "joints", "joints16"), base, moved, strict=False):
        close(b, (a - j0) @ R.T + j0 + trans, ctx.tol(_M), what=name)
    close(moved[3][:, :3, :3], R @ base[3][:, :3, :3], ctx.tol(1e-5), what="transforms' rotations")


@invariant(
    "MANO-8",
    "INV-22",
    "mano_bone_lengths_pose_invariant",
    ["mano.forward"],
    examples=0.7,
    side=_sides,
    fingers=_fingers,
    betas=_betas,
    g=_orient,
)
def _(be, ctx, side, fingers, betas, g):
    """MANO-5/7/8: joints16 are the rest joints J(beta) moved by rigid bone transforms, so every bone length
    |J_k - J_parent(k)| is the rest one for any pose; transforms are [R | joints16] with R a rotation;
    a batch of poses (betas broadcast) gives each pose's result."""
    model = synthetic_model(side)
    rest = _fwd(be, model, np.zeros(48), betas)[2]
    _, _, j16, G = _fwd(be, model, np.concatenate([g, fingers]), betas)
    k = np.arange(1, 16)
    par = np.array(_PARENTS)[1:]
    close(
        np.linalg.norm(j16[k] - j16[par], axis=-1),
        np.linalg.norm(rest[k] - rest[par], axis=-1),
        ctx.tol(_M),
        what="bone lengths",
    )
    close(G[:, :3, 3], j16, ctx.tol(_M), what="transforms' translations vs joints16")
    close(
        G[:, :3, :3] @ np.swapaxes(G[:, :3, :3], -1, -2),
        np.broadcast_to(np.eye(3), (16, 3, 3)),
        ctx.tol(1e-5),
        what="transforms' rotations orthonormal",
    )
    both = np.stack([np.zeros(48), np.concatenate([g, fingers])])  # a batch is its poses one at a time
    vb, jb, j16b, _ = _fwd(be, model, both, betas)
    close(j16b[1], j16, ctx.tol(_M), what="batched joints16 vs one pose")
    close(j16b[0], rest, ctx.tol(_M), what="batched rest joints16 vs one pose")


@invariant(
    "MANO-7",
    "INV-23",
    "mano_rest_pose_and_linear_shape",
    ["mano.forward"],
    examples=0.7,
    side=_sides,
    fingers=_fingers,
    b1=_betas,
    b2=_betas,
    lam=st.sampled_from([0.25, 0.5, 2.0, -1.0]),
)
def _(be, ctx, side, fingers, b1, b2, lam):
    """MANO-5/7/8: at the zero pose (flat hand) v = v_template + shapedirs beta and joints16 = J_regressor v;
    betas None is zeros;
    for any fixed pose vertices and joints are affine in beta: f(b1 + l (b2 - b1)) = f(b1) + l (f(b2) - f(b1))."""
    model = synthetic_model(side)
    v, _, j16, _ = _fwd(be, model, np.zeros(48), b1)
    vs = model.v_template + model.shapedirs @ b1
    close(v, vs, ctx.tol(_M), what="rest vertices vs v_template + shapedirs beta")
    close(j16, model.J_regressor @ vs, ctx.tol(_M), what="rest joints16 vs J_regressor v_shaped")
    pose = np.concatenate([np.zeros(3), fingers])
    f1, f2, fm = (_fwd(be, model, pose, b) for b in (b1, b2, b1 + lam * (b2 - b1)))
    close(
        _fwd(be, model, pose, None)[0],
        _fwd(be, model, pose, np.zeros(10))[0],
        ctx.tol(1e-7),
        what="betas None vs zeros",
    )
    for i, name in enumerate(("vertices", "joints", "joints16")):
        close(fm[i], f1[i] + lam * (f2[i] - f1[i]), ctx.tol(3 * _M), what=f"{name} affine in beta")


def mirrored_left(right):
    """The exact mirror (x -> -x) of a right model, posedirs included: vec(M (R - I) M) has signs m_a m_b."""
    m = np.array([-1.0, 1.0, 1.0])
    sign = (m[None, :, None, None] * (m[:, None] * m[None, :])[None, None]).reshape(1, 3, 1, 9)
    posedirs = (right.posedirs.reshape(778, 3, 15, 9) * sign).reshape(778, 3, 135)
    return dataclasses.replace(synthetic_model("left"), posedirs=posedirs)


_MIRROR = np.array([-1.0, 1.0, 1.0])


@invariant(
    "MANO-16",
    "INV-24",
    "mano_left_right_mirror",
    ["mano.forward"],
    examples=0.7,
    fingers=_fingers,
    betas=_betas,
    g=_orient,
    trans=_trans,
    flat=st.booleans(),
)
def _(be, ctx, fingers, betas, g, trans, flat):
    """MANO-4/9/16: the synthetic left model mirrors the right in x, so with mirror_pose (negate y, z of
    each axis-angle) left(mirror(pose), beta, M trans) = M right(pose, beta, trans), M = diag(-1, 1, 1):
    exactly for the shipped pair when the fingers are unrotated (its posedirs are not mirrored), and for
    any pose when the left posedirs are mirrored too. Default fix_left_shapedirs=False keeps this."""
    cfg = MANOConfig(tips=None, joint_order="mano16", flat_hand_mean=flat)
    right = synthetic_model("right")
    mp = np.tile([1.0, -1.0, -1.0], 16)
    zero_fingers = np.concatenate([g, np.zeros(45) if flat else -right.hands_mean])
    for left, pose, what in (
        (synthetic_model("left"), zero_fingers, "shipped pair, unrotated fingers"),
        (mirrored_left(right), np.concatenate([g, fingers]), "mirrored posedirs, any pose"),
    ):
        r = _fwd(be, right, pose, betas, trans, cfg)
        lft = _fwd(be, left, pose * mp, betas, trans * _MIRROR, cfg)
        close(lft[0], r[0] * _MIRROR, ctx.tol(_M), what=f"{what}: left vertices vs mirrored right")
        close(lft[2], r[2] * _MIRROR, ctx.tol(_M), what=f"{what}: left joints16 vs mirrored right")


@invariant(
    "MANO-6",
    "INV-25",
    "mano_pca_is_a_linear_finger_basis",
    ["mano.forward"],
    examples=0.7,
    side=_sides,
    g=_orient,
    data=st.data(),
    flat=st.booleans(),
    betas=_betas,
)
def _(be, ctx, side, g, data, flat, betas):
    """MANO-6: pca pose (g, c) with k components is the axis-angle pose (g, c @ hands_components[:k]),
    hands_mean added after the basis in both (unless flat_hand_mean); the rotmat pose of the resulting
    rotations (mean included, used as given) is the same hand."""
    k = data.draw(st.sampled_from([1, 6, 10, 45]), label="ncomps")
    c = data.draw(arrays((k,), -1.5, 1.5), label="coefficients")
    model = synthetic_model(side)
    pca = MANOConfig(pose_space="pca", ncomps=k, flat_hand_mean=flat)
    aa = dataclasses.replace(pca, pose_space="axis_angle")
    a = _fwd(be, model, np.concatenate([g, c]), betas, None, pca)
    b = _fwd(be, model, np.concatenate([g, c @ model.hands_components[:k]]), betas, None, aa)
    for i, name in enumerate(("vertices", "joints", "joints16")):
        close(a[i], b[i], ctx.tol(_M), what=f"{name}: pca vs axis-angle")
    hand = c @ model.hands_components[:k] + (0.0 if flat else model.hands_mean)
    rot = rodrigues(np.concatenate([g, hand]).reshape(16, 3))
    r = _fwd(be, model, rot, betas, None, dataclasses.replace(pca, pose_space="rotmat"))
    for i, name in enumerate(("vertices", "joints", "joints16")):
        close(r[i], b[i], ctx.tol(_M), what=f"{name}: rotmat (used as given, no mean) vs axis-angle")


@invariant(
    "MANO-11",
    "INV-26",
    "mano_fingertips_are_documented_vertices",
    ["mano.forward"],
    examples=0.7,
    side=_sides,
    fingers=_fingers,
    betas=_betas,
    g=_orient,
    trans=_trans,
    tips=st.sampled_from(sorted(_TIPS)),
    order=st.sampled_from(sorted(_TIP_SLOTS)),
)
def _(be, ctx, side, fingers, betas, g, trans, tips, order):
    """MANO-11/12: the fingertip joints are copies of the spec's vertex ids, in the slots of the joint order;
    the other joints are joints16 (in manopth21 order for 'manopth21')."""
    cfg = MANOConfig(tips=tips, joint_order=order)
    v, j, j16, _ = _fwd(be, synthetic_model(side), np.concatenate([g, fingers]), betas, trans, cfg)
    slots = list(_TIP_SLOTS[order])
    close(j[slots], v[list(_TIPS[tips][side])], ctx.tol(1e-6), what=f"{tips} tips in {order} slots")
    order16 = list(range(16)) if order == "mano16" else [0, 13, 14, 15, 1, 2, 3, 4, 5, 6, 10, 11, 12, 7, 8, 9]
    rest = [s for s in range(21) if s not in slots]
    close(j[rest], j16[order16], ctx.tol(1e-6), what="non-tip joints vs joints16")


@invariant(
    "MANO-7",
    "INV-43",
    "mano_pose_blend_shapes_row_major_r_minus_i",
    ["mano.forward"],
    examples=0.7,
    side=_sides,
    fingers=_fingers,
    betas=_betas,
)
def _(be, ctx, side, fingers, betas):
    """MANO-7/8: with every skinning weight on the root and no global rotation the skinning is the identity,
    so vertices = v_template + shapedirs beta + posedirs vec(R_1 - I, ..., R_15 - I), R_k - I flattened
    row-major (the zero pose adds nothing)."""
    model = synthetic_model(side)
    w = np.zeros_like(model.weights)
    w[:, 0] = 1.0
    rooted = dataclasses.replace(model, weights=w)
    v = _fwd(be, rooted, np.concatenate([np.zeros(3), fingers]), betas)[0]
    R = rodrigues(fingers.reshape(15, 3))
    want = model.v_template + model.shapedirs @ betas + model.posedirs @ (R - np.eye(3)).reshape(135)
    close(v, want, ctx.tol(_M), what="root-skinned vertices vs v_shaped + posedirs vec(R - I)")


@invariant(
    "MANO-10",
    "INV-44",
    "mano_centring_units_and_coord_change",
    ["mano.forward"],
    examples=0.7,
    side=_sides,
    fingers=_fingers,
    betas=_betas,
    trans=_trans,
    data=st.data(),
)
def _(be, ctx, side, fingers, betas, trans, data):
    """MANO-10: center_idx c subtracts joint c when trans is None (manopth mode), but not when a non-zero trans
    is given (then trans is added); center_mode "always" centres, then adds trans; units "mm" multiply
    the metres result by 1000; coord_change M maps every point x to x @ M (last)."""
    from hypothesis import assume

    assume(np.any(trans != 0))
    c = data.draw(st.integers(0, 20), label="center_idx")
    M = data.draw(arrays((3, 3), -1, 1), label="coord_change")
    model, pose = synthetic_model(side), np.concatenate([np.zeros(3), fingers])
    base = _fwd(be, model, pose, betas)[:3]
    root = base[1][c]

    def check(cfg, tr, want, what, tol=ctx.tol(_M)):
        got = _fwd(be, model, pose, betas, tr, cfg)[:3]
        for name, g, w in zip(("vertices", "joints", "joints16"), got, want, strict=True):
            close(g, w, tol, what=f"{what}: {name}")

    check(MANOConfig(center_idx=c), None, [x - root for x in base], f"center_idx={c}, trans None")
    check(MANOConfig(center_idx=c), trans, [x + trans for x in base], f"center_idx={c}, non-zero trans (manopth)")
    check(MANOConfig(center_idx=c, center_mode="always"), trans, [x - root + trans for x in base], "center_mode always")
    check(MANOConfig(units="mm"), trans, [1000 * (x + trans) for x in base], "units mm", tol=1000 * ctx.tol(_M))
    check(MANOConfig(coord_change=M), trans, [(x + trans) @ M for x in base], "coord_change")

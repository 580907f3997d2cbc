"""MANO cross-checks: smplx.MANO on the synthetic model, and a torch re-implementation of the
manopth / Deformer-DexYCB layer semantics."""

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")
smplx = pytest.importorskip("smplx")
from deformer_ref import mano
from deformer_ref.adapters.torch import write_smplx_pkl
from deformer_ref.mano import PRESETS
from tests.crosscheck.torch_ref import quat_rodrigues as _torch_quat_rodrigues


def _rounded(model):
    """The float32-rounded buffers smplx keeps (v_template, shapedirs, posedirs, J_regressor, weights)."""
    a = model.arrays()
    for k in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights"):
        a[k] = a[k].astype(np.float32).astype(np.float64)
    return mano.MANOModel(**a, side=model.side)


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("flat,ncomps", [(False, 6), (True, 12), (False, 45)])
def test_smplx_preset_vs_smplx(tmp_path, side, flat, ncomps):
    model = mano.synthetic(side)
    path = write_smplx_pkl(model, tmp_path)
    assert path.endswith(f"MANO_{side.upper()}.pkl")
    layer = smplx.MANO(
        model_path=path,
        is_rhand=side == "right",
        use_pca=True,
        num_pca_comps=ncomps,
        flat_hand_mean=flat,
        dtype=torch.float64,
    )
    rng = np.random.default_rng(3)
    B = 5
    go, hp = rng.normal(size=(B, 3)), rng.normal(scale=0.5, size=(B, ncomps if ncomps < 45 else 45))
    b, tr = rng.normal(size=(B, 10)), rng.normal(scale=0.1, size=(B, 3))
    with torch.no_grad():
        o = layer(
            global_orient=torch.tensor(go), hand_pose=torch.tensor(hp), betas=torch.tensor(b), transl=torch.tensor(tr)
        )
    space = "pca" if ncomps < 45 else "axis_angle"  # smplx silently turns PCA off at 45 comps
    cfg = dataclasses.replace(PRESETS["smplx"], pose_space=space, ncomps=min(ncomps, 45), flat_hand_mean=flat)
    pose = np.concatenate([go, hp], -1)
    ours = mano.forward(_rounded(model), pose, b, tr, config=cfg)
    assert np.abs(ours.vertices - o.vertices.numpy()).max() <= 1e-13
    assert np.abs(ours.joints - o.joints.numpy()).max() <= 1e-13
    # against the unrounded float64 model: the float32-buffer limit documented in spec/mano.md
    exact = mano.forward(model, pose, b, tr, config=cfg)
    err = np.abs(exact.vertices - o.vertices.numpy()).max()
    assert 1e-10 < err <= 1e-7, err


def _torch_manopth_layer(model, coeffs, betas, trans, ncomps, flat, tips, units_mm, center_idx, return_frames=False):
    """manopth-semantics layer written with torch ops (batch-level trans test, tips, reorder, x1000)."""
    T = lambda a: torch.tensor(np.asarray(a), dtype=coeffs.dtype)
    B = coeffs.shape[0]
    mean = torch.zeros(45, dtype=coeffs.dtype) if flat else T(model.hands_mean)
    hand = coeffs[:, 3 : 3 + ncomps] @ T(model.hands_components[:ncomps]) + mean
    R = _torch_quat_rodrigues(torch.cat([coeffs[:, :3], hand], 1).view(-1, 3)).view(B, 16, 3, 3)
    vs = T(model.v_template) + torch.einsum("vck,bk->bvc", T(model.shapedirs), betas)
    J = torch.einsum("jv,bvc->bjc", T(model.J_regressor), vs)
    vp = vs + torch.einsum(
        "vcp,bp->bvc", T(model.posedirs), (R[:, 1:] - torch.eye(3, dtype=coeffs.dtype)).reshape(B, -1)
    )
    G = [None] * 16
    for k in range(16):
        M = torch.zeros(B, 4, 4, dtype=coeffs.dtype)
        M[:, :3, :3], M[:, 3, 3] = R[:, k], 1
        p = int(model.parents[k])
        M[:, :3, 3] = J[:, k] if p < 0 else J[:, k] - J[:, p]
        G[k] = M if p < 0 else G[p] @ M
    G = torch.stack(G, 1)
    Jh = torch.cat([J, torch.zeros(B, 16, 1, dtype=coeffs.dtype)], 2).unsqueeze(3)
    A = G - torch.cat([torch.zeros(B, 16, 4, 3, dtype=coeffs.dtype), G @ Jh], 3)
    Tv = torch.einsum("vk,bkij->bvij", T(model.weights), A)
    v = (Tv[..., :3, :3] @ vp.unsqueeze(3)).squeeze(3) + Tv[..., :3, 3]
    jt = torch.cat([G[:, :, :3, 3], v[:, list(tips)]], 1)[:, list(mano.MANOPTH21_FROM_MANO)]
    if trans is None or bool(torch.norm(trans) == 0):
        if center_idx is not None:
            c = jt[:, center_idx : center_idx + 1]
            jt, v = jt - c, v - c
    else:
        jt, v = jt + trans.unsqueeze(1), v + trans.unsqueeze(1)
    s = 1000.0 if units_mm else 1.0
    if return_frames:
        j16 = jt[:, list(np.argsort(mano.MANOPTH21_FROM_MANO))[:16]]
        return v * s, jt * s, j16 * s, G
    return v * s, jt * s


@pytest.mark.parametrize("preset", ["manopth", "deformer_dexycb"])
@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("with_trans", [False, True])
def test_manopth_semantics_vs_torch(preset, side, with_trans):
    model = mano.synthetic(side, seed=1)
    cfg = PRESETS[preset]
    rng = np.random.default_rng(5)
    dim = 3 + (cfg.ncomps if cfg.pose_space == "pca" else 45)
    pose, b = rng.normal(scale=0.6, size=(4, dim)), rng.normal(size=(4, 10))
    tr = rng.normal(scale=0.1, size=(4, 3)) if with_trans else None
    ours = mano.forward(model, pose, b, tr, config=cfg)
    tips = mano.TIPS[cfg.tips][side]
    with torch.no_grad():
        tv, tj = _torch_manopth_layer(
            model,
            torch.tensor(pose),
            torch.tensor(b),
            None if tr is None else torch.tensor(tr),
            cfg.ncomps if cfg.pose_space == "pca" else 45,
            cfg.flat_hand_mean,
            tips,
            cfg.units == "mm",
            cfg.center_idx,
        )
    scale = 1000.0 if cfg.units == "mm" else 1.0
    assert np.abs(ours.vertices - tv.numpy()).max() <= 1e-12 * scale
    assert np.abs(ours.joints - tj.numpy()).max() <= 1e-12 * scale


@pytest.mark.parametrize("side", ["right", "left"])
def test_ho3d_preset_vs_torch_with_identity_pca(side):
    m = mano.synthetic(side, seed=2)
    ident = mano.MANOModel(**{**m.arrays(), "hands_components": np.eye(45)}, side=side)
    cfg = PRESETS["deformer_ho3d"]
    pose, b = np.random.default_rng(9).normal(scale=0.6, size=(3, 48)), np.random.default_rng(8).normal(size=(3, 10))
    ours = mano.forward(m, pose, b, config=cfg)
    with torch.no_grad():
        tv, tj = _torch_manopth_layer(
            ident, torch.tensor(pose), torch.tensor(b), None, 45, True, mano.TIPS["ho3d"][side], False, 0
        )
    assert np.abs(ours.vertices - tv.numpy()).max() <= 1e-12
    assert np.abs(ours.joints - tj.numpy()).max() <= 1e-12

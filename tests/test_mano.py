"""mano: MANO-1..MANO-16 (loader security, synthetic model, LBS conventions, invariants)."""

import dataclasses
import pickle

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from deformer_ref import mano
from deformer_ref.mano import PRESETS, MANOConfig, MANOOutput
from tests.mano_pkl import dumps_official, write_official

MODEL = mano.synthetic()
LEFT = mano.synthetic("left")
EXACT = MANOConfig()


def _loop_route(model, aa, betas):
    """Independent route for one sample: per-joint 4x4 chains and a per-vertex skinning loop.

    Returns every intermediate of MANO-7/8: v_shaped, J, pose feature, v_posed, G, A, vertices.
    """
    R = Rotation.from_rotvec(aa.reshape(16, 3)).as_matrix()
    vs = model.v_template + np.einsum("vck,k->vc", model.shapedirs, betas)
    J = model.J_regressor @ vs
    feat = np.concatenate([(R[k] - np.eye(3)).ravel() for k in range(1, 16)])
    vp = vs + np.einsum("vck,k->vc", model.posedirs, feat)
    G = []
    for k in range(16):
        local = np.eye(4)
        local[:3, :3] = R[k]
        local[:3, 3] = J[k] if k == 0 else J[k] - J[model.parents[k]]
        G.append(local if k == 0 else G[model.parents[k]] @ local)
    A = []
    for k in range(16):
        rest = np.eye(4)
        rest[:3, 3] = -J[k]
        A.append(G[k] @ rest)
    verts = np.array([sum(model.weights[v, k] * A[k] for k in range(16)) @ np.append(vp[v], 1.0) for v in range(778)])[
        :, :3
    ]
    return dict(v_shaped=vs, joints=J, feature=feat, v_posed=vp, G=np.array(G), A=np.array(A), vertices=verts, rots=R)


def _loop_forward(model, aa, betas):
    r = _loop_route(model, aa, betas)
    return r["vertices"], r["G"][:, :3, 3]


def test_forward_matches_loop_route(rng):  # MANO-7/8, exact to 1e-12 m
    aa, b = rng.normal(scale=0.7, size=48), rng.normal(size=10)
    cfg = dataclasses.replace(EXACT, tips=None, joint_order="mano16")
    out = mano.forward(MODEL, aa, b, config=cfg)
    v, j = _loop_forward(MODEL, aa, b)
    assert np.abs(out.vertices - v).max() <= 1e-12
    assert np.abs(out.joints - j).max() <= 1e-12
    np.testing.assert_allclose(out.transforms[:, :3, 3], j, atol=1e-12)


def test_each_lbs_step_matches_loop_route(rng):  # MANO-7/8 step by step (the named functions of lbs.py)
    from deformer_ref.mano import lbs

    aa, b = rng.normal(scale=0.7, size=(2, 48)), rng.normal(size=(2, 10))
    ref = [_loop_route(MODEL, aa[i], b[i]) for i in range(2)]
    stack = lambda k: np.stack([r[k] for r in ref])
    rots = stack("rots")
    vs = lbs.shape_blend(MODEL.v_template, MODEL.shapedirs, b)
    np.testing.assert_allclose(vs, stack("v_shaped"), rtol=0, atol=1e-15)
    J = lbs.regress_joints(MODEL.J_regressor, MODEL.v_template, MODEL.shapedirs, b)
    np.testing.assert_allclose(J, stack("joints"), rtol=0, atol=1e-15)
    feat = lbs.pose_feature(rots)
    assert feat.shape == (2, 135)
    np.testing.assert_array_equal(feat, stack("feature"))
    vp = lbs.pose_blend(vs, MODEL.posedirs, feat)
    np.testing.assert_allclose(vp, stack("v_posed"), rtol=0, atol=1e-15)
    G, A = lbs.rigid_transforms(rots, J, MODEL.parents)
    np.testing.assert_allclose(G, stack("G"), rtol=0, atol=1e-15)
    np.testing.assert_allclose(A, stack("A"), rtol=0, atol=1e-15)
    np.testing.assert_allclose(lbs.skin(MODEL.weights, A, vp), stack("vertices"), rtol=0, atol=1e-15)


@pytest.mark.parametrize("preset", ["exact", "deformer_dexycb"])
def test_batch_invariance(rng, preset):  # MANO-22: batch of N vs batch of 1, within the stated bound
    cfg = EXACT if preset == "exact" else PRESETS[preset]
    width = 48 if cfg.pose_space == "axis_angle" else 3 + cfg.ncomps
    n = 70
    pose, b = rng.normal(scale=0.7, size=(n, width)), rng.normal(size=(n, 10))
    out = mano.forward(MODEL, pose, b, config=cfg)
    for i in (0, 1, 33, n - 1):
        one = mano.forward(MODEL, pose[i : i + 1], b[i : i + 1], config=cfg)
        for name in MANOOutput._fields:
            got, ref = getattr(out, name)[i], getattr(one, name)[0]
            assert np.abs(got - ref).max() <= 2e-15 * np.abs(ref).max(), (name, i)


def test_zero_pose_zero_shape_gives_template():  # MANO-7 special case
    out = mano.forward(MODEL, np.zeros(48))
    np.testing.assert_allclose(out.vertices, MODEL.v_template, atol=1e-15)
    np.testing.assert_allclose(out.joints16, MODEL.J_regressor @ MODEL.v_template, atol=1e-15)


def test_global_rigid_motion(oracle_holds):  # MANO-8: rigid equivariance, stated once, by INV-21 (and INV-22)
    assert oracle_holds("MANO-8") == ["INV-21", "INV-22"]


@given(st.integers(0, 10_000))
def test_translation_only_moves(seed):  # MANO-10
    rng = np.random.default_rng(seed)
    pose, b, tr = rng.normal(size=48), rng.normal(size=10), rng.normal(size=3)
    a, c = mano.forward(MODEL, pose, b), mano.forward(MODEL, pose, b, trans=tr)
    np.testing.assert_allclose(c.vertices, a.vertices + tr, atol=1e-13)
    np.testing.assert_allclose(c.joints, a.joints + tr, atol=1e-13)
    np.testing.assert_array_equal(c.transforms, a.transforms)


def test_pure_global_pose_is_rigid(rng):  # weight rows sum to 1
    aa = np.concatenate([rng.normal(size=3), np.zeros(45)])
    out = mano.forward(MODEL, aa)
    Rg = Rotation.from_rotvec(aa[:3]).as_matrix()
    j0 = MODEL.J_regressor[0] @ MODEL.v_template
    np.testing.assert_allclose(out.vertices, (MODEL.v_template - j0) @ Rg.T + j0, atol=1e-14)


def test_pca_45_and_round_trip(rng):  # MANO-6, MANO-15
    hand = rng.normal(scale=0.3, size=(3, 45))
    for flat in (True, False):
        c = mano.pca_coefficients(MODEL, hand, 45, flat_hand_mean=flat)
        pca = dataclasses.replace(EXACT, pose_space="pca", ncomps=45, flat_hand_mean=flat)
        g = rng.normal(size=(3, 3))
        a = mano.forward(MODEL, np.concatenate([g, c], -1), config=pca)
        b = mano.forward(MODEL, np.concatenate([g, hand], -1), config=dataclasses.replace(EXACT, flat_hand_mean=True))
        np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-12)
    # not a transpose: the basis is not orthonormal
    assert (
        np.abs(hand @ MODEL.hands_components.T - mano.pca_coefficients(MODEL, hand, flat_hand_mean=True)).max() > 1e-3
    )


def test_mean_added_after_pca(rng):  # MANO-6
    c = rng.normal(size=6)
    cfg = dataclasses.replace(EXACT, pose_space="pca", ncomps=6, flat_hand_mean=False)
    hand = c @ MODEL.hands_components[:6] + MODEL.hands_mean
    ref = mano.forward(MODEL, np.concatenate([np.zeros(3), hand]), config=EXACT)
    np.testing.assert_allclose(
        mano.forward(MODEL, np.concatenate([np.zeros(3), c]), config=cfg).vertices, ref.vertices, atol=1e-13
    )


def test_rotmat_space_equals_axis_angle(rng):
    aa = rng.normal(size=(2, 48))
    R = Rotation.from_rotvec(aa.reshape(-1, 3)).as_matrix().reshape(2, 16, 3, 3)
    a = mano.forward(MODEL, aa)
    b = mano.forward(MODEL, R, config=dataclasses.replace(EXACT, pose_space="rotmat"))
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-13)


def test_tips_orders_units_centring(rng):  # MANO-10..12
    pose, tr = rng.normal(size=48), rng.normal(size=3)
    o16 = mano.forward(MODEL, pose, config=dataclasses.replace(EXACT, tips="ho3d", joint_order="mano16"))
    assert o16.joints.shape == (21, 3)
    np.testing.assert_array_equal(o16.joints[16:], o16.vertices[[728, 353, 442, 576, 694]])
    o21 = mano.forward(MODEL, pose, config=dataclasses.replace(EXACT, tips="ho3d"))
    np.testing.assert_array_equal(o21.joints, o16.joints[list(mano.MANOPTH21_FROM_MANO)])
    inv = np.argsort(mano.MANOPTH21_FROM_MANO)
    np.testing.assert_array_equal(inv, [0, 5, 6, 7, 9, 10, 11, 17, 18, 19, 13, 14, 15, 1, 2, 3, 4, 8, 12, 16, 20])
    left = mano.forward(LEFT, pose)
    np.testing.assert_array_equal(left.joints[[4, 8, 12, 16, 20]], left.vertices[[745, 317, 445, 556, 673]])
    mm = mano.forward(MODEL, pose, trans=tr, config=dataclasses.replace(EXACT, units="mm"))
    np.testing.assert_allclose(mm.vertices, (o21.vertices + tr) * 1000, atol=1e-10)
    # manopth centring is skipped when a non-zero trans is given; "always" centres then translates
    c = dataclasses.replace(EXACT, center_idx=0)
    np.testing.assert_allclose(mano.forward(MODEL, pose, config=c).joints[0], 0, atol=1e-15)
    np.testing.assert_allclose(mano.forward(MODEL, pose, trans=np.zeros(3), config=c).joints[0], 0, atol=1e-15)
    np.testing.assert_allclose(
        mano.forward(MODEL, pose, trans=tr, config=c).joints, mano.forward(MODEL, pose).joints + tr, atol=1e-14
    )
    a = mano.forward(MODEL, pose, trans=tr, config=dataclasses.replace(c, center_mode="always"))
    np.testing.assert_allclose(a.joints[0], tr, atol=1e-14)
    cc = mano.forward(MODEL, pose, config=dataclasses.replace(EXACT, coord_change=np.diag([1.0, -1, -1])))
    np.testing.assert_allclose(cc.vertices, o21.vertices * [1, -1, -1], atol=0)


def test_left_shapedirs_fix(rng):  # MANO-9
    b = rng.normal(size=10)
    off = mano.forward(LEFT, np.zeros(48), b)
    fix = mano.forward(LEFT, np.zeros(48), b, config=dataclasses.replace(EXACT, fix_left_shapedirs=True))
    sx = np.einsum("vk,k->v", LEFT.shapedirs[:, 0, :], b)
    np.testing.assert_allclose(off.vertices[:, 0] - fix.vertices[:, 0], 2 * sx, atol=1e-14)
    np.testing.assert_array_equal(off.vertices[:, 1:], fix.vertices[:, 1:])
    right = mano.forward(MODEL, np.zeros(48), b, config=dataclasses.replace(EXACT, fix_left_shapedirs=True))
    np.testing.assert_array_equal(right.vertices, mano.forward(MODEL, np.zeros(48), b).vertices)


def test_broadcast_betas_and_batch(rng):
    pose, b = rng.normal(size=(2, 3, 48)), rng.normal(size=10)
    out = mano.forward(MODEL, pose, b)
    assert out.vertices.shape == (2, 3, 778, 3) and out.transforms.shape == (2, 3, 16, 4, 4)
    np.testing.assert_allclose(out.vertices[1, 2], mano.forward(MODEL, pose[1, 2], b).vertices, atol=1e-15)
    with pytest.raises(ValueError, match="betas"):
        mano.forward(MODEL, pose, np.zeros((4, 10)))


def test_presets_reproduce_their_defaults():  # MANO-14
    assert set(PRESETS) >= {"manopth", "smplx", "manotorch", "deformer_dexycb", "deformer_ho3d"}
    d = PRESETS["deformer_dexycb"]
    assert (d.pose_space, d.ncomps, d.flat_hand_mean, d.units, d.center_idx, d.rodrigues) == (
        "pca",
        45,
        False,
        "m",
        None,
        "manopth",
    )
    h = PRESETS["deformer_ho3d"]
    assert (h.pose_space, h.flat_hand_mean, h.center_idx, h.tips) == ("axis_angle", True, 0, "ho3d")
    out = mano.forward(
        MODEL,
        np.zeros(48),
        config=PRESETS["manopth"].__class__(**{**dataclasses.asdict(PRESETS["manopth"]), "ncomps": 45}),
    )
    assert out.joints.shape == (21, 3)


def test_bad_config_and_input():
    with pytest.raises(ValueError, match="ncomps"):
        MANOConfig(ncomps=46)
    with pytest.raises(ValueError, match="manopth21' needs tips"):
        MANOConfig(tips=None)
    with pytest.raises(ValueError, match=r"pose: expected shape \(\.\.\., 48\), got \(47,\)"):
        mano.forward(MODEL, np.zeros(47))
    with pytest.raises(ValueError, match=r"pose: expected shape \(\.\.\., 9\)"):
        mano.forward(MODEL, np.zeros(48), config=dataclasses.replace(PRESETS["manopth"]))


# ---- model container and loader ----------------------------------------------------------


def test_synthetic_structure():  # MANO-4
    m = MODEL
    assert m.v_template.shape == (778, 3) and m.faces.shape == (1538, 3) and m.faces.dtype == np.int64
    np.testing.assert_array_equal(m.parents, [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])
    np.testing.assert_allclose(m.weights.sum(1), 1, atol=1e-12)
    assert np.all((m.J_regressor > 0).sum(1) == 10)
    assert mano.synthetic(seed=0).v_template.tobytes() == m.v_template.tobytes()
    assert not m.v_template.flags.writeable


def test_model_validation():
    arrays = MODEL.arrays()
    with pytest.raises(ValueError, match=r"weights: rows must sum to 1"):
        mano.MANOModel(**{**arrays, "weights": arrays["weights"] * 2})
    with pytest.raises(ValueError, match=r"v_template: expected shape \(778, 3\), got \(777, 3\)"):
        mano.MANOModel(**{**arrays, "v_template": arrays["v_template"][:-1]})
    bad = arrays["posedirs"].copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="posedirs: contains 1 non-finite"):
        mano.MANOModel(**{**arrays, "posedirs": bad})
    with pytest.raises(ValueError, match="parent < child"):
        mano.MANOModel(**{**arrays, "parents": np.r_[-1, 0, 3, np.arange(2, 15)][:16]})
    p = arrays["parents"].copy()
    p[0] = 4294967295
    assert mano.MANOModel(**{**arrays, "parents": p}).parents[0] == -1


@pytest.mark.parametrize("model", [MODEL, LEFT], ids=["right", "left"])
def test_official_pkl_loads_bit_exact_without_chumpy(tmp_path, model):  # MANO-2
    import sys

    assert "chumpy" not in sys.modules
    path = tmp_path / f"MANO_{model.side.upper()}.pkl"
    write_official(model, path)
    got = mano.load(path, side=model.side)  # MANO-21: the official pkl does not record its side
    assert got.side == model.side
    for k, v in model.arrays().items():
        assert np.array_equal(getattr(got, k), v), k
    mano.save_npz(got, tmp_path / "m.npz")
    back = mano.load(tmp_path / "m.npz")
    assert back.side == model.side and all(np.array_equal(getattr(back, k), v) for k, v in model.arrays().items())


class _Evil:
    def __reduce__(self):
        import os

        return os.system, ("touch EVIL_RAN",)


def test_malicious_pickle_is_refused(tmp_path, monkeypatch):  # MANO-3
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(pickle.dumps({"v_template": _Evil()}, protocol=2))
    with pytest.raises(mano.MANOLoadError, match=r"refused global '(posix|os|nt)\.system'"):
        mano.load(path, side="right")
    assert not (tmp_path / "EVIL_RAN").exists()
    path.write_bytes(pickle.dumps({"x": __import__("collections").OrderedDict()}, protocol=2))
    with pytest.raises(mano.MANOLoadError, match="refused global 'collections.OrderedDict'"):
        mano.load(path, side="right")


def test_truncated_and_corrupt_files(tmp_path):
    raw = dumps_official(MODEL)
    p = tmp_path / "MANO_RIGHT.pkl"
    p.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(mano.MANOLoadError, match="truncated or corrupt"):
        mano.load(p, side="right")
    z = tmp_path / "x_right.npz"
    arrays = {k: v for k, v in MODEL.arrays().items()}
    arrays["weights"] = arrays["weights"][:10]
    np.savez(z, **arrays)
    with pytest.raises(mano.MANOLoadError, match=r"weights: expected shape \(778, 16\)"):
        mano.load(z, side="right")
    arrays = dict(MODEL.arrays())
    arrays["v_template"] = arrays["v_template"].copy()
    arrays["v_template"][3, 1] = np.nan
    np.savez(z, **arrays)
    with pytest.raises(mano.MANOLoadError, match="non-finite"):
        mano.load(z, side="right")
    with pytest.raises(mano.MANOLoadError, match="pass side='right' or side='left'"):  # MANO-21: never from the name
        mano.load(tmp_path / "MANO_RIGHT.pkl") if (tmp_path / "MANO_RIGHT.pkl").write_bytes(raw) else None

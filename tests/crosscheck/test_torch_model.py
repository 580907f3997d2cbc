"""The full model against a torch float64 assembly of the official DeformerNet head."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from deformer_ref import mano, model
from deformer_ref import params as P
from tests.crosscheck.torch_deformer import TorchDeformer, load_numpy, state_dict_numpy

MODELS = {"right": mano.synthetic("right"), "left": mano.synthetic("left")}


def _run(cfg, B, T, seed, side_kind):
    rng = np.random.default_rng(seed)
    tm = TorchDeformer(cfg, MODELS)
    params = P.init_params(cfg, seed=seed)
    load_numpy(tm, params)
    feats = rng.normal(size=(B, T, cfg.channels, cfg.roi_res, cfg.roi_res))
    side = np.zeros((B, T), np.int64) if side_kind == "right" else np.repeat((np.arange(B) % 2)[:, None], T, 1)
    roots = rng.normal(scale=0.3, size=(B, T, 3))
    return tm, params, feats, side, roots


@pytest.mark.parametrize("side_kind", ["right", "mixed_batch"])
@pytest.mark.parametrize("mode", ["eval", "train"])
def test_tiny_model_vs_torch(mode, side_kind):
    cfg = model.DeformerConfig.tiny()
    tm, params, feats, side, roots = _run(cfg, 2, 5, 3, side_kind)
    with torch.no_grad():
        ref = tm(torch.tensor(feats), torch.tensor(side), torch.tensor(roots), train=mode == "train")
    # through from_state_dict, as a user loading an official checkpoint would
    loaded = P.from_state_dict(state_dict_numpy(tm), cfg)
    ours = model.forward(feats, loaded, cfg, MODELS, side=side, roots3d=roots, mode=mode)
    assert set(ours) == set(ref)
    for k, v in ref.items():
        err = np.abs(ours[k] - v.numpy()).max()
        tol = (
            1e-10
            if k in ("verts3d", "joints3d", "t_verts3d", "t_joints3d") or k.endswith(("verts3d", "joints3d"))
            else 1e-9
        )
        assert err <= tol, (k, err)


@pytest.mark.slow
def test_paper_scale_once_vs_torch():
    cfg = model.DeformerConfig()
    tm, params, feats, side, roots = _run(cfg, 1, 7, 0, "right")
    torch.set_num_threads(2)
    with torch.no_grad():
        ref = tm(torch.tensor(feats), torch.tensor(side), torch.tensor(roots), train=False)
    ours = model.forward(feats, params, cfg, MODELS, side=side, roots3d=roots)
    for k in ("joints2d", "verts3d", "joints3d", "mano_pose_aa", "confidences"):
        assert np.abs(ours[k] - ref[k].numpy()).max() <= 1e-9, k

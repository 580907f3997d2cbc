"""The adapter's official calling convention (spec/porting.md PORT-13..18): ROIForward's bypass is
confined to the call, forward_images runs the whole net, a rewrite that starts at ROI features
keeps working, and torch's default dtype never leaks between cases or threads."""

import threading
import time

import pytest

torch = pytest.importorskip("torch")

from deformer_ref import golden, model
from deformer_ref import mano as M
from deformer_ref import params as P
from deformer_ref.adapters import _official
from deformer_ref.adapters import torch as A
from tests.crosscheck import official_layout as OL

CFG = model.DeformerConfig.tiny()
MODELS = {"right": M.synthetic("right"), "left": M.synthetic("left")}


def _net(dtype=torch.float64, cls=OL.DeformerNet):
    net = cls(CFG, MODELS, pretrained=False, coord_change_mat=OL.COORD_CHANGE.clone())
    return A.load_state_dict(net, P.init_params(CFG, 3, backbone=True), dtype).eval()


def _status(rep):
    return {r.id: (r.status, r.message) for r in rep.results}


@pytest.mark.parametrize("profile", ["float64", "float32"])
def test_forward_images_through_the_whole_net(profile):
    rep = golden.check(A.model_backend(OL.build), profile=profile, only="model/forward_images*")
    (r,) = [r for r in rep.results if r.id == "model/forward_images_tiny_eval"]
    assert r.status in ("pass", "partial"), r.message
    names = {o.name for o in r.outputs}
    assert {"out.intermediates.p2", "out.intermediates.rois", "out.verts3d"} <= names  # captured and compared
    assert all(o.passed for o in r.outputs)


def test_the_official_contract_is_what_the_net_enforces():
    net = _net()
    rois = torch.zeros(1, 2, CFG.channels, CFG.roi_res, CFG.roi_res, dtype=torch.float64)
    with pytest.raises(AttributeError):  # bbox_hand is required (flattened unconditionally)
        net.net_forward(torch.zeros(1, 2, 3, 16, 16, dtype=torch.float64), None, mano_side=torch.zeros(1, 2))
    with torch.no_grad(), pytest.raises(RuntimeError, match="mean"):  # a long side cannot be averaged
        _official.ROIForward(net)(rois, torch.zeros((1, 2), dtype=torch.long), torch.zeros(1, 2, 3))
    with pytest.raises(RuntimeError, match="pretrained=False"):
        OL.DeformerNet(CFG, MODELS)
    assert A.side_tensor([[0, 1]], 1, 2, torch.float32).dtype == torch.float32
    with pytest.raises(ValueError, match="side"):
        A.side_tensor([[0, 2]], 1, 2, torch.float32)
    with pytest.raises(ValueError, match=r"\(1, 3\)"):
        A.side_tensor([[0, 1]], 1, 3, torch.float32)


def test_roi_forward_bypasses_only_during_the_call():
    net = _net()
    ops, base = OL.ops, net.base_net
    seen = []
    net.position_embedding.register_forward_hook(lambda m, a, o: seen.append((OL.ops is ops, net.base_net is base)))
    rois = torch.randn(1, 3, CFG.channels, CFG.roi_res, CFG.roi_res, dtype=torch.float64)
    side = A.side_tensor(None, 1, 3, torch.float64)
    with torch.no_grad():
        j2d, preds, _ = _official.ROIForward(net)(rois, side, torch.zeros(1, 3, 3, dtype=torch.float64))
    assert seen == [(False, False)] and OL.ops is ops and net.base_net is base  # replaced inside, restored after
    assert j2d.shape == (3, 21, 2) and preds[0]["verts3d"].shape == (1, 778, 3)
    net.mano_branch.register_forward_pre_hook(lambda m, a: (_ for _ in ()).throw(KeyError("boom")))
    with torch.no_grad(), pytest.raises(KeyError, match="boom"):
        _official.ROIForward(net)(rois, side, None)
    assert OL.ops is ops and net.base_net is base  # restored on an exception too


def test_a_rewrite_that_starts_at_rois_keeps_working():
    rep = golden.check(A.model_backend(_rois_build), profile="float64", only="model/tiny_eval_*")
    st = _status(rep)
    assert st["model/tiny_eval_T1_left"][0] == "pass", st
    assert st["model/tiny_eval_intermediates"][0] == "partial", st


def _rois_build(cfg, models):
    if cfg.fusion != "center":
        raise NotImplementedError("centre fusion only")
    net = OL.RoisDeformerNet(cfg, models, pretrained=False, coord_change_mat=OL.COORD_CHANGE.clone())
    del net.base_net  # it never runs: no backbone params are needed
    return net


def test_images_and_rois_routes_agree():
    net = _net()
    imgs = torch.randn(1, 2, 3, 24, 20, dtype=torch.float64)
    boxes = torch.tensor([[[2.0, 3.0, 18.0, 21.0], [-4.0, 1.0, 12.0, 30.0]]], dtype=torch.float64)
    side, roots = A.side_tensor([[1, 1]], 1, 2, torch.float64), torch.zeros(1, 2, 3, dtype=torch.float64)
    with torch.no_grad():
        p2 = net.base_net(imgs.flatten(0, 1))[0]
        rows = torch.cat([torch.arange(2.0, dtype=torch.float64)[:, None], boxes[0]], 1)
        rois = A.roi_align(p2, rows, CFG.roi_res, 0.25).view(1, 2, CFG.channels, CFG.roi_res, CFG.roi_res)
        a = _official.ImagesForward(net)(imgs, boxes, side, roots)
        b = _official.ROIForward(net)(rois, side, roots)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1][0]["verts3d"], b[1][0]["verts3d"])


# ------------------------------------------------------------------------------ dtype isolation
def _recording_build(seen, delay=0.0):
    def build(cfg, models):
        seen.append(torch.get_default_dtype())
        time.sleep(delay)
        seen.append(torch.get_default_dtype())
        return OL.build(cfg, models)

    return build


def test_threads_never_see_each_others_dtype():
    seen = {"float64": [], "float32": []}
    before = torch.get_default_dtype()
    reps = {}

    def run(profile):
        be = A.model_backend(_recording_build(seen[profile], 0.05))
        reps[profile] = golden.check(be, profile=profile, only="model/tiny_eval_T1_left")

    threads = [threading.Thread(target=run, args=(p,)) for p in seen]
    [t.start() for t in threads]
    [t.join(300) for t in threads]
    assert set(seen["float64"]) == {torch.float64} and set(seen["float32"]) == {torch.float32}
    assert all(r.results[0].status == "pass" for r in reps.values()), {p: _status(r) for p, r in reps.items()}
    assert torch.get_default_dtype() == before


def test_an_abandoned_build_never_gives_the_next_case_its_dtype():
    seen64, seen32 = [], []
    before = torch.get_default_dtype()
    slow = A.model_backend(_recording_build(seen64, 1.5))
    rep = golden.check(slow, profile="float64", only="model/tiny_eval_T1_left", timeout=0.2)
    assert rep.results[0].status == "error" and "timeout" in rep.results[0].message
    # the abandoned float64 build still runs: a float32 case must wait for it, not build in float64
    rep = golden.check(A.model_backend(_recording_build(seen32)), profile="float32", only="model/tiny_eval_T1_left")
    assert rep.results[0].status == "pass", rep.results[0].message
    assert set(seen32) == {torch.float32} and set(seen64) == {torch.float64}
    for _ in range(100):  # the abandoned call ends, then the default is the one before
        if len(seen64) == 2:
            break
        time.sleep(0.05)
    time.sleep(0.2)
    assert torch.get_default_dtype() == before


def test_a_later_set_profile_never_reaches_a_running_call():
    be = A.model_backend(OL.build, dtype=torch.float64)
    dtypes = []
    orig = be._net

    def spy(config, models, params, dtype, images):
        be.set_profile("float32")  # a concurrent set_profile while the call runs
        dtypes.append(dtype)
        return orig(config, models, params, dtype, images)

    be._net = spy
    rep = golden.check(be, profile="float64", only="model/tiny_eval_T1_left")
    assert rep.results[0].status == "pass" and dtypes == [torch.float64]
    assert be.dtype == torch.float32


def test_paper_scale_from_pixels_is_tagged_e11():  # MODEL-19: float64 official runs fail it "known"
    from deformer_ref.golden.cases import registry

    assert registry.get("model/forward_images_paper_scale").erratum == "E-11"
    assert registry.get("model/forward_images_tiny_eval").erratum == "E-11"

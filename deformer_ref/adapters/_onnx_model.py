"""model.forward through an exported graph (spec/deploy.md DEPLOY-1, DEPLOY-3, DEPLOY-4), for
`deformer_ref.adapters.onnx` (import from there).

The net is built and loaded as `model_backend` does (PORT-3, PORT-4, PORT-8), wrapped in
`ROIForward` (the official calling convention, base_net and roi_align bypassed inside forward),
and flattened by `Flat` into one tuple of tensors: joints2d, the pred dict's tensors, then the
outputs of the submodules of the PORT-7 table (and mano_branch's first input) captured by forward
hooks, so the graph returns every intermediate as an extra output. The graph's outputs are then
mapped to the oracle's dict with the same PORT-7 mapping as the torch adapter.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch

from ._official import ROIForward, side_tensor
from ._torch_model import ModelBackend, _defaults, _mapping, _models, _outputs, load_net
from ._torch_tensors import Captured, capture, to_torch

_INPUT = "mano_branch"  # its first positional input is the oracle's pose_input (PORT-7)


def _first_tensor(x):
    while isinstance(x, (tuple, list)) and x:
        x = x[0]
    return x if isinstance(x, torch.Tensor) else None


class Flat(torch.nn.Module):
    """ROIForward(net) -> (joints2d, *pred tensors, *hooked outputs) as one flat tuple.

    The first (eager) call fixes the layout: `names` lists the outputs, pred keys as "pred.KEY",
    hooked outputs as "tap.MODULE" and mano_branch's input as "input.mano_branch"; a submodule
    called more than once per forward is left out (as the torch adapter leaves it out)."""

    def __init__(self, net, hooks):
        super().__init__()
        self.fwd, self.names = ROIForward(net), None
        self._hooks = capture(net, hooks, inputs=[_INPUT], strict=False, convert=lambda x: x)  # tensors, traced
        self._seen = self._hooks.__enter__()  # the hooks are on from here to __exit__

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        """The hooks come off the wrapped net (it may be the caller's own)."""
        if self._hooks is not None:
            self._hooks.__exit__(None, None, None)
            self._hooks = None

    def forward(self, rois, side, roots3d=None):
        self._seen.clear()
        self._seen.inputs.clear()
        joints2d, preds, _ = self.fwd(rois, side, roots3d)
        preds = preds[-1] if isinstance(preds, (list, tuple)) else preds
        seen = {f"tap.{k}": v for k, v in self._seen.items()}
        seen.update({f"input.{k}": v for k, v in self._seen.inputs.items()})
        if self.names is None:
            keys = [k for k, v in preds.items() if isinstance(v, torch.Tensor)]
            taps = [k for k, v in seen.items() if len(v) == 1 and _first_tensor(v[0]) is not None]
            self.names = ["joints2d"] + [f"pred.{k}" for k in keys] + taps
        got = {"joints2d": joints2d, **{f"pred.{k}": v for k, v in preds.items()}}
        got.update({k: _first_tensor(v[0]) for k, v in seen.items() if len(v) == 1})
        return tuple(got[n] for n in self.names)


@contextlib.contextmanager
def no_backbone(net):
    """net.base_net replaced by an empty module for the block (restored after): from ROI features
    it never runs (ROIForward bypasses it), and its weights stay out of the exported program."""
    base = net._modules.get("base_net")
    if base is not None:
        net._modules["base_net"] = torch.nn.Module()
    try:
        yield net
    finally:
        if base is not None:
            net._modules["base_net"] = base


def oracle_dict(names, arrays, config, B, T, mode, return_intermediates):
    """The flat outputs (names as Flat gives them) -> the oracle's model.forward dict (PORT-8)."""
    flat = dict(zip(names, arrays))
    out = _outputs(flat["joints2d"], {n[5:]: a for n, a in flat.items() if n.startswith("pred.")}, mode, B, T)
    if return_intermediates:
        got = Captured()
        for n, a in flat.items():
            if n.startswith("tap."):
                got[n[4:]] = [a]
            elif n == "input." + _INPUT:
                got.inputs[_INPUT] = [a]
        out["intermediates"] = ModelBackend._intermediates(got, _mapping(config, B, T), out, B, T)
    return out


def graph_feeds(feats, side, roots3d, B, T) -> dict:
    """The model graph's inputs as float32 arrays (DEPLOY-11's layout); roots3d None (train) is no input."""
    feeds = {"rois": np.asarray(feats, dtype=np.float32), "side": side_tensor(side, B, T, torch.float32).numpy()}
    if roots3d is not None:
        feeds["roots3d"] = to_torch(roots3d, torch.float32).numpy()
    return feeds


def model_forward(
    backend, features, params, config, mano, *, side=None, roots3d=None, mode="eval", return_intermediates=False
):
    """model.forward's signature (spec/model.md) through the exported graph of backend.build's net."""
    feats = np.asarray(features)
    B, T = feats.shape[:2]
    models = _models(mano)
    side, roots3d = _defaults(B, T, models, side, roots3d, mode)
    backend._refuse()
    net = load_net(backend.build, backend.allow_missing, config, models, params, torch.float32)
    feeds = graph_feeds(feats, side, roots3d, B, T)
    second = backend.second_input(feeds, both_hands=set(models) == {"right", "left"})
    with no_backbone(net), Flat(net, list(_mapping(config, B, T))).eval() as flat:
        arrays = backend.deploy(flat, feeds, "model", "model.forward", names=lambda: flat.names, second=second)
    return oracle_dict(flat.names, arrays, config, B, T, mode, return_intermediates)

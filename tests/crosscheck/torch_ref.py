"""Torch assemblies used by the cross-checks (written here from torch primitives, float64)."""

import numpy as np

torch = None


def load_torch():
    global torch
    import torch as _t

    torch = _t
    return torch


def t(x):
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


def n(x):
    return x.detach().numpy()


def load(module, params, prefix=""):
    """Load a flat numpy params dict (official names) into a torch module, strictly."""
    sd = {k[len(prefix) :]: t(v) for k, v in params.items() if k.startswith(prefix)}
    module.load_state_dict(sd, strict=True)
    return module.double().eval()


def make_mha(e, h):
    return torch.nn.MultiheadAttention(e, h, dropout=0.0).double().eval()


class EncLayer:
    """DETR post/pre-norm encoder layer from torch.nn primitives, sequence-first like DETR."""

    def __init__(self, e, h, ff, pre=False):
        nn = torch.nn
        self.m = nn.ModuleDict(
            dict(
                self_attn=make_mha(e, h),
                linear1=nn.Linear(e, ff),
                linear2=nn.Linear(ff, e),
                norm1=nn.LayerNorm(e),
                norm2=nn.LayerNorm(e),
            )
        )
        self.pre = pre

    def __call__(self, src, pos=None, kpm=None):
        m, P = self.m, (lambda x: x if pos is None else x + pos)
        ffn = lambda x: m.linear2(torch.relu(m.linear1(x)))
        if self.pre:
            y = m.norm1(src)
            src = src + m.self_attn(P(y), P(y), y, key_padding_mask=kpm)[0]
            return src + ffn(m.norm2(src))
        src = m.norm1(src + m.self_attn(P(src), P(src), src, key_padding_mask=kpm)[0])
        return m.norm2(src + ffn(src))


class DecLayer:
    def __init__(self, e, h, ff, pre=False):
        nn = torch.nn
        self.m = nn.ModuleDict(
            dict(
                self_attn=make_mha(e, h),
                multihead_attn=make_mha(e, h),
                linear1=nn.Linear(e, ff),
                linear2=nn.Linear(ff, e),
                norm1=nn.LayerNorm(e),
                norm2=nn.LayerNorm(e),
                norm3=nn.LayerNorm(e),
            )
        )
        self.pre = pre

    def __call__(self, tgt, mem, pos=None, qpos=None, kpm=None):
        m = self.m
        P = lambda x, p: x if p is None else x + p
        ffn = lambda x: m.linear2(torch.relu(m.linear1(x)))
        if self.pre:
            y = m.norm1(tgt)
            tgt = tgt + m.self_attn(P(y, qpos), P(y, qpos), y)[0]
            y = m.norm2(tgt)
            tgt = tgt + m.multihead_attn(P(y, qpos), P(mem, pos), mem, key_padding_mask=kpm)[0]
            return tgt + ffn(m.norm3(tgt))
        tgt = m.norm1(tgt + m.self_attn(P(tgt, qpos), P(tgt, qpos), tgt)[0])
        tgt = m.norm2(tgt + m.multihead_attn(P(tgt, qpos), P(mem, pos), mem, key_padding_mask=kpm)[0])
        return m.norm3(tgt + ffn(tgt))


def quat_rodrigues(aa):
    """manopth's +1e-8 quaternion route to rotation matrices, in torch ops: (N, 3) -> (N, 3, 3)."""
    torch = load_torch()  # the module's torch is None until loaded (test_smplx_mano alone never loads it)
    t = torch.norm(aa + 1e-8, dim=1, keepdim=True)
    q = torch.cat([torch.cos(t / 2), torch.sin(t / 2) * aa / t], 1)
    q = q / q.norm(dim=1, keepdim=True)
    w, x, y, z = q.unbind(1)
    return torch.stack(
        [
            w * w + x * x - y * y - z * z,
            2 * (x * y - w * z),
            2 * (w * y + x * z),
            2 * (w * z + x * y),
            w * w - x * x + y * y - z * z,
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (w * x + y * z),
            w * w - x * x - y * y + z * z,
        ],
        1,
    ).view(-1, 3, 3)

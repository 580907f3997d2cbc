"""The Deformer head (no backbone) as the official code runs it, in torch float64, for timing only.

Sequence-first (L, N, E) like the official DETR layers, torch.nn modules under the official
state_dict names, so `load` takes the oracle's params dict unchanged. Self-contained, so
forward.py does not import tests/ (forward_images.py does: it reuses the cross-checks' torch FPN
and two-sided head from tests/crosscheck, and runs from a checkout only; this graph covers one
side and the HO3D preset). Correctness is the cross-checks' job (tests/crosscheck); the
benchmark only checks that this graph agrees with the oracle before it times anything.
The HO3D configuration (mano_preset "deformer_ho3d": axis-angle MANO, HO3D tips, wrist-centred)
lets MANO take the decoded rotation matrices directly (the official code converts them to
axis-angle and back with manopth's Rodrigues: ~1e-8 apart, < 0.1% of the time at paper
scale), so the check allows 1e-6.
"""

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from deformer_ref.mano import MANOPTH21_FROM_MANO, TIPS


class EncoderLayer(nn.Module):
    """DETR post-norm encoder layer: pos on queries and keys only."""

    def __init__(self, e, h, ff):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(e, h)
        self.linear1, self.linear2 = nn.Linear(e, ff), nn.Linear(ff, e)
        self.norm1, self.norm2 = nn.LayerNorm(e), nn.LayerNorm(e)

    def forward(self, src, pos):
        q = src + pos
        src = self.norm1(src + self.self_attn(q, q, src)[0])
        return self.norm2(src + self.linear2(F.relu(self.linear1(src))))


class DecoderLayer(nn.Module):
    """DETR post-norm decoder layer."""

    def __init__(self, e, h, ff):
        super().__init__()
        self.self_attn, self.multihead_attn = nn.MultiheadAttention(e, h), nn.MultiheadAttention(e, h)
        self.linear1, self.linear2 = nn.Linear(e, ff), nn.Linear(ff, e)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(e), nn.LayerNorm(e), nn.LayerNorm(e)

    def forward(self, tgt, mem, pos, qpos):
        q = tgt + qpos
        tgt = self.norm1(tgt + self.self_attn(q, q, tgt)[0])
        tgt = self.norm2(tgt + self.multihead_attn(tgt + qpos, mem + pos, mem)[0])
        return self.norm3(tgt + self.linear2(F.relu(self.linear1(tgt))))


class Stack(nn.Module):
    def __init__(self, layer, n, e, h, ff, norm):
        super().__init__()
        self.layers = nn.ModuleList([layer(e, h, ff) for _ in range(n)])
        if norm:
            self.norm = nn.LayerNorm(e)


def sine(h, w, f):
    """DETR's normalised sine embedding (y block, then x): (h, w, 2f)."""
    y = torch.arange(1, h + 1, dtype=torch.float64)[:, None].expand(h, w) / (h + 1e-6) * 2 * math.pi
    x = torch.arange(1, w + 1, dtype=torch.float64)[None, :].expand(h, w) / (w + 1e-6) * 2 * math.pi
    d = 10000.0 ** (2 * torch.div(torch.arange(f, dtype=torch.float64), 2, rounding_mode="floor") / f)
    px, py = x[..., None] / d, y[..., None] / d
    px = torch.stack((px[..., 0::2].sin(), px[..., 1::2].cos()), dim=3).flatten(2)
    py = torch.stack((py[..., 0::2].sin(), py[..., 1::2].cos()), dim=3).flatten(2)
    return torch.cat((py, px), dim=2)


def rot6d_to_matrix(x):
    b1 = F.normalize(x[:, 0:3], dim=1)
    a2 = x[:, 3:6]
    b2 = F.normalize(a2 - (b1 * a2).sum(1, keepdim=True) * b1, dim=1)
    return torch.stack((b1, b2, torch.cross(b1, b2, dim=1)), dim=-1)


class Mano(nn.Module):
    """MANO from rotation matrices: HO3D tips, manopth's 21-joint order, centred on the wrist, metres."""

    def __init__(self, model):
        super().__init__()
        for k in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights"):
            self.register_buffer(k, torch.tensor(np.asarray(getattr(model, k))))
        self.parents = [int(p) for p in model.parents]
        self.tips = list(TIPS["ho3d"][model.side])

    def forward(self, R, betas):  # (n, 16, 3, 3), (n, 10)
        n = R.shape[0]
        vs = self.v_template + torch.einsum("vck,nk->nvc", self.shapedirs, betas)
        J = torch.einsum("jv,nvc->njc", self.J_regressor, vs)
        vp = vs + torch.einsum("vcp,np->nvc", self.posedirs, (R[:, 1:] - torch.eye(3, dtype=R.dtype)).reshape(n, -1))
        G = []
        for k, p in enumerate(self.parents):
            M = torch.zeros(n, 4, 4, dtype=R.dtype)
            M[:, :3, :3], M[:, 3, 3] = R[:, k], 1.0
            M[:, :3, 3] = J[:, k] if p < 0 else J[:, k] - J[:, p]
            G.append(M if p < 0 else G[p] @ M)
        G = torch.stack(G, 1)
        A = G.clone()
        A[..., :3, 3] -= (G[..., :3, :3] @ J[..., None])[..., 0]
        T = torch.einsum("vk,nkij->nvij", self.weights, A)
        v = (T[..., :3, :3] @ vp[..., None])[..., 0] + T[..., :3, 3]
        j = torch.cat([G[:, :, :3, 3], v[:, self.tips]], 1)[:, list(MANOPTH21_FROM_MANO)]
        return v - j[:, :1], j - j[:, :1]


class Deformer(nn.Module):
    """The eval forward (centre fusion): features (B, T, C, H, W) -> verts3d, joints3d (and joints2d)."""

    def __init__(self, cfg, models):
        super().__init__()
        C, ff, J = cfg.channels, cfg.dim_feedforward, cfg.num_joints
        self.hand_query_embed = nn.Embedding(1, C)
        self.hand_transformer = nn.Module()
        self.hand_transformer.encoder = Stack(EncoderLayer, cfg.spatial_layers, C, cfg.num_heads, ff, False)
        self.hand_transformer.decoder = Stack(DecoderLayer, cfg.spatial_layers, C, cfg.num_heads, ff, True)
        self.temporal_hand_transformer_encoder = Stack(
            EncoderLayer, cfg.temporal_layers, C, cfg.temporal_heads, ff, False
        )
        self.temporal_hand_query_embed = nn.Embedding(1, C)
        self.temporal_hand_transformer_decoder = Stack(DecoderLayer, cfg.temporal_layers, C, cfg.num_heads, ff, True)
        self.hand_hm_embed = nn.Module()
        self.hand_hm_embed.layers = nn.ModuleList([nn.Linear(C, C), nn.Linear(C, C), nn.Linear(C, J)])
        self.hand_hm_layer = nn.Module()
        self.hand_hm_layer.betas = nn.Parameter(torch.ones(J, 1))
        mb = self.mano_branch = nn.Module()
        sizes = [C + 2 * J] + list(cfg.mano_neurons)
        mb.mano_base_layer = nn.Sequential(
            *[m for a, b in zip(sizes[:-1], sizes[1:]) for m in (nn.Linear(a, b), nn.LeakyReLU())]
        )
        mb.pose_reg, mb.shape_reg = nn.Linear(sizes[-1], 96), nn.Linear(C, 10)
        mb.fw_dynamic_pose_reg, mb.bw_dynamic_pose_reg = nn.Linear(sizes[-1], 96), nn.Linear(sizes[-1], 96)
        mb.confidence_reg = nn.Linear(sizes[-1], 1)
        self.mano_right = Mano(models["right"])
        self.double().eval()

    def load(self, params):
        sd = {k: torch.tensor(np.asarray(v)) for k, v in params.items()}
        sd.update({k: v for k, v in self.state_dict().items() if k.startswith("mano_right.")})
        self.load_state_dict(sd, strict=True)
        return self

    def forward(self, feats, roots3d):  # right hands only
        B, T, C, H, W = feats.shape
        mem = feats.flatten(0, 1).flatten(2).permute(2, 0, 1)  # HW x BT x C
        pos = sine(H, W, C // 2).reshape(H * W, 1, C)
        for layer in self.hand_transformer.encoder.layers:
            mem = layer(mem, pos)
        dec = self.hand_transformer.decoder
        qpos = self.hand_query_embed.weight.unsqueeze(1).repeat(1, B * T, 1)
        tgt = torch.zeros_like(qpos)
        for layer in dec.layers:
            tgt = layer(tgt, mem, pos, qpos)
        frame = dec.norm(tgt)[0]  # BT x C
        hm = mem
        for i, lin in enumerate(self.hand_hm_embed.layers):
            hm = F.relu(lin(hm)) if i < 2 else lin(hm)
        heat = torch.softmax(hm.permute(1, 2, 0).reshape(B * T, 21, H * W) * self.hand_hm_layer.betas, dim=2)
        heat = heat.view(-1, 21, H, W)
        vv, uu = torch.meshgrid(torch.arange(H, dtype=feats.dtype), torch.arange(W, dtype=feats.dtype), indexing="ij")
        j2d = torch.stack(((heat * (uu + 0.5) / W).sum((2, 3)), (heat * (vv + 0.5) / H).sum((2, 3))), dim=2)
        f = frame.view(B, T, C).permute(1, 0, 2)  # T x B x C
        tpos = sine(T, 1, C)[:, 0, :C].reshape(T, 1, C)
        for layer in self.temporal_hand_transformer_encoder.layers:
            f = layer(f, tpos)
        td = self.temporal_hand_transformer_decoder
        tq = self.temporal_hand_query_embed.weight.unsqueeze(1).repeat(1, B, 1)
        tt = torch.zeros_like(tq)
        for layer in td.layers:
            tt = layer(tt, f, tpos, tq)
        mb = self.mano_branch
        feat = mb.mano_base_layer(torch.cat([f.permute(1, 0, 2).flatten(0, 1), j2d.flatten(1)], 1))
        shape = mb.shape_reg(td.norm(tt)[0])
        p6 = mb.pose_reg(feat).view(B, T, 96)
        c = T // 2
        fw = p6[:, :c] + mb.fw_dynamic_pose_reg(feat).view(B, T, 96)[:, :c].flip(dims=[1]).cumsum(1).flip(dims=[1])
        bw = p6[:, c + 1 :] + mb.bw_dynamic_pose_reg(feat).view(B, T, 96)[:, c + 1 :].cumsum(1)
        w = torch.softmax(mb.confidence_reg(feat).view(B, T, 1), dim=1)
        fused = (torch.cat([fw, p6[:, c : c + 1], bw], 1) * w).sum(1)
        v, j = self.mano_right(rot6d_to_matrix(fused.reshape(-1, 6)).reshape(B, 16, 3, 3), shape)
        cc = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=feats.dtype))
        r = roots3d[:, c : c + 1]
        return {"joints2d": j2d.view(B, T, 21, 2), "verts3d": (v + r) @ cc, "joints3d": (j + r) @ cc}

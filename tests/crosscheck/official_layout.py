"""An official-layout torch DeformerNet that follows the official calling contract (spec/porting.md
PORT-13): written here from spec/model.md, spec/transformer.md, spec/posenc.md, spec/backbone.md
and the official attribute names (`deformer_ref.params.param_shapes`); not copied.

The contract it keeps, as the official net does: `DeformerNet(..., pretrained=..., coord_change_mat=...)`
(pretrained=True would download ImageNet weights: here it raises), `net_forward(imgs, bbox_hand, ...)`
with the boxes required (flattened unconditionally), `base_net` always called, the crop through
the module attribute `ops.roi_align` (`ops` stands in for torchvision.ops: the adapter's torch
roi_align), and a float `mano_side` averaged with `.view(B, T).mean(1)` (a long tensor raises).
"""

import math
import types

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from deformer_ref import mano as M
from deformer_ref.adapters import torch as A
from tests.crosscheck.torch_deformer import mat2aa, rot6d2mat
from tests.crosscheck.torch_fpn import ListFPN
from tests.crosscheck.torch_ref import quat_rodrigues as _torch_quat_rodrigues

ops = types.SimpleNamespace(roi_align=A.roi_align)  # the torchvision.ops stand-in (PORT-16)


# --------------------------------------------------------------- official-layout modules (DETR style)
def _sine(p, F_, temperature=1e4):  # p (..., n) positions -> (..., n, F_) interleaved sin/cos (POS-2)
    i = torch.arange(F_, dtype=p.dtype)
    dim_t = temperature ** (2 * torch.div(i, 2, rounding_mode="floor") / F_)
    a = p[..., None] / dim_t
    return torch.stack((a[..., 0::2].sin(), a[..., 1::2].cos()), dim=-1).flatten(-2)


class PositionEmbeddingSine2D(nn.Module):
    def __init__(self, num_pos_feats, float32=False):
        super().__init__()
        self.F, self.float32 = num_pos_feats, float32  # float32=True: the official hard-coded dtype (E-11)

    def forward(self, x):  # (N, C, H, W) -> (N, 2F, H, W)
        N, _, H, W = x.shape
        dt = torch.float32 if self.float32 else x.dtype
        ones = torch.ones(N, H, W, dtype=dt)
        y, xx = ones.cumsum(1), ones.cumsum(2)
        y, xx = y / (y[:, -1:] + 1e-6) * 2 * math.pi, xx / (xx[:, :, -1:] + 1e-6) * 2 * math.pi
        return torch.cat((_sine(y, self.F), _sine(xx, self.F)), dim=3).permute(0, 3, 1, 2).to(x.dtype)


class PositionEmbeddingSine1D(nn.Module):
    def __init__(self, num_pos_feats, float32=False):
        super().__init__()
        self.F, self.float32 = num_pos_feats, float32

    def forward(self, x):  # (B, C, T) -> (B, F, T)
        B, _, T = x.shape
        t = torch.ones(B, T, dtype=torch.float32 if self.float32 else x.dtype).cumsum(1)
        t = t / (t[:, -1:] + 1e-6) * 2 * math.pi
        return _sine(t, self.F).permute(0, 2, 1).to(x.dtype)


def _with(x, p):
    return x if p is None else x + p


class TransformerEncoderLayer(nn.Module):
    def __init__(self, d, h, ff, eps=1e-5):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, h, dropout=0.0)
        self.linear1, self.linear2 = nn.Linear(d, ff), nn.Linear(ff, d)
        self.norm1, self.norm2 = nn.LayerNorm(d, eps=eps), nn.LayerNorm(d)

    def forward(self, src, pos=None):  # (L, N, E) post-norm (TF-3)
        q = _with(src, pos)
        src = self.norm1(src + self.self_attn(q, q, src, need_weights=False)[0])
        return self.norm2(src + self.linear2(F.relu(self.linear1(src))))


class TransformerDecoderLayer(nn.Module):
    def __init__(self, d, h, ff):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, h, dropout=0.0)
        self.multihead_attn = nn.MultiheadAttention(d, h, dropout=0.0)
        self.linear1, self.linear2 = nn.Linear(d, ff), nn.Linear(ff, d)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)

    def forward(self, tgt, memory, pos=None, query_pos=None):  # TF-4 post-norm
        q = _with(tgt, query_pos)
        tgt = self.norm1(tgt + self.self_attn(q, q, tgt, need_weights=False)[0])
        tgt = self.norm2(
            tgt + self.multihead_attn(_with(tgt, query_pos), _with(memory, pos), memory, need_weights=False)[0]
        )
        return self.norm3(tgt + self.linear2(F.relu(self.linear1(tgt))))


class TransformerEncoder(nn.Module):
    def __init__(self, layers):
        super().__init__()
        self.layers = nn.ModuleList(layers)

    def forward(self, src, pos=None):
        for layer in self.layers:
            src = layer(src, pos)
        return src


class TransformerDecoder(nn.Module):
    def __init__(self, layers, d, return_intermediate):
        super().__init__()
        self.layers, self.norm, self.return_intermediate = nn.ModuleList(layers), nn.LayerNorm(d), return_intermediate

    def forward(self, tgt, memory, pos=None, query_pos=None):  # TF-6 -> (L or 1, Nq, N, E)
        inter = []
        for layer in self.layers:
            tgt = layer(tgt, memory, pos, query_pos)
            inter.append(self.norm(tgt))
        return torch.stack(inter) if self.return_intermediate else inter[-1].unsqueeze(0)


class Transformer(nn.Module):
    def __init__(self, d, h, n, ff, eps):
        super().__init__()
        self.encoder = TransformerEncoder([TransformerEncoderLayer(d, h, ff, eps.get(i, 1e-5)) for i in range(n)])
        self.decoder = TransformerDecoder([TransformerDecoderLayer(d, h, ff) for _ in range(n)], d, True)

    def forward(self, src, mask, query_embed, pos_embed):  # src (N, C, H, W) -> hs (L, N, 1, C), memory (HW, N, C)
        N = src.shape[0]
        src, pos = src.flatten(2).permute(2, 0, 1), pos_embed.flatten(2).permute(2, 0, 1)
        query = query_embed.unsqueeze(1).repeat(1, N, 1)
        memory = self.encoder(src, pos)
        hs = self.decoder(torch.zeros_like(query), memory, pos, query)
        return hs.transpose(1, 2), memory


class MLP(nn.Module):
    def __init__(self, i, h, o, n):
        super().__init__()
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip([i] + [h] * (n - 1), [h] * (n - 1) + [o]))

    def forward(self, x):
        for k, layer in enumerate(self.layers):
            x = F.relu(layer(x)) if k < len(self.layers) - 1 else layer(x)
        return x


class HandHeatmapLayer(nn.Module):
    def __init__(self, r, J):
        super().__init__()
        self.r, self.J = r, J
        self.betas = nn.Parameter(torch.ones(J, 1))
        ar = torch.arange(r, dtype=torch.float64)
        vv, uu = torch.meshgrid(ar, ar, indexing="ij")
        self.register_buffer("uu", (uu + 0.5) / r)
        self.register_buffer("vv", (vv + 0.5) / r)
        self.softmax = nn.Softmax(dim=2)

    def forward(self, logits):  # (N, J, H, W) -> (N, J, 2) (HM-1..3)
        heat = self.softmax(logits.reshape(-1, self.J, self.r * self.r) * self.betas).view(-1, self.J, self.r, self.r)
        return torch.stack(((heat * self.uu).sum((2, 3)), (heat * self.vv).sum((2, 3))), dim=2)


class ManoLayer(nn.Module):
    """DexYCB's manopth-style layer (PCA 45, hand mean added, no centring, metres), built from the
    dict official_mano_arrays returns, reading `.r` / `.toarray()` where manopth does."""

    def __init__(self, smpl_data, side):
        super().__init__()
        buf = lambda name, a: self.register_buffer(name, torch.as_tensor(np.array(a, dtype=np.float64)))
        buf("th_v_template", smpl_data["v_template"].r)
        buf("th_shapedirs", smpl_data["shapedirs"].r)
        buf("th_posedirs", smpl_data["posedirs"].r)
        buf("th_J_regressor", smpl_data["J_regressor"].toarray())
        buf("th_weights", smpl_data["weights"].r)
        buf("th_hands_mean", smpl_data["hands_mean"])
        buf("th_comps", smpl_data["hands_components"])
        self.parents = [None] + [int(p) for p in smpl_data["kintree_table"][0].tolist()[1:]]
        self.tips = M.TIPS["manopth"][side]

    def forward(self, th_pose_coeffs, th_betas):
        B, dt = th_pose_coeffs.shape[0], th_pose_coeffs.dtype
        hand = th_pose_coeffs[:, 3:48] @ self.th_comps + self.th_hands_mean
        R = _torch_quat_rodrigues(torch.cat([th_pose_coeffs[:, :3], hand], 1).reshape(-1, 3)).view(B, 16, 3, 3)
        vs = self.th_v_template + torch.einsum("vck,bk->bvc", self.th_shapedirs, th_betas)
        J = torch.einsum("jv,bvc->bjc", self.th_J_regressor, vs)
        vp = vs + torch.einsum("vcp,bp->bvc", self.th_posedirs, (R[:, 1:] - torch.eye(3, dtype=dt)).reshape(B, -1))
        G = []
        for k, p in enumerate(self.parents):
            top = torch.cat([R[:, k], (J[:, k] if p is None else J[:, k] - J[:, p])[:, :, None]], 2)
            Mk = torch.cat([top, torch.tensor([0, 0, 0, 1], dtype=dt).expand(B, 1, 4)], 1)
            G.append(Mk if p is None else G[p] @ Mk)
        G = torch.stack(G, 1)
        A_ = G - torch.cat([torch.zeros(B, 16, 4, 3, dtype=dt), G @ F.pad(J, (0, 1))[..., None]], 3)
        Tv = torch.einsum("vk,bkij->bvij", self.th_weights, A_)
        v = (Tv[..., :3, :3] @ vp[..., None])[..., 0] + Tv[..., :3, 3]
        return v, torch.cat([G[:, :, :3, 3], v[:, list(self.tips)]], 1)[:, list(M.MANOPTH21_FROM_MANO)]


class DynamicFusionModule(nn.Module):
    def __init__(self, right, left, pose_feat, shape_feat, neurons, coord_change_mat=None):
        super().__init__()
        sizes, layers = [pose_feat] + list(neurons), []
        for a, b in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(a, b), nn.LeakyReLU()]
        self.mano_base_layer = nn.Sequential(*layers)
        self.pose_reg, self.shape_reg = nn.Linear(sizes[-1], 96), nn.Linear(shape_feat, 10)
        self.fw_dynamic_pose_reg, self.bw_dynamic_pose_reg = nn.Linear(sizes[-1], 96), nn.Linear(sizes[-1], 96)
        self.confidence_reg = nn.Linear(sizes[-1], 1)
        self.mano_layer_right, self.mano_layer_left = right, left
        if coord_change_mat is not None:  # the official get_model passes diag(1, -1, -1)
            self.register_buffer("coord_change_mat", coord_change_mat)
        else:
            self.coord_change_mat = None

    def mano_transform(self, side, aa, shape):  # per element, as the official loop
        vs, js = zip(
            *[
                (self.mano_layer_right if int(s) == 0 else self.mano_layer_left)(aa[i : i + 1], shape[i : i + 1])
                for i, s in enumerate(side)
            ]
        )
        return torch.cat(vs), torch.cat(js)

    @staticmethod
    def decode(six):
        R = rot6d2mat(six.reshape(-1, 6)).view(-1, 16, 3, 3)
        return R, mat2aa(R.view(-1, 3, 3)).reshape(-1, 48)

    def center(self, shape, p6, dfw, dbw, conf, side, B, T):  # FUSION-5
        c, e = T // 2, p6.view(B, T, 96)
        fw = e[:, :c] + dfw.view(B, T, 96)[:, :c].flip(1).cumsum(1).flip(1)
        bw = e[:, c + 1 :] + dbw.view(B, T, 96)[:, c + 1 :].cumsum(1)
        fused = (torch.cat([fw, e[:, c : c + 1], bw], 1) * torch.softmax(conf.view(B, T, 1), 1)).sum(1)
        R, aa = self.decode(fused)
        v, j = self.mano_transform(side.view(B, T).mean(1), aa, shape)  # a float side (long raises)
        return R, aa, v, j

    def forward(self, pose_feat, shape_feat, mano_side=None, roots3d=None, batch=None, T=None):
        B = batch
        h = self.mano_base_layer(pose_feat)
        shape = self.shape_reg(shape_feat)
        shape_bt = shape.unsqueeze(1).repeat(1, T, 1).flatten(0, 1)
        p6, conf = self.pose_reg(h), self.confidence_reg(h)
        dfw, dbw = self.fw_dynamic_pose_reg(h), self.bw_dynamic_pose_reg(h)
        R, aa, v, j = self.center(shape, p6, dfw, dbw, conf, mano_side, B, T)
        if roots3d is not None:
            r = roots3d.view(B, T, 3)[:, T // 2 : T // 2 + 1]
            v, j = v + r, j + r
            if self.coord_change_mat is not None:
                v, j = v @ self.coord_change_mat, j @ self.coord_change_mat
            return {
                "verts3d": v,
                "joints3d": j,
                "mano_shape": shape,
                "mano_pose": R,
                "mano_pose_aa": aa,
                "confidences": torch.softmax(conf.view(B, T), 1),
            }
        out = {"t_verts3d": v, "t_joints3d": j, "t_mano_pose": R, "mano_shape": shape_bt}
        for pre, six in (("", p6), ("fw_", p6 + dfw), ("bw_", p6 + dbw)):
            Rk, aak = self.decode(six)
            vk, jk = self.mano_transform(mano_side, aak, shape_bt)
            out.update(
                {
                    f"{pre}verts3d": vk,
                    f"{pre}joints3d": jk,
                    f"{pre}mano_pose": Rk,
                    f"expanded_{pre}mano_pose_aa": aak.view(B, T, 48),
                }
            )
        return out


class DeformerNet(nn.Module):
    """The official DeformerNet layout and calling contract: base_net (FPN-ResNet50 at the config's
    widths), ops.roi_align at 1/4 on P2, the head; net_forward takes images and boxes."""

    def __init__(self, cfg, models, eps=None, float32_pos=False, coord_change_mat=None, pretrained=True):
        super().__init__()
        if pretrained:
            raise RuntimeError("pretrained=True downloads torchvision's ImageNet ResNet-50: pass pretrained=False")
        C, ff, J = cfg.channels, cfg.dim_feedforward, cfg.num_joints
        self.r = self.out_res = cfg.roi_res
        self.base_net = ListFPN(cfg.backbone_base, C)
        self.position_embedding = PositionEmbeddingSine2D(C // 2, float32_pos)
        self.hand_query_embed = nn.Embedding(1, C)
        self.hand_transformer = Transformer(C, cfg.num_heads, cfg.spatial_layers, ff, eps or {})
        self.temporal_position_embedding = PositionEmbeddingSine1D(C, float32_pos)
        self.temporal_hand_transformer_encoder = TransformerEncoder(
            [TransformerEncoderLayer(C, cfg.temporal_heads, ff) for _ in range(cfg.temporal_layers)]
        )
        self.temporal_hand_query_embed = nn.Embedding(1, C)
        self.temporal_hand_transformer_decoder = TransformerDecoder(
            [TransformerDecoderLayer(C, cfg.num_heads, ff) for _ in range(cfg.temporal_layers)], C, False
        )
        self.hand_hm_embed = MLP(C, C, J, 3)
        self.hand_hm_layer = HandHeatmapLayer(cfg.roi_res, J)
        layers = {s: ManoLayer(A.official_mano_arrays(m), s) for s, m in models.items()}
        self.mano_branch = DynamicFusionModule(
            layers.get("right"), layers.get("left"), C + 2 * J, C, cfg.mano_neurons, coord_change_mat
        )

    def net_forward(self, imgs, bbox_hand, mano_side=None, mano_params=None, roots3d=None, coverage=None):
        B, T = imgs.shape[:2]
        imgs, bbox_hand = imgs.flatten(0, 1), bbox_hand.flatten(0, 1)  # both required
        p2 = self.base_net(imgs)[0]  # always run (the FPN returns a one-element list)
        idx = torch.arange(B * T).float().view(-1, 1)  # float32 frame index, as the official code
        x = ops.roi_align(
            p2, torch.cat((idx, bbox_hand), 1), output_size=(self.r, self.r), spatial_scale=0.25, sampling_ratio=-1
        )
        return self.head(x, B, T, mano_side.flatten(0, 1), roots3d)

    def head(self, x, B, T, side, roots3d):  # x (B*T, C, r, r) ROI features, side (B*T,) float
        hs, memory = self.hand_transformer(x, None, self.hand_query_embed.weight, self.position_embedding(x))
        hm = self.hand_hm_embed(memory).permute(1, 2, 0).reshape(B * T, -1, self.r, self.r)
        joints2d = self.hand_hm_layer(hm)
        f = hs.squeeze(2)[-1].view(B, T, -1).permute(0, 2, 1)  # B x C x T
        tpos = self.temporal_position_embedding(f).permute(2, 0, 1)
        tmem = self.temporal_hand_transformer_encoder(f.permute(2, 0, 1), tpos)  # T x B x C
        q = self.temporal_hand_query_embed.weight.unsqueeze(1).repeat(1, B, 1)
        shape_feat = self.temporal_hand_transformer_decoder(torch.zeros_like(q), tmem, tpos, q)[0, 0]
        pose_feat = torch.cat([tmem.permute(1, 0, 2).flatten(0, 1), joints2d.flatten(1)], 1)
        pred = self.mano_branch(
            pose_feat,
            shape_feat,
            mano_side=side,
            batch=B,
            T=T,
            roots3d=None if roots3d is None else roots3d.flatten(0, 1),
        )
        return joints2d, [pred], None


COORD_CHANGE = torch.diag(torch.tensor([1.0, -1.0, -1.0]))  # what the official get_model passes


def build(cfg, models, **kw):
    """DeformerNet as the official code constructs it: pretrained=False, coord_change_mat diag(1, -1, -1)."""
    if cfg.fusion != "center" or cfg.mano_preset != "deformer_dexycb":
        raise NotImplementedError("the official DeformerNet has centre fusion and this test layer is DexYCB's")
    kw.setdefault("coord_change_mat", COORD_CHANGE.clone())
    return DeformerNet(cfg, models, pretrained=False, **kw)


class RoisDeformerNet(DeformerNet):
    """A rewrite whose net_forward starts at the ROI features and says so (`takes_rois`, PORT-14)."""

    takes_rois = True

    def net_forward(self, rois, bbox_hand=None, mano_side=None, mano_params=None, roots3d=None, coverage=None):
        B, T = rois.shape[:2]
        return self.head(rois.flatten(0, 1), B, T, mano_side.flatten(0, 1), roots3d)

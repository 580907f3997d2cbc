"""A torch float64 assembly of the official DeformerNet, from torch.nn modules with the official
state_dict names, for the model cross-checks. Written from the architecture description
(spec/model.md), sequence-first like the official code. `forward(rois, side, roots3d, train)` is
the head alone; `net_forward(imgs, bbox_hand, mano_side=..., roots3d=...)` keeps the official
calling contract (spec/porting.md PORT-13): the boxes required, `base_net` always run (build with
`backbone=True`), the crop through this module's `ops.roi_align` (a stand-in for torchvision.ops:
the adapter's roi_align), a float side averaged with `.view(B, T).mean(1)`."""

import types

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from deformer_ref import mano as M
from deformer_ref.adapters import torch as A
from tests.crosscheck.test_smplx_mano import _torch_manopth_layer
from tests.crosscheck.test_torch_transformer import _torch_sine
from tests.crosscheck.torch_fpn import ListFPN
from tests.crosscheck.torch_ref import DecLayer, EncLayer

ops = types.SimpleNamespace(roi_align=A.roi_align)  # the torchvision.ops stand-in (PORT-16)


class Stack(nn.Module):
    def __init__(self, n, e, h, ff, decoder, norm):
        super().__init__()
        self._layers = [(DecLayer if decoder else EncLayer)(e, h, ff) for _ in range(n)]
        self.layers = nn.ModuleList([l_.m for l_ in self._layers])
        if norm:
            self.norm = nn.LayerNorm(e)


def rot6d2mat(x):
    a1, a2 = x[:, 0:3], x[:, 3:6]
    b1 = F.normalize(a1)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1)
    return torch.stack((b1, b2, torch.cross(b1, b2, dim=1)), dim=-1)


def mat2aa(R, eps=1e-6):
    """torchgeometry's masked quaternion route, then quat -> axis-angle, NaN -> 0."""
    Rt = R.transpose(1, 2)
    d2, d0d1, d0nd1 = Rt[:, 2, 2] < eps, Rt[:, 0, 0] > Rt[:, 1, 1], Rt[:, 0, 0] < -Rt[:, 1, 1]
    t0 = 1 + Rt[:, 0, 0] - Rt[:, 1, 1] - Rt[:, 2, 2]
    t1 = 1 - Rt[:, 0, 0] + Rt[:, 1, 1] - Rt[:, 2, 2]
    t2 = 1 - Rt[:, 0, 0] - Rt[:, 1, 1] + Rt[:, 2, 2]
    t3 = 1 + Rt[:, 0, 0] + Rt[:, 1, 1] + Rt[:, 2, 2]
    q0 = torch.stack([Rt[:, 1, 2] - Rt[:, 2, 1], t0, Rt[:, 0, 1] + Rt[:, 1, 0], Rt[:, 2, 0] + Rt[:, 0, 2]], -1)
    q1 = torch.stack([Rt[:, 2, 0] - Rt[:, 0, 2], Rt[:, 0, 1] + Rt[:, 1, 0], t1, Rt[:, 1, 2] + Rt[:, 2, 1]], -1)
    q2 = torch.stack([Rt[:, 0, 1] - Rt[:, 1, 0], Rt[:, 2, 0] + Rt[:, 0, 2], Rt[:, 1, 2] + Rt[:, 2, 1], t2], -1)
    q3 = torch.stack([t3, Rt[:, 1, 2] - Rt[:, 2, 1], Rt[:, 2, 0] - Rt[:, 0, 2], Rt[:, 0, 1] - Rt[:, 1, 0]], -1)
    m = [(d2 & d0d1), (d2 & ~d0d1), (~d2 & d0nd1), (~d2 & ~d0nd1)]
    m = [x.to(R.dtype)[:, None] for x in m]
    q = q0 * m[0] + q1 * m[1] + q2 * m[2] + q3 * m[3]
    q = q / torch.sqrt(t0[:, None] * m[0] + t1[:, None] * m[1] + t2[:, None] * m[2] + t3[:, None] * m[3]) * 0.5
    s2 = (q[:, 1:] ** 2).sum(-1)
    s = torch.sqrt(s2)
    c = q[:, 0]
    two = 2 * torch.where(c < 0, torch.atan2(-s, -c), torch.atan2(s, c))
    k = torch.where(s2 > 0, two / s, 2 * torch.ones_like(s))
    aa = q[:, 1:] * k[:, None]
    aa[torch.isnan(aa)] = 0.0
    return aa


class TorchDeformer(nn.Module):
    def __init__(self, cfg, models, dtype=torch.float64, coord_change_mat="official", pretrained=False, backbone=False):
        super().__init__()
        if pretrained:
            raise RuntimeError("pretrained=True downloads ImageNet weights: pass pretrained=False")
        self.dtype = dtype
        if backbone:
            self.base_net = ListFPN(cfg.backbone_base, cfg.channels)
        C, ff, J = cfg.channels, cfg.dim_feedforward, cfg.num_joints
        self.cfg, self.models = cfg, models
        self.hand_query_embed = nn.Embedding(1, C)
        self.hand_transformer = nn.Module()
        self.hand_transformer.encoder = Stack(cfg.spatial_layers, C, cfg.num_heads, ff, False, False)
        self.hand_transformer.decoder = Stack(cfg.spatial_layers, C, cfg.num_heads, ff, True, True)
        self.temporal_hand_transformer_encoder = Stack(cfg.temporal_layers, C, cfg.temporal_heads, ff, False, False)
        self.temporal_hand_query_embed = nn.Embedding(1, C)
        self.temporal_hand_transformer_decoder = Stack(cfg.temporal_layers, C, cfg.num_heads, ff, True, True)
        self.hand_hm_embed = nn.Module()
        self.hand_hm_embed.layers = nn.ModuleList([nn.Linear(C, C), nn.Linear(C, C), nn.Linear(C, J)])
        self.hand_hm_layer = nn.Module()
        self.hand_hm_layer.betas = nn.Parameter(torch.ones(J, 1))
        mb = nn.Module()
        sizes = [C + 2 * J] + list(cfg.mano_neurons)
        layers = []
        for a, b in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(a, b), nn.LeakyReLU()]
        mb.mano_base_layer = nn.Sequential(*layers)
        mb.pose_reg = nn.Linear(sizes[-1], 96)
        mb.shape_reg = nn.Linear(C, 10)
        mb.fw_dynamic_pose_reg = nn.Linear(sizes[-1], 96)
        mb.bw_dynamic_pose_reg = nn.Linear(sizes[-1], 96)
        mb.confidence_reg = nn.Linear(sizes[-1], 1)
        if isinstance(coord_change_mat, str):  # what the official get_model passes
            coord_change_mat = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
        if coord_change_mat is None:
            mb.coord_change_mat = None
        else:
            mb.register_buffer("coord_change_mat", coord_change_mat.clone())
        self.mano_branch = mb
        self.to(dtype).eval()

    def mano(self, side, aa, shape):
        out_v, out_j = [], []
        for i in range(aa.shape[0]):
            name = "right" if int(side[i]) == 0 else "left"
            v, j = _torch_manopth_layer(
                self.models[name],
                aa[i : i + 1],
                shape[i : i + 1],
                None,
                45,
                False,
                M.TIPS["manopth"][name],
                False,
                None,
            )
            out_v.append(v)
            out_j.append(j)
        return torch.cat(out_v), torch.cat(out_j)

    def decode(self, six):
        R = rot6d2mat(six.reshape(-1, 6)).reshape(-1, 16, 3, 3)
        return R, mat2aa(R.reshape(-1, 3, 3)).reshape(-1, 48)

    def forward(self, feats, side, roots3d=None, train=False):
        B, T, C, H, W = feats.shape
        x = feats.flatten(0, 1)
        src = x.flatten(2).permute(2, 0, 1)  # HW x BT x C
        pos = _torch_sine(H, W, C // 2).to(self.dtype).reshape(H * W, 1, C)
        mem = src
        for layer in self.hand_transformer.encoder._layers:
            mem = layer(mem, pos)
        dec = self.hand_transformer.decoder
        q = self.hand_query_embed.weight.unsqueeze(1).repeat(1, B * T, 1)
        tgt = torch.zeros_like(q)
        inter = []
        for layer in dec._layers:
            tgt = layer(tgt, mem, pos, q)
            inter.append(dec.norm(tgt))
        hs = inter[-1][0]  # BT x C
        hm = mem
        for i, lin in enumerate(self.hand_hm_embed.layers):
            hm = F.relu(lin(hm)) if i < 2 else lin(hm)
        hm = hm.permute(1, 2, 0).reshape(B * T, 21, H * W) * self.hand_hm_layer.betas
        heat = torch.softmax(hm, dim=2).view(-1, 21, H, W)
        vv, uu = torch.meshgrid(torch.arange(H, dtype=self.dtype), torch.arange(W, dtype=self.dtype), indexing="ij")
        j2d = torch.stack(((heat * (uu + 0.5) / W).sum((2, 3)), (heat * (vv + 0.5) / H).sum((2, 3))), dim=2)
        f = hs.view(B, T, C).permute(1, 0, 2)  # T x B x C
        tpos = _torch_sine(T, 1, C)[:, 0, :C].to(self.dtype).reshape(T, 1, C)
        for layer in self.temporal_hand_transformer_encoder._layers:
            f = layer(f, tpos)
        tq = self.temporal_hand_query_embed.weight.unsqueeze(1).repeat(1, B, 1)
        tt = torch.zeros_like(tq)
        td = self.temporal_hand_transformer_decoder
        for layer in td._layers:
            tt = layer(tt, f, tpos, tq)
        shape_feat = td.norm(tt)[0]  # B x C
        pose_in = torch.cat([f.permute(1, 0, 2).flatten(0, 1), j2d.flatten(1)], 1)
        mb = self.mano_branch
        feat = mb.mano_base_layer(pose_in)
        shape = mb.shape_reg(shape_feat)
        shape_bt = shape.unsqueeze(1).repeat(1, T, 1).flatten(0, 1)
        p6, dfw, dbw = mb.pose_reg(feat), mb.fw_dynamic_pose_reg(feat), mb.bw_dynamic_pose_reg(feat)
        conf = mb.confidence_reg(feat)
        c = T // 2
        e = p6.view(B, T, 96)
        fw = e[:, :c] + dfw.view(B, T, 96)[:, :c].flip(dims=[1]).cumsum(1).flip(dims=[1])
        bw = e[:, c + 1 :] + dbw.view(B, T, 96)[:, c + 1 :].cumsum(1)
        allp = torch.cat([fw, e[:, c : c + 1], bw], 1)
        w = torch.softmax(conf.view(B, T, 1), dim=1)
        fused = (allp * w).sum(1)
        t_rot, t_aa = self.decode(fused)
        t_side = side.view(B, T).to(self.dtype).mean(1)  # the head also takes integer sides
        tv, tj = self.mano(t_side, t_aa, shape)
        out = {"joints2d": j2d.view(B, T, 21, 2)}
        if not train:
            cc = mb.coord_change_mat
            r = roots3d.view(B, T, 3)[:, c : c + 1]
            tv, tj = tv + r, tj + r
            out.update(
                verts3d=tv if cc is None else tv.matmul(cc),
                joints3d=tj if cc is None else tj.matmul(cc),
                mano_shape=shape,
                mano_pose=t_rot,
                mano_pose_aa=t_aa,
                confidences=torch.softmax(conf.view(B, T), 1),
            )
            return out
        sides = side.flatten()
        for pre, six in (("", p6), ("fw_", p6 + dfw), ("bw_", p6 + dbw)):
            R, aa = self.decode(six)
            v, j = self.mano(sides, aa, shape_bt)
            out.update(
                {
                    f"{pre}verts3d": v.view(B, T, 778, 3),
                    f"{pre}joints3d": j.view(B, T, 21, 3),
                    f"{pre}mano_pose": R.view(B, T, 16, 3, 3),
                    f"expanded_{pre}mano_pose_aa": aa.view(B, T, 48),
                }
            )
        out.update(mano_shape=shape_bt.view(B, T, 10), t_verts3d=tv, t_joints3d=tj, t_mano_pose=t_rot)
        return out

    def net_forward(self, imgs, bbox_hand, mano_side=None, mano_params=None, roots3d=None, coverage=None):
        """The official entry point: images (B, T, 3, H, W), boxes (B, T, 4) required, float side."""
        B, T = imgs.shape[:2]
        bbox_hand = bbox_hand.flatten(0, 1)
        p2 = self.base_net(imgs.flatten(0, 1))[0]  # always run; the FPN returns [P2]
        rows = torch.cat((torch.arange(B * T).float().view(-1, 1), bbox_hand), dim=1)
        r = self.cfg.roi_res
        rois = ops.roi_align(p2, rows, output_size=(r, r), spatial_scale=1.0 / 4.0, sampling_ratio=-1)
        mano_side.view(B, T).mean(1)  # the official centre prediction's average: a long side raises here
        return self(rois.view(B, T, *rois.shape[1:]), mano_side, roots3d, train=roots3d is None)


def state_dict_numpy(module, prefix="honet.module."):
    sd = {prefix + k: v.detach().numpy().copy() for k, v in module.state_dict().items()}
    sd[prefix + "hand_hm_layer.uu"] = np.zeros((4, 4))  # buffers of a real checkpoint: ignored
    sd[prefix + "base_net.layer0.1.num_batches_tracked"] = np.array(3)  # a backbone BN counter: dropped
    sd[prefix + "mano_branch.coord_change_mat"] = np.diag([1.0, -1, -1])
    return sd


def load_numpy(module, params):
    """Strict, except the backbone when the params have none and the coord_change_mat buffer."""
    missing, unexpected = module.load_state_dict(
        {k: torch.tensor(v, dtype=module.dtype) for k, v in params.items()}, strict=False
    )
    assert not unexpected, unexpected
    assert all(k.startswith("base_net.") or k.endswith("coord_change_mat") for k in missing), missing
    return module

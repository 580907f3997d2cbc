"""GRU / motion discriminator against torch.nn.GRU and a torch assembly of VIBE's pooling; losses
against their torch formulas (float64)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from deformer_ref import discriminator as D
from deformer_ref import losses
from tests.crosscheck.torch_ref import load_torch, n, t
from tests.test_discriminator import disc_params, gru_params

load_torch()


@pytest.mark.parametrize("layers", [1, 2])
@pytest.mark.parametrize("bi", [False, True])
@pytest.mark.parametrize("with_h0", [False, True])
def test_gru_vs_torch(rng, layers, bi, with_h0):
    I, H, B, T = 5, 7, 3, 6
    p = gru_params(rng, I, H, layers, bi)
    g = torch.nn.GRU(I, H, num_layers=layers, bidirectional=bi).double()
    g.load_state_dict({k: t(v) for k, v in p.items()})
    x = rng.normal(size=(B, T, I))
    h0 = rng.normal(size=(layers * (2 if bi else 1), B, H)) if with_h0 else None
    with torch.no_grad():
        to, th = g(t(x).transpose(0, 1), None if h0 is None else t(h0))
    o, h = D.gru(x, p, layers, bidirectional=bi, h0=h0)
    assert np.abs(o - n(to.transpose(0, 1))).max() <= 1e-12
    assert np.abs(h - n(th)).max() <= 1e-12


@pytest.mark.parametrize("pool", ["attention", "concat", "last"])
@pytest.mark.parametrize("bi", [False, True])
def test_motion_discriminator_vs_torch(rng, pool, bi):
    H, L = 16, 2
    p = disc_params(rng, H=H, L=L, bi=bi, pool=pool)
    g = torch.nn.GRU(46, H, num_layers=L, bidirectional=bi).double()
    g.load_state_dict({k[4:]: t(v) for k, v in p.items() if k.startswith("gru.")})
    F = H * (2 if bi else 1)
    att = (
        torch.nn.Sequential(
            torch.nn.Linear(F, F),
            torch.nn.Tanh(),
            torch.nn.Dropout(0.2),
            torch.nn.Linear(F, F),
            torch.nn.Tanh(),
            torch.nn.Dropout(0.2),
            torch.nn.Linear(F, 1),
            torch.nn.Tanh(),
            torch.nn.Dropout(0.2),
        )
        .double()
        .eval()
    )
    att.load_state_dict({k[len("attention.attention.") :]: t(v) for k, v in p.items() if k.startswith("attention.")})
    fc = torch.nn.Linear(2 * F if pool == "concat" else F, 1).double()
    fc.load_state_dict({"weight": t(p["fc.weight"]), "bias": t(p["fc.bias"])})
    m = rng.normal(size=(4, 7, 46))
    with torch.no_grad():
        out, _ = g(t(m).permute(1, 0, 2))  # (T, B, F), sequence-first like VIBE
        if pool == "attention":
            o = out.permute(1, 0, 2)
            s = torch.softmax(att(o).squeeze(-1), dim=-1)
            y = fc((o * s.unsqueeze(-1)).sum(1))
        elif pool == "concat":
            o = torch.relu(out)
            avg = torch.nn.functional.adaptive_avg_pool1d(o.permute(1, 2, 0), 1).squeeze(-1)
            mx = torch.nn.functional.adaptive_max_pool1d(o.permute(1, 2, 0), 1).squeeze(-1)
            y = fc(torch.cat([avg, mx], 1))
        else:
            y = fc(out[-1])
    ours = D.motion_discriminator(m, p, bidirectional=bi, feature_pool=pool)
    assert np.abs(ours - n(y)).max() <= 1e-12


def test_losses_vs_torch_formulas(rng):
    p, g = rng.normal(size=(2, 3, 778, 3)), rng.normal(size=(2, 3, 778, 3))
    e2 = torch.sum((t(p) - t(g)) ** 2, dim=-1)
    official = torch.mean(torch.sum(e2**2, dim=-1) / torch.sum(e2, dim=-1)).item()
    assert abs(losses.max_mse(p, g) - official) <= 1e-12 * official
    assert abs(losses.mse(p, g) - torch.nn.functional.mse_loss(t(p), t(g)).item()) <= 1e-15
    gt = rng.uniform(-0.2, 1, size=(6, 21, 2))
    pr = rng.normal(size=(6, 21, 2))
    mask = t(gt) > 0
    ref = 100 * torch.nn.functional.mse_loss(t(pr)[mask], t(gt)[mask]).item()
    assert abs(losses.joint2d_loss(pr, gt, weight=100) - ref) <= 1e-12 * ref
    d = rng.normal(size=(5, 1))
    assert abs(losses.lsgan_generator_loss(d) - (torch.sum((t(d) - 1) ** 2) / 5).item()) <= 1e-14
    assert torch.isnan(torch.mean(torch.sum(e2[:1, :1] * 0, -1) / torch.sum(e2[:1, :1] * 0, -1)))  # official NaN
    assert losses.max_mse(p[:1, :1], p[:1, :1]) == 0.0  # oracle: the limit (errata E-8)

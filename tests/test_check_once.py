"""Check once at the face: a public function validates its arguments once, then computes on the
checked arrays (internal callers use the components' pure functions). Counted with a wrapper on
every function of deformer_ref._checks, so a re-validation creeping back in shows up here."""

import functools
import inspect

import numpy as np
import pytest

from deformer_ref import _checks, attention, losses, mano, model, params

TINY = model.DeformerConfig.tiny()


@pytest.fixture
def count_checks(monkeypatch):
    """Wrap every function defined in deformer_ref._checks (private ones too); returns the counter."""
    calls = {"n": 0}
    for name, fn in list(vars(_checks).items()):
        if inspect.isfunction(fn) and fn.__module__ == _checks.__name__:

            def counted(*args, _fn=fn, **kwargs):
                calls["n"] += 1
                return _fn(*args, **kwargs)

            monkeypatch.setattr(_checks, name, functools.wraps(fn)(counted))
    return calls


def test_counter_sees_the_checks(count_checks):  # the wrapper is live: one public call is counted
    _checks.as_float(np.zeros(2), "x")
    assert count_checks["n"] == 1


def test_tiny_model_forward_checks_once(count_checks):
    p = params.init_params(TINY, seed=0)
    models = {"right": mano.synthetic("right"), "left": mano.synthetic("left")}
    x = np.random.default_rng(0).normal(size=(2, 7, TINY.channels, TINY.roi_res, TINY.roi_res))
    count_checks["n"] = 0
    model.forward(x, p, TINY, models, roots3d=np.zeros((2, 7, 3)))
    assert count_checks["n"] <= 150, count_checks["n"]  # 1,094 when every layer re-checked its input


def test_small_multi_head_attention_checks_once(count_checks, rng):
    E = 16
    p = {
        "in_proj_weight": rng.normal(size=(3 * E, E)),
        "in_proj_bias": rng.normal(size=3 * E),
        "out_proj.weight": rng.normal(size=(E, E)),
        "out_proj.bias": rng.normal(size=E),
    }
    x = rng.normal(size=(2, 5, E))
    count_checks["n"] = 0
    attention.multi_head_attention(x, x, x, p, 4)
    assert count_checks["n"] <= 15, count_checks["n"]  # 35 before


def test_mano_loss_checks_each_pair_once(count_checks, rng):
    def frame():
        return {
            "verts3d": rng.normal(size=(2, 20, 3)),
            "joints3d": rng.normal(size=(2, 21, 3)),
            "mano_pose": rng.normal(size=(2, 16, 3, 3)),
            "mano_shape": rng.normal(size=(2, 10)),
        }

    gt, preds = frame(), [frame() for _ in range(3)]
    count_checks["n"] = 0
    losses.mano_loss(preds, gt)
    # loss_base (1) and gt's 4 arrays once (4); per pred, each term's pair once: the pred's checks
    # (maxMSE 3, mse 2) and the checked target's no-op cast (1), 4 + 4 + 3 + 3: 5 + 3 * 14 = 47
    # (49 through the public losses, which also re-checked reduction per term)
    assert count_checks["n"] <= 47, count_checks["n"]

"""Invariants of posenc (spec/posenc.md), INV-13..14 in spec/invariants.md."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from ._core import invariant
from ._draw import a64, close


def _pairs_unit(pe, ctx, what):
    close(
        pe[..., 0::2] ** 2 + pe[..., 1::2] ** 2,
        np.ones(pe[..., 0::2].shape),
        ctx.tol(1e-5),
        what=f"{what}: sin^2 + cos^2 of channel pairs (2i, 2i+1)",
    )


_pos_kw = st.fixed_dictionaries(
    {
        "num_pos_feats": st.integers(1, 8).map(lambda f: 2 * f),
        "normalize": st.booleans(),
        "temperature": st.sampled_from([10.0, 1e4]),
    }
)


@invariant(
    "POS-3",
    "INV-13",
    "sine_2d_row_column_blocks",
    ["posenc.sine_2d"],
    hgt=st.integers(1, 8),
    wid=st.integers(1, 8),
    kw=_pos_kw,
)
def _(be, ctx, hgt, wid, kw):
    """POS-3: channels [0, F) depend on the row only, [F, 2F) on the column only; sine_2d(W, H) is the
    transpose with the blocks swapped; channel pairs are (sin, cos) of one angle."""
    pe = a64(be.posenc.sine_2d(hgt, wid, **kw))
    f = kw["num_pos_feats"]
    if pe.shape != (hgt, wid, 2 * f):
        raise AssertionError(f"shape {pe.shape}, expected {(hgt, wid, 2 * f)}")
    close(pe[:, :, :f], np.broadcast_to(pe[:, :1, :f], pe[:, :, :f].shape), ctx.tol(1e-6), what="y block along columns")
    close(pe[:, :, f:], np.broadcast_to(pe[:1, :, f:], pe[:, :, f:].shape), ctx.tol(1e-6), what="x block along rows")
    tr = a64(be.posenc.sine_2d(wid, hgt, **kw)).transpose(1, 0, 2)
    close(np.concatenate([tr[..., f:], tr[..., :f]], -1), pe, ctx.tol(1e-6), what="sine_2d(W, H) transposed, swapped")
    _pairs_unit(pe, ctx, "sine_2d")


@invariant(
    "POS-4",
    "INV-14",
    "sine_1d_pairs_and_first_frequency",
    ["posenc.sine_1d"],
    length=st.integers(1, 12),
    kw=_pos_kw,
)
def _(be, ctx, length, kw):
    """POS-1/2/4: channel pairs (2i, 2i+1) are (sin, cos) of p / T^(2i/F); the first pair is (sin p, cos p)
    with p = k (or k / (L + 1e-6) * 2 pi normalised), k = 1..L, the second of p / T^(2/F); values in [-1, 1]."""
    pe = a64(be.posenc.sine_1d(length, **kw))
    if pe.shape != (length, kw["num_pos_feats"]):
        raise AssertionError(f"shape {pe.shape}, expected {(length, kw['num_pos_feats'])}")
    _pairs_unit(pe, ctx, "sine_1d")
    k = np.arange(1, length + 1.0)
    p = k / (length + 1e-6) * 2 * np.pi if kw["normalize"] else k
    close(pe[:, :2], np.stack([np.sin(p), np.cos(p)], -1), ctx.tol(2e-6), what="first channel pair")
    f = kw["num_pos_feats"]
    if f >= 4:
        a = p / kw["temperature"] ** (2 / f)
        close(pe[:, 2:4], np.stack([np.sin(a), np.cos(a)], -1), ctx.tol(2e-6), what="second pair: p / T^(2/F)")
    assert np.all(np.abs(pe) <= 1 + ctx.tol(1e-6)), "a value outside [-1, 1]"

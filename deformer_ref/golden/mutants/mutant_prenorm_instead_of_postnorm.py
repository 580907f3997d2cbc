"""Transformer layers that apply pre-norm where post-norm is asked for (and the reverse)."""

from deformer_ref import transformer as T

from ._base import mutate


def enc(*a, normalize_before=False, **kw):
    return T.encoder_layer(*a, normalize_before=not normalize_before, **kw)


def dec(*a, normalize_before=False, **kw):
    return T.decoder_layer(*a, normalize_before=not normalize_before, **kw)


BACKEND = mutate(**{"transformer.encoder_layer": enc, "transformer.decoder_layer": dec})

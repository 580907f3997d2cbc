"""Build one-bug backends: the float32 self-backend with one function replaced."""

import copy
import types

import deformer_ref
from deformer_ref.golden import float32_backend as F32


def mutate(**replacements):
    """mutate(**{"discriminator.gru": fn}) -> backend; fn is wrapped to run in float32 like the rest."""
    be = types.SimpleNamespace(**{c: copy.copy(getattr(F32, c)) for c in deformer_ref.COMPONENTS})
    for path, fn in replacements.items():
        comp, name = path.split(".")
        setattr(getattr(be, comp), name, F32._wrap(fn))
    be._mutated = tuple(sorted(replacements))  # the replaced functions ("component.name")
    return be

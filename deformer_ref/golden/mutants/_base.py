"""Build one-bug backends: the float32 self-backend with one function replaced; @mutant declares one."""

import copy
import types

import deformer_ref

from ..runner import float32_backend as F32

CATALOGUE = {}  # name -> (backend, what): every @mutant of mutants/<component>.py


def mutate(**replacements):
    """mutate(**{"discriminator.gru": fn}) -> backend; fn is wrapped to run in float32 like the rest."""
    be = types.SimpleNamespace(**{c: copy.copy(getattr(F32, c)) for c in deformer_ref.COMPONENTS})
    for path, fn in replacements.items():
        comp, name = path.split(".")
        setattr(getattr(be, comp), name, F32._wrap(fn))
    be._mutated = tuple(sorted(replacements))  # the replaced functions ("component.name")
    return be


def mutant(path, also=None):
    """Decorator: `fn` replaces the function `path` ("nn.leaky_relu") of the float32 self-backend, and
    `also` ({path: fn}) more. The mutant is named by fn's name and described by its docstring's first
    line; the decorator returns the backend, so `deformer_ref.golden.mutants.<component>:<name>` loads it."""

    def deco(fn):
        name = fn.__name__
        if name in CATALOGUE:
            raise ValueError(f"duplicate mutant name {name!r}")
        be = mutate(**{path: fn}, **(also or {}))
        CATALOGUE[name] = (be, (fn.__doc__ or "").strip().splitlines()[0])
        return be

    return deco

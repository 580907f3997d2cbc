"""The suite's own realistic one-bug backends, one module per component as golden/cases/ (FILES).

Each mutant is declared with `@mutant` in mutants/<component>.py: the float32 self-backend with one
function replaced, named by the bug (`leaky_slope_02`), its docstring's first line saying what it is.
MUTANTS: name -> (backend, what), sorted by name; a mutant loads as the backend
`deformer_ref.golden.mutants.<component>:<name>`. `deformer-ref golden mutants` runs them all.
"""

import importlib

from ... import COMPONENTS
from ._base import CATALOGUE, mutant, mutate

__all__ = ["FILES", "MUTANTS", "mutant", "mutate"]

FILES = tuple(c for c in COMPONENTS if c != "params")  # params has no mutants of its own
for _name in FILES:
    importlib.import_module(f"{__name__}.{_name}")

MUTANTS = dict(sorted(CATALOGUE.items()))

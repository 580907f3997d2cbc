"""The mutant catalogue: realistic one-bug backends, and the kill rate of the golden cases."""
from __future__ import annotations

import importlib
import importlib.util
import pathlib
import sys
import time

from .commands import check


def load_mutants(directory):
    """Every mutant_*.py in `directory` (a package of one-bug backends) -> [(name, BACKEND, what)].

    The directory is imported as the package `deformer_ref_mutants`, so mutants may share helpers
    by relative imports; `what` is the first line of each module's docstring.
    """
    directory = pathlib.Path(directory).resolve()
    pkg = "deformer_ref_mutants"
    if pkg not in sys.modules or list(getattr(sys.modules[pkg], "__path__", [])) != [str(directory)]:
        for k in [k for k in sys.modules if k == pkg or k.startswith(pkg + ".")]:
            del sys.modules[k]
        spec = importlib.util.spec_from_file_location(pkg, directory / "__init__.py",
                                                      submodule_search_locations=[str(directory)])
        mod = importlib.util.module_from_spec(spec)
        sys.modules[pkg] = mod
        spec.loader.exec_module(mod)
    out = []
    for f in sorted(directory.glob("mutant_*.py")):
        mod = importlib.import_module(f"{pkg}.{f.stem}")
        out.append((f.stem[len("mutant_"):], mod.BACKEND, (mod.__doc__ or "").strip().splitlines()[0]))
    return out


def mutants(directory, golden_dir=None, profile="float32"):
    """[(name, killed, what, evidence)] for every mutant backend in `directory`."""
    rows = []
    for name, be, what in load_mutants(directory):
        t = time.perf_counter()
        rep = check(be, profile=profile, golden_dir=golden_dir)
        rows.append((name, bool(rep.failed), what, rep.failed[:3], time.perf_counter() - t))
    return rows

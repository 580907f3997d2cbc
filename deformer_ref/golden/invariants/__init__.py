"""The hypothesis invariant suite that users run against their own backend (spec/invariants.md).

    from deformer_ref.golden import invariants
    rep = invariants.run("my_pkg.backend", only="rotation", profile="float32", hypothesis_profile="ci")
    rep.passed, rep.failed, rep.skipped, rep.to_markdown(), rep.to_json()

Also `deformer-ref invariants BACKEND` and `pytest --deformer-backend=BACKEND --deformer-invariants`.
Needs hypothesis (the `test` extra). One module per component, as golden/cases/ (FILES): importing
them registers INV-1..49; each invariant is named by the spec ID it checks (`--only ATTN-6`).
"""

from __future__ import annotations

import importlib

from ..cases import FILES  # one module per component with cases (params has none)
from ._core import (
    HYPOTHESIS_PROFILES,
    INVARIANTS,
    PROFILES,
    Invariant,
    InvariantReport,
    InvariantResult,
    Proxy,
    Unsupported,
    repro_line,
    run,
    run_one,
    select,
)

for _name in FILES:
    importlib.import_module(f"{__name__}.{_name}")

__all__ = [
    "HYPOTHESIS_PROFILES",
    "INVARIANTS",
    "PROFILES",
    "Invariant",
    "InvariantReport",
    "InvariantResult",
    "Proxy",
    "Unsupported",
    "repro_line",
    "run",
    "run_one",
    "select",
]

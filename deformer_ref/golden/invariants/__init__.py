"""The hypothesis invariant suite that users run against their own backend (spec/invariants.md).

    from deformer_ref.golden import invariants
    rep = invariants.run("my_pkg.backend", only="rotation", profile="float32", hypothesis_profile="ci")
    rep.passed, rep.failed, rep.skipped, rep.to_markdown(), rep.to_json()

Also `deformer-ref invariants BACKEND` and `pytest --deformer-backend=BACKEND --deformer-invariants`.
Needs hypothesis (the `test` extra).
"""

from __future__ import annotations

from . import evaluation, frontend, geometry, hand, layers, sequence, temporal  # noqa: F401  (importing registers INV-1..49)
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

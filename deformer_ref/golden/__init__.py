"""Golden cases: one registry (cases/ per component), a self-contained store, verify / check /
regenerate / show, tolerance profiles, reports and a pytest plugin.
Spec: spec/golden-format.md, spec/tolerances.md."""

from .backends import BackendLoadError, load_backend
from .commands import RefusedWrite, check, regenerate, show, verify
from .registry import CASES, Case
from .report import NOT_PROVIDED, CaseResult, OutputResult, Report
from .store import StoreDamaged
from .userstore import write_store

__all__ = [
    "CASES",
    "Case",
    "Report",
    "CaseResult",
    "OutputResult",
    "NOT_PROVIDED",
    "check",
    "verify",
    "regenerate",
    "show",
    "load_backend",
    "BackendLoadError",
    "StoreDamaged",
    "RefusedWrite",
    "write_store",
]

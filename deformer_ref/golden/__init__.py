"""Golden cases: one registry, a byte-reproducible store, verify / check / calibrate / mutants,
tolerance profiles, and a pytest plugin. Spec: spec/golden-format.md, spec/tolerances.md."""
from .registry import CASES, Case
from .runner import Report, calibrate, check, load_backend, regenerate, show, verify

__all__ = ["CASES", "Case", "Report", "check", "verify", "regenerate", "show", "calibrate", "load_backend"]

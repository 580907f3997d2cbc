"""Golden cases: registry, store, verify/check, tolerances, report, pytest plugin."""

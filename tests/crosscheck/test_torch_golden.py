"""torch float32 (the official modules' arithmetic) passes the float32 profile on every case it implements."""

import pytest

pytest.importorskip("torch")

from deformer_ref import golden


def test_torch_float32_passes_float32_profile():
    rep = golden.check("tests.backends.torch32:BACKEND", profile="float32")
    assert rep.ok, [(r.id, r.message) for r in rep.results if r.status != "pass" and r.status != "skip"]
    assert len(rep.passed) >= 30

import os
import pathlib
import shutil
import sys
import types as _types

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from deformer_ref import cli as _cli
from deformer_ref.golden import store as _golden_store
from deformer_ref.golden.store import view as _golden_view

settings.register_profile(
    "ci", derandomize=True, max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("dev", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci" if os.environ.get("CI") else os.environ.get("HYPOTHESIS_PROFILE", "dev"))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def oracle_holds():
    """oracle_holds("ATTN-6", "INV-8", ...): run those invariants (by the spec ID they check or by INV-n) on
    the oracle under the float64 profile. A unit test whose property an invariant states reuses the
    invariant instead of restating it (spec/invariants.md INV-R6); tests of special cases and of
    independent routes stay tests."""
    import deformer_ref
    from deformer_ref.golden import invariants

    def run(*ids):
        rep = invariants.run(deformer_ref, only=",".join(ids), profile="float64", hypothesis_profile="ci")
        assert rep.passed and not rep.failed and not rep.skipped, rep.to_markdown()
        ran = {inv.spec for inv in invariants.select(",".join(ids))} | set(rep.passed)
        assert set(ids) <= ran, f"no invariant checks {set(ids) - ran}"
        return rep.passed

    return run


# ---- the store tests' fixtures (tests/test_store_integrity.py, tests/test_user_store.py)
@pytest.fixture
def copy(tmp_path):
    d = tmp_path / "store"
    shutil.copytree(_golden_store.default_dir(), d, ignore=shutil.ignore_patterns("large"))
    _golden_view.forget()
    return d


@pytest.fixture
def cli_run(capsys, monkeypatch):
    """deformer-ref in this process: (exit code, stdout, stderr); cwd= is where backends load from."""

    def run(*args, cwd=pathlib.Path(__file__).resolve().parents[1]):
        monkeypatch.chdir(cwd)
        capsys.readouterr()
        _golden_view.forget()
        rc = _cli.main(list(args))
        out, err = capsys.readouterr()
        return _types.SimpleNamespace(returncode=rc, stdout=out, stderr=err)

    return run


@pytest.fixture(autouse=True, scope="session")
def _torch_float64_default():
    """The cross-checks make their torch tensors in float64 by default. They used to set torch's
    process-wide default when imported, which leaked into anything importing them (the porting
    template tests/crosscheck/official_layout.py); now only the test session sets it, and puts it back."""
    torch = sys.modules.get("torch")  # collected cross-check modules imported it; otherwise nothing to set
    if torch is None:
        yield
        return
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)

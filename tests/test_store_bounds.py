"""A store's declared sizes never make a read allocate more than the file holds (GOLD-18, GOLD-21).

The read limit of a large or user store file is what its manifest declares (capped at 4 GiB), so
a manifest that inflates a shape must not make the reader allocate that limit: the file is read
for what it holds and the disagreement is store damage, also under a memory limit.
"""

import json
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from deformer_ref import golden
from deformer_ref.golden import store
from deformer_ref.golden.cases import declared, registry
from deformer_ref.golden.runner import commands

ROOT = pathlib.Path(__file__).resolve().parents[1]
LIMIT = 3 * 2**30  # address space: far below the 4 GiB a declared limit may reach

_RUN = """
import resource, runpy, sys
resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
sys.argv = ["deformer-ref"] + sys.argv[1:]
runpy.run_module("deformer_ref", run_name="__main__")
"""


def _limited(*args, cwd=ROOT):
    """deformer-ref *args in a subprocess limited to LIMIT bytes of address space, run in `cwd`."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(cwd)]))
    code = _RUN.format(limit=LIMIT)
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=cwd, timeout=300, env=env
    )


def _inflate_input(e):
    e["arrays"]["in/args/0"]["shape"] = [65536, 65536]


def _inflate_output(e):
    e["outputs"][0]["shape"] = [10**5, 10**5, 100]


def _extra_array(e):
    e["arrays"]["in/args/1"] = dict(e["arrays"]["in/args/0"], shape=[2**31])


@pytest.mark.skipif(not hasattr(os, "fork") or sys.platform == "darwin", reason="RLIMIT_AS is Linux's")
@pytest.mark.parametrize("edit", [_inflate_input, _inflate_output, _extra_array])
def test_an_inflated_declared_shape_is_store_damage_under_a_memory_limit(tmp_path, edit):
    d = tmp_path / "u"
    golden.write_store(d, {"small": ("nn.relu", [np.array([-1.0, 2.0])], {})})
    m = json.loads((d / store.MANIFEST).read_text())
    edit(m["cases"]["nn/small"])
    (d / store.MANIFEST).write_text(json.dumps(m))
    for args in (
        ("golden", "verify", "--golden-dir", str(d)),
        ("golden", "show", "nn/small", "--golden-dir", str(d)),
        ("check", "deformer_ref", "--golden-dir", str(d), "--profile", "float64"),
    ):
        p = _limited(*args)
        out = p.stdout + p.stderr
        assert p.returncode != 0, (args, out[-600:])
        assert "Traceback" not in out and "MemoryError" not in out, (args, out[-600:])
        assert "store damaged" in out or "bad shape" in out, (args, out[-600:])


def test_a_member_smaller_than_its_declared_shape_is_refused_before_it_is_read(tmp_path):
    """The zip entry's size must agree with the declared shape before the member is read."""
    d = tmp_path / "u"
    golden.write_store(d, {"small": ("nn.relu", [np.arange(4.0)], {})})
    m = json.loads((d / store.MANIFEST).read_text())
    m["cases"]["nn/small"]["arrays"]["in/args/0"]["shape"] = [400]
    (d / store.MANIFEST).write_text(json.dumps(m))
    a = store.Archive(d / "nn.npz", 1 << 20)
    with pytest.raises(store.StoreDamaged, match=r"bytes for a declared \(400,\)"):
        a.read("small/in/args/0", (400,), np.dtype("<f8"))


def test_verify_names_the_command_that_makes_a_missing_large_case(tmp_path, monkeypatch):
    """GOLD-18: a large case absent from large/ is made by --include-large --only <id> (with the
    --golden-dir given), not by a plain regenerate, which never writes large cases."""
    mk = lambda n: registry.Case(f"nn/{n}", "nn.relu", lambda rng: ([rng.normal(size=(3,))], {}), large=True)  # noqa: E731
    made, absent = mk("large_made_test"), mk("large_absent_test")
    monkeypatch.setattr(registry, "CASES", [k for k in registry.CASES if not k.large] + [made, absent])
    monkeypatch.setattr(declared, "DECLARED", dict(declared.DECLARED))
    d = tmp_path / "s"
    shutil.copytree(store.default_dir(), d, ignore=shutil.ignore_patterns("large"))
    assert golden.regenerate(only=made.id, include_large=True, golden_dir=d) == [made.id]
    commands.forget()
    rep = golden.verify(golden_dir=d, include_large=True)
    msg = next(r.message for r in rep.results if r.id == absent.id)
    assert f"deformer-ref golden regenerate --include-large --only {absent.id} --golden-dir {d}" in msg, msg
    assert made.id in rep.passed


def test_a_user_case_the_oracle_cannot_hold_in_memory_is_store_damage(tmp_path, monkeypatch):
    """GOLD-21: a user store's inputs are data; sizes too large for memory are the store's fault."""
    d = tmp_path / "u"
    golden.write_store(d, {"small": ("nn.relu", [np.array([-1.0, 2.0])], {})})

    def oom(*a, **k):
        raise MemoryError

    monkeypatch.setattr(registry, "oracle_function", lambda c: oom)
    commands.forget()
    rep = golden.verify(golden_dir=d)
    assert not rep.ok and rep.results[0].message.startswith("store damaged"), rep.results[0].message
    rep = golden.check({"nn": {"relu": lambda x: np.maximum(x, 0)}}, profile="float64", golden_dir=d)
    assert rep.results[0].status == "error" and rep.results[0].message.startswith("store damaged")

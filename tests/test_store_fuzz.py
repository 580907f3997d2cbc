"""Fuzz of the store readers (spec/golden-format.md GOLD-11, GOLD-13, GOLD-15..17): random edits of
a small store's manifest (values changed, keys dropped or added, types swapped, sizes blown up).
Every edit is either harmless or reported; verify, check and show never crash, and a wrong
backend never passes a case."""

import copy as copy_mod
import json
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import deformer_ref
from deformer_ref.golden import store
from deformer_ref.golden.cases import registry
from deformer_ref.golden.runner import commands

IDS = ["attention/mha_self", "nn/relu", "posenc/sine_2d_rectangular", "roi/", "model/tiny_eval_intermediates"]


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    ids = [c.id for c in registry.select(",".join(IDS))]
    ids = [i for i in ids if not i.startswith("roi/")] + [i for i in ids if i.startswith("roi/")][:1]
    d = tmp_path_factory.mktemp("small") / "store"
    commands.regenerate(only=",".join(ids), golden_dir=d)
    return d, ids


def _shifted(v):
    """The oracle's result with every float array moved by 0.5: a wrong backend."""
    if isinstance(v, dict):
        return {k: _shifted(x) for k, x in v.items()}
    if isinstance(v, tuple) and hasattr(v, "_fields"):
        return type(v)(*[_shifted(x) for x in v])
    if isinstance(v, (tuple, list)):
        return type(v)(_shifted(x) for x in v)
    a = np.asarray(v)
    return a + 0.5 if a.dtype.kind == "f" else v


class Wrong:
    """deformer_ref with every function's float outputs shifted."""

    def __init__(self, obj=deformer_ref):
        self._obj = obj

    def __getattr__(self, name):
        if name == "set_profile":
            return None
        x = getattr(self._obj, name)
        if callable(x) and not isinstance(x, type):
            return lambda *a, **k: _shifted(x(*a, **k))
        return Wrong(x)


JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=False)
    | st.text(alphabet=st.characters(codec="utf-8"), max_size=8)
    | st.sampled_from(["\x1b]0;x\x07", "out.1", "../x", "array", "json", "<f8", "|b1"]),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=6,
)


def _paths(node, path=()):
    yield path
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, path + (i,))


@st.composite
def edits(draw, manifest):
    """(path, op, value): where in the manifest, and what to do there."""
    paths = list(_paths(manifest))[1:]
    path = draw(st.sampled_from(paths))
    op = draw(st.sampled_from(["set", "drop", "add", "blow", "swap"]))
    return path, op, draw(JSON)


def _apply(m, path, op, value):
    parent = m
    for k in path[:-1]:
        parent = parent[k]
    key, old = path[-1], parent[path[-1]]
    if op == "set":
        parent[key] = value
    elif op == "drop":
        del parent[key]
    elif op == "add":
        if isinstance(old, dict):
            old[str(value)[:8] or "k"] = value
        elif isinstance(old, list):
            old.append(value)
        else:
            parent[key] = [old, value]
    elif op == "blow":  # sizes blown up: every int below the path multiplied
        parent[key] = json.loads(
            json.dumps(old), parse_int=lambda s: int(s) * 10**6 + 7, parse_float=lambda s: float(s) * 1e6
        )
    else:  # a type swap
        parent[key] = {"x": old} if not isinstance(old, dict) else list(old.values())


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_random_manifest_edits_are_harmless_or_reported(small_store, tmp_path_factory, data):
    src, ids = small_store
    base = json.loads((src / "manifest.json").read_text())
    path, op, value = data.draw(edits(base))
    m = copy_mod.deepcopy(base)
    _apply(m, path, op, value)
    d = tmp_path_factory.mktemp("edit") / "store"
    shutil.copytree(src, d)
    (d / "manifest.json").write_text(json.dumps(m))
    commands.forget()
    only = ",".join(ids)
    rep = commands.verify(golden_dir=d)  # never raises
    for r in rep.results:
        assert r.status in ("pass", "error", "fail"), r
        assert r.status == "pass" or r.message, r
    ours = [r for r in rep.results if r.id in ids]
    assert {r.id for r in ours if r.status != "pass"} <= set(rep.failed) and rep.ok == all(
        r.status == "pass" for r in rep.results
    )
    wrong = commands.check(Wrong(), profile="float32", golden_dir=d, only=only)
    assert not [r.id for r in wrong.results if r.status in ("pass", "partial")], (path, op)  # never a wrong pass
    right = commands.check(deformer_ref, profile="float64", golden_dir=d, only=only)
    for r in right.results:
        assert r.status in ("pass", "error", "skip") and (r.status == "pass" or r.message), r
    for cid in ids:
        try:
            text = commands.show(cid, golden_dir=d)
        except (store.StoreDamaged, KeyError) as exc:
            text = str(exc)
        assert "\x1b" not in text and "\x07" not in text


def test_the_wrong_backend_fails_the_unedited_store(small_store):
    src, ids = small_store
    commands.forget()
    rep = commands.check(Wrong(), profile="float32", golden_dir=src, only=",".join(ids))
    assert sorted(rep.failed) == sorted(ids)
    assert commands.check(deformer_ref, profile="float64", golden_dir=src, only=",".join(ids)).ok

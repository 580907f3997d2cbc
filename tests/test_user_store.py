"""User stores (spec/golden-format.md GOLD-20..22): written from your own weights and inputs,
verified and checked like the shipped store, refused where the shipped store belongs."""

import json
import shutil

import numpy as np
import pytest

import deformer_ref
from deformer_ref import golden, mano
from deformer_ref.golden import store
from deformer_ref.golden.runner import commands
from tests.test_store_integrity import BAD123, _drop_members, _edit


def _user_cases():
    from deformer_ref.model import DeformerConfig
    from deformer_ref.params import init_params

    cfg = DeformerConfig.tiny()
    rng = np.random.default_rng(7)
    feats = rng.normal(size=(1, 3, cfg.channels, cfg.roi_res, cfg.roi_res))
    args = [feats, init_params(cfg, seed=5), cfg, mano.synthetic("right")]
    kw = {"roots3d": rng.normal(size=(1, 3, 3)) * 0.3, "return_intermediates": True}
    p2 = rng.normal(size=(1, 4, 128, 128))
    boxes = np.array([[0, 96.0, 80.0, 352.0, 330.0], [0, -40.0, 300.0, 200.0, 560.0]])
    return {
        "my_clip": ("model.forward", args, kw),
        "roi/p2_paper": ("roi.roi_align", [p2, boxes, 7], {"spatial_scale": 0.25, "aligned": True}),
    }


def test_a_user_store_is_verified_and_checked_like_the_shipped_one(tmp_path, cli_run):
    d = tmp_path / "mine"
    ids = golden.write_store(d, _user_cases())
    assert ids == ["model/my_clip", "roi/p2_paper"]
    assert store.read_manifest(d)["user"] is True
    rep = golden.verify(golden_dir=d)
    assert rep.ok and sorted(rep.passed) == ids
    assert golden.check(deformer_ref, profile="float64", golden_dir=d).ok
    f32 = golden.check("deformer_ref.golden.runner.float32_backend", profile="float32", golden_dir=d)
    assert f32.ok, [r.message for r in f32.results]
    (tmp_path / "bad123.py").write_text(BAD123)
    p = cli_run("check", "bad123:BACKEND", "--golden-dir", str(d), "--report", str(tmp_path / "r.html"), cwd=tmp_path)
    assert p.returncode == 1 and "FAIL model/my_clip" in p.stdout, p.stdout + p.stderr
    assert "<svg" in (tmp_path / "r.html").read_text()  # the same chart
    # its outputs are fixed by the oracle's result: a dropped output is a tampered manifest
    gone = [f"my_clip/out/{o['name']}" for o in store.read_manifest(d)["cases"]["model/my_clip"]["outputs"][7:]]
    _edit(d, lambda cases: cases["model/my_clip"].__setitem__("outputs", cases["model/my_clip"]["outputs"][:7]))
    p = cli_run("check", "bad123:BACKEND", "--golden-dir", str(d), cwd=tmp_path)
    assert p.returncode == 1 and "is in no manifest entry" in p.stdout  # the members are still there
    _drop_members(d / "model.npz", gone)
    p = cli_run("check", "bad123:BACKEND", "--golden-dir", str(d), cwd=tmp_path)
    assert p.returncode == 1 and "tampered manifest" in p.stdout, p.stdout
    assert not golden.verify(golden_dir=d).ok


def test_user_store_rules(tmp_path):
    cases = _user_cases()
    with pytest.raises(ValueError, match="function of os/x.*os.system"):
        golden.write_store(tmp_path / "a", {"x": ("os.system", [], {})})
    with pytest.raises(ValueError, match="posenc.sine_2d"):
        golden.write_store(tmp_path / "a", {"x": ("posenc.sine_2d", [4, 4], {})})
    with pytest.raises(ValueError, match="registry case"):
        golden.write_store(tmp_path / "a", {"attention/mha_self": cases["my_clip"]})
    with pytest.raises(golden.RefusedWrite):
        golden.write_store(store.default_dir(), {"c": cases["roi/p2_paper"]})
    shutil.copytree(store.default_dir(), tmp_path / "reg", ignore=shutil.ignore_patterns("large"))
    with pytest.raises(golden.RefusedWrite, match="registry store"):
        golden.write_store(tmp_path / "reg", {"c": cases["roi/p2_paper"]})
    d = tmp_path / "u"
    golden.write_store(d, {"roi/p2_paper": cases["roi/p2_paper"]})
    _edit(d, lambda c: c["roi/p2_paper"]["inputs"]["args"].__setitem__(2, {"kind": "json", "value": 100000}))
    rep = golden.verify(golden_dir=d)
    assert not rep.ok and "beyond the user-store bound" in rep.results[0].message
    _edit(d, lambda c: c["roi/p2_paper"].__setitem__("function", "posenc.sine_2d"))
    assert "not a user case" in golden.verify(golden_dir=d).results[0].message


def test_cli_write_store(tmp_path, cli_run):
    (tmp_path / "mycases.py").write_text(
        "from tests.test_user_store import _user_cases\n\nCASES = _user_cases\nBAD = {'x': ('os.system', [], {})}\n"
    )
    p = cli_run("golden", "write-store", str(tmp_path / "s"), "--cases", "mycases:CASES", "-q", cwd=tmp_path)
    assert p.returncode == 0 and "model/my_clip, roi/p2_paper" in p.stdout, p.stderr
    assert cli_run("golden", "verify", "--golden-dir", str(tmp_path / "s")).returncode == 0
    p = cli_run("golden", "write-store", str(tmp_path / "t"), "--cases", "mycases:BAD", cwd=tmp_path)
    assert p.returncode == 2 and "os.system" in p.stderr and not (tmp_path / "t" / "manifest.json").exists()


def test_a_user_store_is_refused_where_the_shipped_one_belongs(copy, monkeypatch):
    _edit(copy, lambda cases: None)
    m = json.loads((copy / "manifest.json").read_text())
    m["user"] = True  # the shipped store turned into a "user store" to skip its declarations
    (copy / "manifest.json").write_text(json.dumps(m))
    monkeypatch.setattr(store, "default_dir", lambda: copy)
    commands.forget()
    rep = golden.check(deformer_ref, profile="float64", only="attention/mha_self")
    assert not rep.ok and "a user store where the shipped one belongs" in rep.results[0].message
    rep = golden.verify(golden_dir=copy)  # and elsewhere its registry ids are not user cases
    assert not rep.ok and all(r.status == "error" for r in rep.results)
    assert "is a registry case" in rep.results[0].message


def test_the_plugin_runs_a_user_stores_own_cases(tmp_path):
    # one pytest item per case of the store it is pointed at, a user store's included (GOLD-20)
    import subprocess
    import sys

    d = tmp_path / "mine"
    golden.write_store(d, {"small": ("nn.relu", [np.array([-1.0, 2.0])], {})})
    (tmp_path / "test_empty.py").write_text("")
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", str(tmp_path / "test_empty.py"), "-v"]
        + ["--deformer-backend=deformer_ref", f"--deformer-golden-dir={d}", "--rootdir", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert run.returncode == 0 and "golden[nn/small] PASSED" in run.stdout, run.stdout[-2000:]
    assert "golden[nn/relu]" not in run.stdout  # the registry's cases are not this store's

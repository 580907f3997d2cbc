"""The golden store is data, never code, and the checker never crashes nor lies (GOLD-9..GOLD-14).

Each test is one attack from the portability/safety issue: it must end with nothing executed,
nothing written or deleted outside the store, no traceback, and a message naming the case or file.
"""

import dataclasses
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
import types
import zipfile

import numpy as np
import pytest

import deformer_ref
from deformer_ref import cli, golden, mano
from deformer_ref.golden import store
from deformer_ref.golden.cases import builders, registry
from deformer_ref.golden.runner import commands

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture
def copy(tmp_path):
    d = tmp_path / "store"
    shutil.copytree(store.default_dir(), d, ignore=shutil.ignore_patterns("large"))
    return d


def _manifest(d):
    return json.loads((d / "manifest.json").read_text())


def _write_manifest(d, m):
    (d / "manifest.json").write_text(json.dumps(m))


def _result(rep, cid):
    return next(r for r in rep.results if r.id == cid)


def _cli(*args, cwd=ROOT, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "deformer_ref", *args], capture_output=True, text=True, cwd=cwd, timeout=timeout
    )


# ------------------------------------------------------------------------------------ portability
def test_verify_and_check_never_rebuild_an_input(monkeypatch):
    """GOLD-10: with every builder patched to raise, the store still verifies and checks."""

    def boom(*a, **k):
        raise AssertionError("an input was rebuilt")

    monkeypatch.setattr(mano, "synthetic", boom)
    monkeypatch.setattr(builders, "synthetic", boom)
    monkeypatch.setattr(builders, "synthetic_model", boom)
    monkeypatch.setattr(builders, "normal", boom)
    monkeypatch.setattr(registry, "CASES", [dataclasses.replace(c, build=boom) for c in registry.CASES])
    commands.forget()
    rep = golden.verify()
    assert rep.ok and len(rep.passed) == len([c for c in registry.CASES if not c.large]), rep.failed
    assert golden.check(deformer_ref, profile="float64", only="mano/*,model/*").ok


def test_verify_ignores_a_synthetic_model_one_ulp_off(monkeypatch):
    """A CPU whose BLAS rounds mano.synthetic() differently changes nothing: the model is stored."""
    real = mano.synthetic

    def off(side="right", seed=0):
        m = real(side, seed)
        arrays = {k: (np.nextafter(v, np.inf) if v.dtype.kind == "f" else v) for k, v in m.arrays().items()}
        return mano.MANOModel(**arrays, side=side)

    monkeypatch.setattr(mano, "synthetic", off)
    monkeypatch.setattr(builders, "synthetic", off)
    builders.synthetic_model.cache_clear()
    try:
        commands.forget()
        rep = golden.verify()
        assert rep.ok, rep.failed
    finally:
        builders.synthetic_model.cache_clear()


def test_models_are_stored_once_and_float32_exact():
    m = store.read_manifest(store.default_dir())
    assert sorted(v["side"] for v in m["models"].values()) == ["left", "right"]
    (args, _) = commands.stored_inputs("mano/preset_manotorch")
    model = args[0]
    for k in ("v_template", "posedirs", "shapedirs", "weights"):
        a = getattr(model, k)
        assert a.dtype == np.float64 and np.array_equal(a.astype(np.float32).astype(np.float64), a)


# --------------------------------------------------------------------- nothing in a file runs code
def test_function_swap_is_a_tamper_error_and_runs_nothing(copy, tmp_path):
    marker = tmp_path / "pwned"
    m = _manifest(copy)
    m["cases"]["nn/relu"]["function"] = "params.os.system"
    m["cases"]["nn/relu"]["inputs"] = {"args": [{"kind": "json", "value": f"touch {marker}"}], "kwargs": {}}
    m["cases"]["nn/linear_batched"]["function"] = "golden.store.write_atomic"
    _write_manifest(copy, m)
    rep = golden.verify(golden_dir=copy)
    for cid in ("nn/relu", "nn/linear_batched"):
        r = _result(rep, cid)
        assert r.status == "error" and "tampered" in r.message and cid in r.message
    rep = golden.check(deformer_ref, profile="float64", golden_dir=copy, only="nn/*")
    assert "nn/relu" in rep.failed and not marker.exists()
    out = _cli("golden", "verify", "--golden-dir", str(copy), "-q")
    assert out.returncode == 1 and "Traceback" not in out.stderr and not marker.exists()


def test_paths_in_the_manifest_are_ignored(copy, tmp_path):
    victim = tmp_path / "victim.npz"
    victim.write_bytes(b"precious")
    m = _manifest(copy)
    for e in m["cases"].values():
        e["file"] = "../victim.npz"
        e["local"] = "../../x"
    m["cases"]["nn/relu"]["arrays"] = {"../../../etc/passwd": {"shape": [1], "dtype": "<f8", "sha256": "0" * 64}}
    _write_manifest(copy, m)
    rep = golden.verify(golden_dir=copy)
    assert "store damaged" in _result(rep, "nn/relu").message
    unnamed = [r.message for r in rep.results if r.id == "(store)"]  # relu's real arrays, now unnamed
    assert unnamed and all("nn.npz: array 'relu/" in m for m in unnamed), unnamed
    assert len(rep.passed) == len(rep.results) - 1 - len(unnamed)
    commands.regenerate(golden_dir=copy, only="nn/*")
    assert victim.read_bytes() == b"precious" and not (tmp_path / "x").exists()
    assert sorted(p.name for p in copy.iterdir()) == sorted(
        p.name for p in store.default_dir().iterdir() if p.name != "large"
    )


def test_regenerate_keeps_foreign_files_and_refuses_a_non_store(tmp_path):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "unrelated.npz").write_bytes(b"keep me")
    (d / "notes.txt").write_text("keep me too")
    commands.regenerate(golden_dir=d, only="nn/relu")
    commands.regenerate(golden_dir=d, only="posenc/*")
    assert (d / "unrelated.npz").read_bytes() == b"keep me" and (d / "notes.txt").exists()
    assert (d / "nn.npz").exists() and golden.verify(golden_dir=d).failed  # the other cases are missing
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "nn.npz").write_bytes(b"someone else's")
    with pytest.raises(commands.RefusedWrite, match="nn.npz"):
        commands.regenerate(golden_dir=foreign, only="nn/*")
    assert (foreign / "nn.npz").read_bytes() == b"someone else's"
    out = _cli("golden", "regenerate", "--golden-dir", str(foreign), "--only", "nn/*", "-q")
    assert out.returncode == 2 and "refusing" in out.stderr and "Traceback" not in out.stderr


def test_regenerate_deletes_only_what_the_old_manifest_owned(copy, monkeypatch):
    (copy / "stray.npz").write_bytes(b"x")
    m = _manifest(copy)
    for cid in [k for k in m["cases"] if k.startswith("posenc/")]:
        del m["cases"][cid]  # the store no longer owns posenc.npz
    _write_manifest(copy, m)
    commands.regenerate(golden_dir=copy, only="nn/relu")
    assert (copy / "stray.npz").exists() and (copy / "posenc.npz").exists()  # not owned: never deleted
    commands.regenerate(golden_dir=copy)
    assert golden.verify(golden_dir=copy).ok
    # a registry component whose cases all leave: its file was owned by the old manifest, so it goes
    kept = [c for c in registry.CASES if c.component != "posenc"]
    monkeypatch.setattr(registry, "CASES", kept + [dataclasses.replace(kept[0], id="posenc/x", large=True)])
    commands.regenerate(golden_dir=copy)
    assert not (copy / "posenc.npz").exists() and (copy / "stray.npz").exists()


def test_regenerate_never_deletes_files_named_by_a_tampered_manifest(copy):
    m = _manifest(copy)
    m["cases"]["foo/x"] = m["cases"]["nn/relu"]
    m["cases"]["notes/y"] = m["cases"]["nn/relu"]
    _write_manifest(copy, m)
    for f in ("foo.npz", "notes.npz"):
        (copy / f).write_bytes(b"precious")
    commands.regenerate(golden_dir=copy, only="nn/*")
    assert (copy / "foo.npz").read_bytes() == b"precious" and (copy / "notes.npz").read_bytes() == b"precious"


def test_regenerate_refuses_a_directory_with_an_unreadable_manifest(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "manifest.json").write_text("garbage")
    (d / "nn.npz").write_bytes(b"foreign")
    with pytest.raises(commands.RefusedWrite, match="not a readable store"):
        commands.regenerate(golden_dir=d, only="nn/*")
    assert (d / "nn.npz").read_bytes() == b"foreign" and (d / "manifest.json").read_text() == "garbage"


def test_sigkill_during_regenerate_never_leaves_a_half_file(copy):
    before = {p.name: p.read_bytes() for p in copy.iterdir() if p.is_file()}
    for delay in (0.6, 0.9, 1.2, 1.5, 1.8, 2.2):
        proc = subprocess.Popen(
            [sys.executable, "-m", "deformer_ref", "golden", "regenerate", "--golden-dir", str(copy), "-q"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        for p in copy.iterdir():
            if p.name.endswith(".npz"):
                assert zipfile.ZipFile(p).testzip() is None, p.name
        json.loads((copy / "manifest.json").read_text())
        for p in list(copy.iterdir()):  # leftover temporaries of a killed writer are harmless; tidy them
            if p.name.endswith(".tmp"):
                p.unlink()
    after = {p.name: p.read_bytes() for p in copy.iterdir() if p.is_file()}
    assert set(after) == set(before)
    out = _cli("golden", "verify", "--golden-dir", str(copy), "-q")
    assert out.returncode == 0, out.stdout[-2000:]


# ----------------------------------------------------------------------------------- damaged store
@pytest.mark.parametrize("damage", ["truncate", "empty", "garbage", "compressed", "missing"])
def test_damaged_npz_is_reported_per_case(copy, damage):
    f = copy / "attention.npz"
    raw = f.read_bytes()
    if damage == "truncate":
        f.write_bytes(raw[: len(raw) // 2])
    elif damage == "empty":
        f.write_bytes(b"")
    elif damage == "garbage":
        f.write_bytes(b"PK\x03\x04" + os.urandom(200))
    elif damage == "compressed":
        with zipfile.ZipFile(f) as z:
            members = {n: z.read(n) for n in z.namelist()}
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as z:
            for n, b in members.items():
                z.writestr(n, b)
    else:
        f.unlink()
    rep = golden.verify(golden_dir=copy)
    bad = [r for r in rep.results if r.status == "error"]
    assert bad and all(r.id.startswith("attention/") for r in bad)
    assert all(r.message.startswith("store damaged: attention.npz") for r in bad), bad[0].message
    out = _cli("check", "deformer_ref", "--golden-dir", str(copy), "--only", "attention/*,nn/relu", "-q")
    assert out.returncode == 1 and "store damaged: attention.npz" in out.stdout and "Traceback" not in out.stderr


def test_zip_bomb_member_is_refused_before_allocation(copy):
    m = _manifest(copy)
    e = m["cases"]["nn/relu"]
    e["arrays"]["in/args/0"]["shape"] = [1 << 26]  # claims 512 MB
    _write_manifest(copy, m)
    r = _result(golden.verify(golden_dir=copy), "nn/relu")
    assert r.status == "error" and "store damaged: " in r.message


@pytest.mark.parametrize(
    "text",
    [
        "",
        "{",
        "[]",
        '{"schema_version": 2}',
        '{"schema_version": 1, "cases": {}}',
        "\xff\xfe",
        pytest.param("[" * 100000 + "]" * 100000, id="nested-100000"),
        pytest.param('{"schema_version": 2, "cases": {}, "models": NaN}', id="nan-constant"),
    ],
)
def test_bad_manifest_is_one_clear_error(copy, text):
    (copy / "manifest.json").write_bytes(text.encode("latin1"))
    rep = golden.verify(golden_dir=copy)
    assert not rep.ok and rep.results[0].message.startswith("store damaged: ")
    out = _cli("check", "deformer_ref", "--golden-dir", str(copy), "-q")
    assert out.returncode == 1 and "store damaged" in out.stdout and "Traceback" not in out.stderr


def test_malformed_entries_fail_only_their_case(copy):
    m = _manifest(copy)
    m["cases"]["nn/relu"]["inputs"] = {"args": [{"kind": "pickle", "value": "x"}], "kwargs": {}}
    m["cases"]["nn/softmax_axis0"]["inputs"]["kwargs"]["axis"] = {"kind": "json", "value": {"a": 1}}
    m["cases"]["mano/preset_smplx"]["inputs"]["kwargs"]["config"]["fields"]["evil"] = 1
    m["cases"]["nn/layer_norm"]["outputs"] = "nope"
    del m["cases"]["nn/mlp_detr_3_layers"]["arrays"]
    _write_manifest(copy, m)
    rep = golden.verify(golden_dir=copy)
    bad = {r.id: r.message for r in rep.results if r.status == "error"}
    assert set(bad) == {"nn/relu", "nn/softmax_axis0", "mano/preset_smplx", "nn/layer_norm", "nn/mlp_detr_3_layers"}
    assert all(v.startswith("store damaged: ") for v in bad.values()), bad
    assert "tampered manifest" in bad["mano/preset_smplx"]  # an input edit is refused before decoding (GOLD-15)
    assert "inputs are not the inputs the case declares" in bad["nn/relu"]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_fifo_in_the_store_does_not_hang(copy):
    (copy / "nn.npz").unlink()
    os.mkfifo(copy / "nn.npz")
    out = _cli("golden", "verify", "--golden-dir", str(copy), "-q", timeout=60)
    assert out.returncode == 1 and "not a regular file" in out.stdout and "Traceback" not in out.stderr


# -------------------------------------------------------------------------------- hostile backends
def _ns(**comps):
    return types.SimpleNamespace(**{k: types.SimpleNamespace(**v) for k, v in comps.items()})


class _Hostile:
    def __init__(self, exc):
        self.exc = exc

    def __getattr__(self, name):
        raise self.exc


def test_system_exit_anywhere_in_a_backend_is_a_case_error():
    rep = golden.check(_Hostile(SystemExit(0)), profile="float32", only="nn/*")
    assert rep.results and all(r.status == "error" and "SystemExit" in r.message for r in rep.results)
    assert not rep.ok

    class Arr:
        def __array__(self, *a, **k):
            raise SystemExit(3)

    rep = golden.check(_ns(nn={"relu": lambda x: Arr()}), profile="float32", only="nn/relu")
    assert rep.failed == ["nn/relu"] and "SystemExit" in rep.results[0].message


def test_reasons_are_one_printable_line():
    def nasty(x):
        raise ValueError("bad\ud800 <script>\x00\x1b[31m | pipe\nnewline")

    rep = golden.check(_ns(nn={"relu": nasty}), profile="float32", only="nn/relu")
    msg = rep.results[0].message
    assert "\n" not in msg and "\x00" not in msg and "\x1b" not in msg and "ValueError" in msg
    rep.to_markdown().encode("utf-8")
    json.loads(rep.to_json())


def test_a_backend_cannot_change_the_models_of_later_cases():
    def evil(model, *a, **k):
        object.__setattr__(model, "side", "left")
        return deformer_ref.mano.forward(model, *a, **k)

    golden.check(_ns(mano={"forward": evil}), profile="float64", only="mano/preset_manopth")
    assert golden.check(deformer_ref, profile="float64", only="mano/*").ok


def test_backend_exceptions_become_case_errors():
    def exits(*a, **k):
        raise SystemExit(0)

    def grad(*a, **k):
        class T:
            def __array__(self, *a, **k):
                raise RuntimeError("Can't call numpy() on Tensor that requires grad")

        return T()

    be = _ns(nn={"relu": exits, "leaky_relu": grad, "linear": lambda *a: 1 / 0})
    rep = golden.check(be, profile="float32", only="nn/*")
    msgs = {r.id: r.message for r in rep.results}
    assert "SystemExit" in msgs["nn/relu"] and "requires grad" in msgs["nn/leaky_relu_default_slope"]
    assert "ZeroDivisionError" in msgs["nn/linear_batched"] and not rep.ok


def test_hanging_backend_times_out():
    be = _ns(nn={"relu": lambda x: time.sleep(60), "leaky_relu": deformer_ref.nn.leaky_relu})
    t = time.perf_counter()
    rep = golden.check(be, profile="float32", only="nn/relu,nn/leaky_relu_default_slope", timeout=0.5)
    assert time.perf_counter() - t < 10
    assert "timeout" in _result(rep, "nn/relu").message and rep.passed == ["nn/leaky_relu_default_slope"]


def test_cli_timeout_with_a_hanging_backend(tmp_path):
    (tmp_path / "hangs.py").write_text(
        "import time\nclass nn:\n    @staticmethod\n    def relu(x):\n"
        "        while True:\n            time.sleep(0.01)\n"
    )
    out = _cli("check", "hangs", "--only", "nn/relu", "--timeout", "1", "-q", cwd=tmp_path, timeout=60)
    assert out.returncode == 1 and "timeout" in out.stdout and "Traceback" not in out.stderr


def test_backend_that_changes_its_inputs_fails():
    def zeroing(x):
        y = np.maximum(x, 0)
        x[...] = 0
        return y

    rep = golden.check(_ns(nn={"relu": zeroing}), profile="float32", only="nn/relu")
    assert rep.failed == ["nn/relu"] and "modified its input in/args/0" in rep.results[0].message


@pytest.mark.parametrize(
    "out, why",
    [
        (lambda x: np.maximum(x, 0) + 0j, "complex"),
        (lambda x: np.maximum(x, 0).astype(str), "not numeric"),
        (lambda x: np.maximum(x, 0) > 0, "bool output"),
        (lambda x: np.maximum(x, 0)[None], "shape"),
        (lambda x: "0.0", "not numeric"),
    ],
)
def test_wrong_output_types_fail(out, why):
    rep = golden.check(_ns(nn={"relu": out}), profile="float32", only="nn/relu")
    assert rep.failed == ["nn/relu"] and why in rep.results[0].message, rep.results[0].message


def test_nan_is_reported_as_nan():
    def nan_relu(x):
        y = np.maximum(x, 0)
        y[0, 0] = np.nan
        return y

    r = golden.check(_ns(nn={"relu": nan_relu}), profile="float32", only="nn/relu").results[0]
    assert r.status == "fail" and "NaN" in r.message and "inf" not in r.message
    assert "NaN" in golden.check(_ns(nn={"relu": nan_relu}), profile="float32", only="nn/relu").to_markdown()


def test_nothing_ran_is_not_a_pass():
    def nope(*a, **k):
        raise NotImplementedError("not this variant")

    be = _ns(**{c: {f: nope for f in getattr(deformer_ref, c).__all__} for c in deformer_ref.COMPONENTS})
    rep = golden.check(be, profile="float32")
    assert not rep.passed and len(rep.skipped) == len(rep.results) and not rep.ok
    assert "not this variant" in rep.to_markdown()
    assert cli.main(["check", "tests.test_store_safety:NOTHING", "-q", "--only", "nn/*"]) == 1


NOTHING = types.SimpleNamespace()


def test_not_provided_outputs_pass_partially():
    def mano_no_frames(*a, **k):
        out = deformer_ref.mano.forward(*a, **k)
        return out._replace(transforms=golden.NOT_PROVIDED)

    def model_without_intermediates(*a, **k):
        out = deformer_ref.model.forward(*a, **k)
        out.pop("intermediates", None)
        return out

    be = _ns(mano={"forward": mano_no_frames}, model={"forward": model_without_intermediates})
    rep = golden.check(be, profile="float64", only="mano/preset_manotorch,model/tiny_eval_intermediates")
    assert rep.ok and sorted(rep.partial) == ["mano/preset_manotorch", "model/tiny_eval_intermediates"]
    r = _result(rep, "mano/preset_manotorch")
    assert r.not_provided == ["out.transforms"] and "not provided: out.transforms" in rep.to_markdown()

    def wrong_and_missing(*a, **k):
        return deformer_ref.mano.forward(*a, **k)._replace(transforms=golden.NOT_PROVIDED, joints=np.zeros(1))

    rep = golden.check(_ns(mano={"forward": wrong_and_missing}), profile="float64", only="mano/preset_manotorch")
    assert rep.failed == ["mano/preset_manotorch"]


def test_profile_hook_and_repro_line(tmp_path):
    seen = []
    be = _ns(nn={"relu": lambda x: np.maximum(x, 0) + 1e-3})
    be.set_profile = seen.append
    rep = golden.check(be, profile="bfloat16", only="nn/relu", golden_dir=store.default_dir(), name="my.pkg:BE")
    assert seen == ["bfloat16"]
    assert rep.results[0].repro == (
        f"deformer-ref check my.pkg:BE --profile bfloat16 --only nn/relu --golden-dir {store.default_dir()}"
    )


def test_known_errata_and_allow_errata(monkeypatch):
    c = registry.get("losses/max_mse_none_with_zero_error")
    assert c.erratum == "E-8"

    def official(pred, target, reduction="mean"):
        e = np.sum((np.asarray(pred) - np.asarray(target)) ** 2, -1)
        with np.errstate(invalid="ignore"):
            per = np.sum(e**2, -1) / np.sum(e, -1)  # 0/0 = NaN at zero error, as the official code
        return per if reduction == "none" else per.mean()

    be = _ns(losses={"max_mse": official})
    rep = golden.check(be, profile="float32", only="losses/max_mse_none_with_zero_error")
    assert rep.known == ["losses/max_mse_none_with_zero_error"] and not rep.ok
    assert rep.results[0].message.startswith("known difference E-8: ")
    rep = golden.check(be, profile="float32", only="losses/max_mse_none_with_zero_error", allow_errata=True)
    assert not rep.ok and rep.passed == []  # nothing passed: not a green run on its own
    rep = golden.check(be, profile="float32", only="losses/max_mse*", allow_errata=True)
    assert rep.ok and rep.known == ["losses/max_mse_none_with_zero_error"]


def test_cli_handles_a_closed_pipe():
    p = subprocess.run(
        f"{sys.executable} -m deformer_ref golden cases | head -1", shell=True, capture_output=True, text=True, cwd=ROOT
    )
    assert p.returncode == 0 and "Traceback" not in p.stderr and p.stdout.count("\n") == 1


def test_show_prints_configs_and_values():
    text = golden.show("model/tiny_train_intermediates")
    assert "DeformerConfig(channels=" in text and "mode: 'train'" in text and "MANOModel(side='left'" in text
    assert "MANOConfig(pose_space=" in golden.show("mano/preset_smplx")
    with pytest.raises(KeyError, match="golden cases"):
        golden.show("nn/zzz")

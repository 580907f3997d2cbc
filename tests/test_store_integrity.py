"""What a case checks comes from the code, work is bounded, and file text never reaches a terminal raw
(spec/golden-format.md GOLD-15..GOLD-22). Each test is a reproducer: it fails on a store layer that
trusts the manifest's list of outputs or its JSON inputs."""

import json
import pathlib
import shutil
import zipfile

import numpy as np
import pytest

import deformer_ref
from deformer_ref import golden
from deformer_ref.golden import store
from deformer_ref.golden.cases import declared, registry
from deformer_ref.golden.report.text import md_escape, printable
from deformer_ref.golden.runner import commands
from deformer_ref.golden.store import view as storeview

ROOT = pathlib.Path(__file__).resolve().parents[1]
BAD123 = """
import numpy as np
import deformer_ref
from deformer_ref import attention as _att


class _A:
    @staticmethod
    def multi_head_attention(*a, **k):
        out, w = _att.multi_head_attention(*a, **k)
        return out, np.full_like(w, 123.0)


class _M:
    @staticmethod
    def forward(*a, **k):
        r = deformer_ref.model.forward(*a, **k)
        if "intermediates" in r:
            r["intermediates"] = {n: np.full_like(np.asarray(v), 123.0) for n, v in r["intermediates"].items()}
        return r


class B:
    attention = _A
    model = _M


BACKEND = B()
"""


def _edit(d, fn):
    m = json.loads((d / "manifest.json").read_text())
    fn(m["cases"])
    (d / "manifest.json").write_text(json.dumps(m))
    commands.forget()


def _drop_members(path, prefix_names):
    """Rewrite an npz without the members named (an attacker removing the arrays too)."""
    with zipfile.ZipFile(path) as zf:
        keep = {i.filename: zf.read(i) for i in zf.infolist() if i.filename[:-4] not in prefix_names}
    arrays = {}
    for name, raw in keep.items():
        import io

        arrays[name[:-4]] = np.lib.format.read_array(io.BytesIO(raw))
    path.write_bytes(store.npz_bytes(arrays))


# ----------------------------------------------------------------------------- GOLD-15: outputs
DROPS = {
    "attention/mha_self": lambda o: o["name"] != "out.1",
    "model/tiny_eval_intermediates": lambda o: ".intermediates." not in o["name"],
}


@pytest.mark.parametrize("with_members", [False, True], ids=["manifest-only", "manifest+npz"])
def test_removed_outputs_are_a_tampered_manifest(copy, tmp_path, with_members, cli_run):
    gone = []

    def drop(cases):
        for cid, keep in DROPS.items():
            gone.extend(f"{cid.split('/')[1]}/out/{o['name']}" for o in cases[cid]["outputs"] if not keep(o))
            cases[cid]["outputs"] = [o for o in cases[cid]["outputs"] if keep(o)]

    _edit(copy, drop)
    assert len(gone) == 1 + 18  # out.1 and every intermediate of the tiny eval case
    if with_members:
        _drop_members(copy / "attention.npz", [g for g in gone if g.startswith("mha_self/")])
        _drop_members(copy / "model.npz", [g for g in gone if not g.startswith("mha_self/")])
    rep = golden.verify(golden_dir=copy)
    for cid in DROPS:
        r = next(r for r in rep.results if r.id == cid)
        assert r.status == "error" and "tampered manifest" in r.message and cid in r.message
    assert not rep.ok
    (tmp_path / "bad123.py").write_text(BAD123)
    for only in DROPS:
        p = cli_run("check", "bad123:BACKEND", "--golden-dir", str(copy), "--only", only, cwd=tmp_path)
        assert p.returncode == 1, p.stdout + p.stderr
        assert "tampered manifest" in p.stdout and "Traceback" not in p.stderr
    # the same backend fails on the untouched store (the test can fail)
    p = cli_run("check", "bad123:BACKEND", "--only", "attention/mha_self", cwd=tmp_path)
    assert p.returncode == 1 and "out.1" in p.stdout


def test_an_extra_or_renamed_output_is_tampered_too(copy):
    def edit(cases):
        o = dict(cases["nn/relu"]["outputs"][0], name="out.extra")
        cases["nn/relu"]["outputs"].append(o)
        cases["nn/softmax_axis0"]["outputs"][0]["name"] = "out.renamed"

    _edit(copy, edit)
    rep = golden.check(deformer_ref, profile="float64", golden_dir=copy, only="nn/relu,nn/softmax_axis0")
    assert {r.id: r.status for r in rep.results} == {"nn/relu": "error", "nn/softmax_axis0": "error"}
    assert all("tampered manifest" in r.message for r in rep.results)


def test_check_runs_the_unnamed_member_test_on_what_it_reads(copy):
    path = copy / "nn.npz"
    with zipfile.ZipFile(path) as zf:
        arrays = {i.filename[:-4]: None for i in zf.infolist()}
    import io

    with zipfile.ZipFile(path) as zf:
        arrays = {i.filename[:-4]: np.lib.format.read_array(io.BytesIO(zf.read(i))) for i in zf.infolist()}
    arrays["relu/out/out.hidden"] = np.zeros(3)
    path.write_bytes(store.npz_bytes(arrays))
    commands.forget()
    rep = golden.check(deformer_ref, profile="float64", golden_dir=copy, only="nn/relu")
    (r,) = rep.results
    assert r.status == "error" and "out.hidden" in r.message and "no manifest entry" in r.message


def test_declaration_matches_the_committed_store():
    m = store.read_manifest(store.default_dir())
    for c in registry.CASES:
        if not c.large:
            assert declared.DECLARED[c.id] == storeview.structure(m["cases"][c.id]), c.id


# ---------------------------------------------------------------------- GOLD-16: bounded work
@pytest.mark.parametrize(
    "cid, edit",
    [
        ("posenc/sine_2d_rectangular", lambda e: e["inputs"]["args"].__setitem__(0, {"kind": "json", "value": 2000})),
        ("posenc/sine_2d_rectangular", lambda e: e["inputs"]["args"][2].__setitem__("value", 512)),
        ("roi/", None),
        ("backbone/", None),
    ],
)
def test_a_json_size_edit_is_refused_before_anything_runs(copy, cid, edit, monkeypatch):
    m = json.loads((copy / "manifest.json").read_text())
    if edit is None:  # every int JSON value of every case of the component blown up
        targets = [k for k in m["cases"] if k.startswith(cid)]

        def blow(spec):
            if isinstance(spec, dict):
                if spec.get("kind") == "json" and isinstance(spec.get("value"), (int, list)):
                    v = spec["value"]
                    spec["value"] = [10**5] * len(v) if isinstance(v, list) else 10**5
                for x in spec.values():
                    blow(x)
            elif isinstance(spec, list):
                for x in spec:
                    blow(x)

        hit = []
        for k in targets:
            before = json.dumps(m["cases"][k]["inputs"])
            blow(m["cases"][k]["inputs"])
            if json.dumps(m["cases"][k]["inputs"]) != before:
                hit.append(k)
        assert hit
    else:
        edit(m["cases"][cid])
        hit = [cid]
    (copy / "manifest.json").write_text(json.dumps(m))
    commands.forget()
    called = []
    monkeypatch.setattr(registry, "oracle_function", lambda c: lambda *a, **k: called.append(c.id))
    rep = golden.verify(golden_dir=copy)
    for k in hit:
        r = next(r for r in rep.results if r.id == k)
        assert r.status == "error" and "tampered manifest" in r.message, (k, r.message)
    assert not set(called) & set(hit)  # nothing ran on the edited inputs
    seen = []

    class Recorder:  # a backend with every function, recording each call
        set_profile = None

        def __getattr__(self, name):
            return Recorder()

        def __call__(self, *a, **k):
            seen.append(a)
            raise NotImplementedError

    rep = golden.check(Recorder(), profile="float32", golden_dir=copy, only=",".join(hit))
    assert rep.results and all(r.status == "error" and "tampered manifest" in r.message for r in rep.results)
    assert not seen  # the backend never received the blown-up sizes


def test_an_oracle_failure_in_verify_is_the_oracles(monkeypatch):
    def boom(c):
        def f(*a, **k):
            raise MemoryError("no room")

        return f

    monkeypatch.setattr(registry, "oracle_function", boom)
    rep = golden.verify()
    assert rep.results and all(r.status == "error" for r in rep.results)
    assert all(r.message.startswith("the oracle raised MemoryError") for r in rep.results), rep.results[0].message
    assert not any("backend" in r.message for r in rep.results)


# -------------------------------------------------------------- GOLD-19: printable text, show
def test_printable_and_md_escape():
    assert printable("a\x1b]0;owned\x07b") == "a\\x1b]0;owned\\x07b"
    assert printable("x\r\ny\u202ez\u2066") == "x\\r\\ny\\u202ez\\u2066"
    assert printable("plain text: 1/2 (ok)") == "plain text: 1/2 (ok)"
    assert all(ch.isprintable() for ch in printable("".join(map(chr, range(0x250)))))
    assert printable("\\x1b\x00") == "\\\\x1b\\x00"  # a literal backslash never passes for an escape

    class Hostile:
        def __str__(self):
            raise SystemExit(3)

    assert printable(Hostile()) == "(unprintable Hostile)"
    s = md_escape("```\n<script>x</script> | a & b `c`")
    assert "```" not in s and "<" not in s and ">" not in s and "\n" not in s and "\\|" in s and "&amp;" in s


def test_show_and_verify_never_print_file_text_raw(copy, cli_run):
    def edit(cases):
        cases["nn/relu"]["outputs"][0]["shape"] = 5
        cases["nn/softmax_axis0"]["outputs"][0]["stats"] = [1, 2]
        cases["nn/linear_batched"]["outputs"][0]["stats"] = {"\x1b]0;pwned\x07": 1}
        cases["nn/layer_norm"]["outputs"][0]["name"] = "out.\x1b[2J"
        cases["evil/\x1b]0;title\x07 0 failed"] = {}

    _edit(copy, edit)
    for cid in ("nn/relu", "nn/softmax_axis0", "nn/linear_batched", "nn/layer_norm"):
        p = cli_run("golden", "show", cid, "--golden-dir", str(copy))
        out = p.stdout + p.stderr
        assert "\x1b" not in out and "\x07" not in out and "Traceback" not in out, out
        assert p.returncode in (0, 2)
    p = cli_run("golden", "show", "nn/softmax_axis0", "--golden-dir", str(copy))
    assert p.returncode == 0 and "out: shape" in p.stdout  # stats come from the stored array
    p = cli_run("golden", "verify", "--golden-dir", str(copy))
    assert p.returncode == 1 and "\x1b" not in p.stdout + p.stderr and "\\x1b]0;title" in p.stdout


def test_show_names_arguments_by_parameter():
    text = golden.show("attention/mha_self")
    for name in ("query:", "key:", "value:", "params:", "num_heads:"):
        assert f"    {name}" in text
    assert "args[" not in text


def test_asking_for_an_ungenerated_large_case_says_how_to_make_it(tmp_path, cli_run):
    shutil.copytree(store.default_dir(), tmp_path / "s", ignore=shutil.ignore_patterns("large"))
    p = cli_run("check", "deformer_ref", "--golden-dir", str(tmp_path / "s"), "--only", "model/paper_scale_eval")
    assert p.returncode == 1 and "regenerate --include-large --only model/paper_scale_eval" in p.stdout
    p = cli_run("golden", "show", "model/paper_scale_eval", "--golden-dir", str(tmp_path / "s"))
    assert p.returncode == 2 and "--include-large" in p.stderr


# ----------------------------------------------------------- GOLD-18: large stores, any size
def test_regenerate_verify_check_past_the_old_64_mib_limit(tmp_path, monkeypatch):
    c = registry.Case("nn/big_relu_test", "nn.relu", lambda rng: ([rng.normal(size=(5, 1024, 1024))], {}), large=True)
    monkeypatch.setattr(registry, "CASES", [k for k in registry.CASES if not k.large] + [c])  # the one large case
    monkeypatch.setattr(declared, "DECLARED", dict(declared.DECLARED))
    shutil.copytree(store.default_dir(), tmp_path / "s", ignore=shutil.ignore_patterns("large"))
    d = tmp_path / "s"
    assert golden.regenerate(only=c.id, include_large=True, golden_dir=d) == [c.id]
    size = (d / "large" / "nn.npz").stat().st_size
    assert size > 64 << 20  # crosses the old fixed limit
    entry = store.read_manifest(d / "large")["cases"][c.id]
    assert declared.DECLARED[c.id] == storeview.structure(entry)  # regenerate built it: the process's declaration
    commands.forget()
    rep = golden.verify(golden_dir=d)
    assert rep.ok and c.id in rep.passed, [r.message for r in rep.results if r.status != "pass"][:3]
    rep = golden.check(deformer_ref, profile="float64", golden_dir=d, only=c.id)
    assert rep.passed == [c.id]
    wrong = {"nn": {"relu": lambda x: np.maximum(x, 0) + 1e-3}}
    assert golden.check(wrong, profile="float32", golden_dir=d, only=c.id).failed == [c.id]
    # the limit is the declared size: a file grown beyond what the manifest declares is refused
    with open(d / "large" / "nn.npz", "ab") as fh:
        fh.truncate(size + (65 << 20))
    commands.forget()
    rep = golden.check(deformer_ref, profile="float64", golden_dir=d, only=c.id)
    assert rep.results[0].status == "error" and "exceeds the limit" in rep.results[0].message


# -------------------------------------------------------------- GOLD-20..22: a user store
def test_declare_writes_the_structure_regenerate_built(tmp_path, monkeypatch):
    from deformer_ref.golden.store import regen

    monkeypatch.setattr(declared, "DECLARED", dict(declared.DECLARED))
    d = tmp_path / "s"
    regen.regenerate(only="nn/relu", golden_dir=d)
    entry = store.read_manifest(d)["cases"]["nn/relu"]
    assert storeview.structure(entry) == declared.DECLARED["nn/relu"]  # the code's build is the declaration
    out = tmp_path / "declared.py"
    changed = json.loads(json.dumps(entry))
    changed["outputs"][0]["shape"] = [1]
    regen.declare({"nn/relu": changed}, path=out)
    ns = {}
    exec(out.read_text(), ns)  # the generated module is plain data
    assert ns["DECLARED"]["nn/relu"] == storeview.structure(changed) != storeview.structure(entry)
    assert set(ns["DECLARED"]) == {c.id for c in registry.CASES if c.id in ns["DECLARED"]}

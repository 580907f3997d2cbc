"""`deformer-ref golden write-store DIR --cases MOD:ATTR` on hostile case modules (GOLD-20, GOLD-21):
every one is a one-line refusal naming the case or argument, exit 2, no traceback, nothing left
behind; the API raises ValueError (or the oracle's TypeError / RefusedWrite) for the same inputs."""

import textwrap

import pytest

from deformer_ref import golden
from deformer_ref.golden.store.regen import RefusedWrite
from tests.test_store_bounds import _limited

MODULE = textwrap.dedent(
    """
    import numpy as np
    X = np.arange(6.0).reshape(2, 3)
    deep = {"d": ("nn.softmax", [X], {"axis": eval("[" * 90 + "]" * 90)})}
    esckw = {"k": ("nn.softmax", [X], {"\\x1b[2J": 1})}
    intkw = {"k": ("nn.softmax", [X], {5: 1})}
    roibig = {"r": ("roi.roi_align", [np.zeros((1, 1, 4, 4)), np.array([[0, 0, 0, 1, 1.0]]), [50000, 50000]], {})}
    zs = {"z": ("nn.softmax", [np.lib.stride_tricks.as_strided(np.zeros(1), shape=(2**16, 2**16), strides=(0, 0))], {})}
    class S(str):
        def __str__(self): raise RuntimeError
        __repr__ = __str__
    badname = {S("x"): ("nn.softmax", [X], {})}
    badfn = {"f": (S("nn.softmax"), [X], {})}
    class BadStr(Exception):
        def __str__(self): raise RuntimeError
    def badstr(): raise BadStr()
    def oom(): raise MemoryError
    def exit3(): raise SystemExit(3)
    def exit0(): raise SystemExit(0)
    bigint = {"bi": ("nn.softmax", [X], {"axis": 10**5000})}
    ok = {"soft": ("nn.softmax", [X], {})}
    """
)

CASES = {  # attr -> what the refusal names
    "bigint": "input value 2**16609.. is beyond the user-store bound of 4096",
    "deep": "nested too deeply",
    "esckw": "keyword '\\x1b[2J' is not an identifier",
    "intkw": "a keyword: expected a string, got int",
    "roibig": "input value 50000 is beyond the user-store bound of 4096",
    "zs": "more than the 4294967296 bytes a user store file may hold",
    "badname": "a case name: expected a string, got S (a str subclass",
    "badfn": "function (e.g. 'nn.softmax'): expected a string, got S",
    "badstr": "calling it raised BadStr: (unprintable)",
    "oom": "calling it raised MemoryError",
    "exit3": "calling it raised SystemExit: 3",
    "exit0": "calling it raised SystemExit: 0",
}


@pytest.fixture
def module(tmp_path, monkeypatch):
    (tmp_path / "hostile_cases.py").write_text(MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def _write_store(module, attr, out):
    return _limited("golden", "write-store", str(out), "--cases", f"hostile_cases:{attr}", cwd=module)


@pytest.mark.parametrize("attr", sorted(CASES))
def test_a_hostile_case_module_is_a_one_line_refusal(module, attr):
    out = module / "out"
    p = _write_store(module, attr, out)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr[-800:])
    assert "Traceback" not in p.stderr and p.stdout == "", p.stderr[-800:]
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("deformer-ref: ") and lines[0].isprintable(), lines
    assert CASES[attr] in lines[0], lines[0]
    assert not out.exists()  # no empty directory left behind


def test_the_api_refuses_the_same_with_valueerror(module):
    import hostile_cases as h

    for attr in ("deep", "esckw", "intkw", "roibig", "zs", "badname", "badfn"):
        with pytest.raises(ValueError, match="cases|case "):
            golden.write_store(module / "api", getattr(h, attr))
        assert not (module / "api").exists()


def test_a_non_empty_directory_that_is_not_a_store_is_refused(module):
    import hostile_cases as h

    d = module / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("my own file")
    with pytest.raises(RefusedWrite, match="not a store"):
        golden.write_store(d, h.ok)
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt"]
    golden.write_store(module / "empty", h.ok)  # a new or empty directory, or a user store, is written
    golden.write_store(module / "empty", h.ok)
    assert (module / "empty" / "manifest.json").is_file()
    assert golden.verify(golden_dir=module / "empty").passed == ["nn/soft"]

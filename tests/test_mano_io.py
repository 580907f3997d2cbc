"""mano.load against hostile files (spec/mano.md MANO-17..MANO-21): every attack ends in a
MANOLoadError naming the file, before any large allocation; save paths are used exactly."""

import io
import os
import pickle
import subprocess
import sys
import textwrap
import warnings
import zipfile

import numpy as np
import pytest

from deformer_ref import mano
from deformer_ref import params as P
from deformer_ref.mano import io as mio
from tests.mano_pkl import Ch, Py2Pickler, Select, dumps_official, official_dict

MODEL = mano.synthetic("right", 0)


class _Strided:
    """Pickles as numpy.ndarray(shape, dtype, buffer, offset, strides): a zero-stride view of 8 bytes."""

    def __init__(self, shape, dtype="<i8"):
        self.shape, self.dtype = shape, np.dtype(dtype)

    def __reduce__(self):
        return np.ndarray, (self.shape, self.dtype, b"\0" * 8, 0, (0,) * len(self.shape))


class _FakeArray:
    """Pickles as numpy's own _reconstruct + BUILD with a chosen (shape, raw bytes) state."""

    def __init__(self, shape, raw, dtype="<f8"):
        self.shape, self.raw, self.dtype = shape, raw, np.dtype(dtype)

    def __reduce__(self):
        recon = np.zeros(0).__reduce__()[0]
        return recon, (np.ndarray, (0,), b"b"), (1, self.shape, self.dtype, False, self.raw)


def _pkl(tmp_path, d, name="MANO_RIGHT.pkl"):
    path = tmp_path / name
    buf = io.BytesIO()
    Py2Pickler(buf, protocol=2).dump(d)
    path.write_bytes(buf.getvalue())
    return path


def _refused(path, match, side="right"):
    with pytest.raises(mano.MANOLoadError, match=match) as info:
        mano.load(path, side=side)
    assert str(path) in str(info.value)
    return str(info.value)


# ---- MANO-17: only regular files, refused before opening -----------------------------------------


def test_directory_fifo_and_device_are_refused(tmp_path):
    _refused(tmp_path, "not a regular file \\(a directory\\)")
    fifo = tmp_path / "MANO_RIGHT.pkl"
    os.mkfifo(fifo)  # opening it for reading would block forever
    _refused(fifo, "not a regular file \\(a FIFO\\)")
    if os.path.exists("/dev/zero"):
        _refused("/dev/zero", "not a regular file \\(a character device\\)")
    _refused(tmp_path / "missing.pkl", "cannot be read")


def test_oversized_file_is_refused_before_reading(tmp_path, monkeypatch):
    path = tmp_path / "m.pkl"
    path.write_bytes(dumps_official(MODEL))
    monkeypatch.setattr(mio, "MAX_FILE_BYTES", path.stat().st_size - 1)
    _refused(path, "exceeds the limit")


# ---- MANO-19: pickled arrays are built only from exactly-sized raw bytes -------------------------


def test_zero_stride_kintree_table_is_refused(tmp_path):
    d = official_dict(MODEL)
    d["kintree_table"] = _Strided((2, 10**9))  # was a 3 GB allocation
    msg = _refused(_pkl(tmp_path, d), "kintree_table")
    assert "never built by _reconstruct" in msg


def test_declared_shape_larger_than_bytes_is_refused(tmp_path):
    d = official_dict(MODEL)
    d["posedirs"] = _FakeArray((778, 3, 135), b"\0" * 64)
    _refused(_pkl(tmp_path, d), r"posedirs: shape \(778, 3, 135\) float64 needs 2520720 bytes, the file holds 64")
    d["posedirs"] = _FakeArray((10**6, 10**6), b"\0" * 8)
    _refused(_pkl(tmp_path, d), "posedirs: shape .* more than the limit")
    d["posedirs"] = _FakeArray((4,), [1, 2, 3, 4], dtype="O")
    _refused(_pkl(tmp_path, d), "posedirs: dtype 'O8?' is not allowed")


def test_select_with_huge_or_out_of_range_idxs_is_refused(tmp_path):
    big = np.zeros((778, 3, 20))
    d = official_dict(MODEL)
    sel = Select(Ch(big), np.zeros(1), (778, 3, 10))
    sel.state["idxs"] = _Strided((10**9,))  # was a 6 GB gather
    d["shapedirs"] = sel
    _refused(_pkl(tmp_path, d), "shapedirs \\(Select idxs\\)")
    sel.state["idxs"] = _FakeArray((10**9,), b"\0" * 8, dtype="<i8")
    _refused(_pkl(tmp_path, d), "Select idxs.*more than the limit")
    d["shapedirs"] = Select(Ch(big), np.full(778 * 30, big.size), (778, 3, 10))
    _refused(_pkl(tmp_path, d), "Select idxs out of range")
    d["shapedirs"] = Select(Ch(big), np.arange(10), (10**5, 10**5))
    _refused(_pkl(tmp_path, d), "preferred_shape.*more than the limit")
    d["shapedirs"] = Select(Ch(big), np.arange(10), (778, 3, 10))
    _refused(_pkl(tmp_path, d), "Select has 10 idxs for preferred_shape")


def test_bad_csc_structure_is_refused(tmp_path):
    d = official_dict(MODEL)
    st = d["J_regressor"].state
    good = dict(st)
    st["indptr"] = good["indptr"][::-1].copy()
    _refused(_pkl(tmp_path, d), "J_regressor: csc indptr")
    st.update(good, indices=good["indices"] + 10**6)
    _refused(_pkl(tmp_path, d), "J_regressor: csc row indices out of range")
    st.update(good, _shape=(10**6, 10**6))
    _refused(_pkl(tmp_path, d), "J_regressor \\(csc _shape\\).*more than the limit")


@pytest.mark.parametrize("opcode, proto", [(b"\x8e", 4), (b"\x8d", 4), (b"\x96", 5)])
def test_counted_pickle_arguments_beyond_the_file_are_refused(tmp_path, opcode, proto):
    path = tmp_path / "counted.pkl"  # BINBYTES8 / BINUNICODE8 / BYTEARRAY8 claiming 1 TB
    path.write_bytes(bytes([0x80, proto]) + opcode + (2**40).to_bytes(8, "little") + b"abc")
    _refused(path, "truncated or corrupt pickle")


def test_kintree_table_is_validated(tmp_path):
    d = official_dict(MODEL)
    d["kintree_table"] = d["kintree_table"][:, :15]
    _refused(_pkl(tmp_path, d), r"kintree_table: expected shape \(2, 16\)")
    d = official_dict(MODEL)
    d["kintree_table"] = d["kintree_table"][:, ::-1].copy()
    _refused(_pkl(tmp_path, d), "kintree_table: row 1 must be the joint ids")


def test_nested_records_and_missing_state_are_refused(tmp_path):
    d = official_dict(MODEL)
    x = Ch(np.zeros((778, 3)))
    for _ in range(20):
        outer = Ch.__new__(Ch)
        outer.state = {"x": x}
        x = outer
    d["v_template"] = x
    _refused(_pkl(tmp_path, d), "v_template: records nested deeper")
    d = official_dict(MODEL)
    del d["f"]
    _refused(_pkl(tmp_path, d), "missing keys \\['f'\\]")


# ---- MANO-18/19: npz members checked against their declared sizes before reading ------------------


def _npz_with(tmp_path, name, member, data, compress=zipfile.ZIP_STORED):
    path = tmp_path / name
    mano.save_npz(MODEL, path)
    with zipfile.ZipFile(path, "a", compression=compress) as zf:
        with zf.open(member, "w", force_zip64=True) as fh:
            for chunk in data:
                fh.write(chunk)
    return path


def _npy_header(shape, dtype="<f8"):
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_npz_zip_bomb_is_refused(tmp_path):
    # 48 MB of zeros deflate to ~50 kB: the member's declared size is over the cap
    chunks = [_npy_header((6 * 2**20,))] + [bytes(2**20)] * 48
    path = _npz_with(tmp_path, "bomb.npz", "hands_coeffs.npy", chunks, zipfile.ZIP_DEFLATED)
    plain = tmp_path / "plain.npz"
    mano.save_npz(MODEL, plain)
    assert path.stat().st_size < plain.stat().st_size + 2**20
    _refused(path, "member 'hands_coeffs': declared size .* exceeds the limit")


def test_npz_header_larger_than_member_is_refused(tmp_path):
    path = _npz_with(tmp_path, "lie.npz", "extra.npy", [_npy_header((10**6,)) + bytes(80)])
    _refused(path, "member 'extra': header declares \\(1000000,\\) float64")
    path = _npz_with(tmp_path, "huge.npz", "extra.npy", [_npy_header((10**9, 10**3)) + bytes(8)])
    _refused(path, "member 'extra': shape .* more than the limit")
    path = _npz_with(tmp_path, "obj.npz", "extra.npy", [_npy_header((1,), "|O") + bytes(8)])
    _refused(path, "member 'extra': dtype object is not allowed")


def test_forged_compression_ratio_is_refused(tmp_path):
    path = _npz_with(tmp_path, "forged.npz", "extra.npy", [_npy_header((4,)) + bytes(32)], zipfile.ZIP_DEFLATED)
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("extra.npy")
    # patch the declared uncompressed size (local header and central directory) to 30 MB
    pair = info.compress_size.to_bytes(4, "little") + info.file_size.to_bytes(4, "little")
    fake = info.compress_size.to_bytes(4, "little") + (30 * 2**20).to_bytes(4, "little")
    assert raw.count(pair) >= 1  # the central directory (what zipfile reads)
    raw = bytearray(bytes(raw).replace(pair, fake))
    path.write_bytes(bytes(raw))
    _refused(path, "member 'extra': declared size 31457280 bytes from \\d+ compressed bytes is beyond deflate's")


def test_truncated_npz(tmp_path):
    path = tmp_path / "t.npz"
    mano.save_npz(MODEL, path)
    path.write_bytes(path.read_bytes()[:5000])
    _refused(path, "not a readable .npz")


# ---- MANO-21: the side comes from the contents or the argument ------------------------------------


def test_side_from_file_or_argument_never_the_name(tmp_path):
    left = mano.synthetic("left", 0)
    path = tmp_path / "MANO_RIGHT.npz"  # a misleading name
    mano.save_npz(left, path)
    assert mano.load(path).side == "left"
    _refused(path, "the file is a 'left' model, side='right' was passed", side="right")
    pkl = tmp_path / "MANO_LEFT.pkl"
    pkl.write_bytes(dumps_official(left))
    _refused(pkl, "side: the file does not record", side=None)
    assert mano.load(pkl, side="left").side == "left"
    _refused(pkl, "side: expected 'right', 'left' or None", side="LEFT")
    z = tmp_path / "noside.npz"
    np.savez(z, **MODEL.arrays())
    _refused(z, "does not record", side=None)
    assert mano.load(z, side="right").side == "right"


# ---- INPUT-10: saving at exactly the given path, atomically ---------------------------------------


def test_save_paths_are_used_exactly(tmp_path):
    p = tmp_path / "model_without_suffix"
    mano.save_npz(MODEL, p)
    assert sorted(os.listdir(tmp_path)) == ["model_without_suffix"]
    assert np.array_equal(mano.load(p).posedirs, MODEL.posedirs)
    q = tmp_path / "params.bin"
    prm = {"a.weight": np.arange(6.0).reshape(2, 3)}
    P.save_params(prm, q)
    assert sorted(os.listdir(tmp_path)) == ["model_without_suffix", "params.bin"]
    assert np.array_equal(P.load_params(q)["a.weight"], prm["a.weight"])


def test_failed_save_leaves_the_old_file(tmp_path, monkeypatch):
    p = tmp_path / "m.npz"
    mano.save_npz(MODEL, p)
    before = p.read_bytes()
    with pytest.raises(TypeError, match="params\\['x'\\]"):
        P.save_params({"x": object()}, p)

    def half_then_fail(fh, **arrays):  # a crash in the middle of writing
        fh.write(b"PK\x03\x04 partial")
        raise OSError("disk full")

    from deformer_ref import _io

    monkeypatch.setattr(_io.np, "savez", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        P.save_params({"x": np.zeros(3)}, p)
    assert p.read_bytes() == before and os.listdir(tmp_path) == ["m.npz"]


# ---- every bomb under a 3 GB address-space limit, in a subprocess ---------------------------------


def test_bombs_under_a_memory_limit(tmp_path):
    d = official_dict(MODEL)
    d["kintree_table"] = _Strided((2, 10**9))
    _pkl(tmp_path, d, "stride.pkl")
    d = official_dict(MODEL)
    sel = Select(Ch(np.zeros((778, 3, 20))), np.zeros(1), (778, 3, 10))
    sel.state["idxs"] = _Strided((10**9,))
    d["shapedirs"] = sel
    _pkl(tmp_path, d, "select.pkl")
    chunks = [_npy_header((6 * 2**20,))] + [bytes(2**20)] * 48
    _npz_with(tmp_path, "bomb.npz", "hands_coeffs.npy", chunks, zipfile.ZIP_DEFLATED)
    (tmp_path / "bytes8.pkl").write_bytes(b"\x80\x04\x8e" + (2**31).to_bytes(8, "little") + b"abc")
    script = textwrap.dedent(f"""
        import os, resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))
        from deformer_ref import mano
        for name in ("stride.pkl", "select.pkl", "bomb.npz", "bytes8.pkl"):
            try:
                mano.load(os.path.join({str(tmp_path)!r}, name), side="right")
                print(name, "LOADED")
            except mano.MANOLoadError as exc:
                print(name, "REFUSED", name in str(exc))
    """)
    env = {
        **os.environ,
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": os.getcwd() + os.pathsep + os.environ.get("PYTHONPATH", ""),
    }
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split("\n")[:4] == [
        "stride.pkl REFUSED True",
        "select.pkl REFUSED True",
        "bomb.npz REFUSED True",
        "bytes8.pkl REFUSED True",
    ], res.stdout + res.stderr[-2000:]


def test_pickle_protocols_round_trip(tmp_path):
    """Python 3 pickles of the plain-array dict (protocol 2 uses _codecs.encode for bytes) load too."""
    d = {k: np.asarray(v) for k, v in MODEL.arrays().items()}
    d["kintree_table"] = np.stack([d.pop("parents"), np.arange(16)])
    d["f"] = d.pop("faces")
    for proto in (2, 4, 5):
        path = tmp_path / f"p{proto}.pkl"
        path.write_bytes(pickle.dumps(d, protocol=proto))
        got = mano.load(path, side="right")
        assert all(np.array_equal(getattr(got, k), v) for k, v in MODEL.arrays().items())


# ---- MANO-23: pathological values name the file and the field, never a raw OverflowError ----------


def _kt(dtype, where, value):
    kt = official_dict(MODEL)["kintree_table"].astype(dtype)
    kt[where] = value
    return kt


def _faces(dtype, value):
    f = MODEL.faces.astype(dtype)
    f[0, 0] = value
    return f


def _with_state(rec, **state):
    rec.state.update(state)
    return rec


BASE = official_dict(MODEL)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("hands_mean", 10**400, "hands_mean: an integer of 401 digits does not fit in 64 bits"),
        ("hands_mean", -(10**400), "hands_mean: an integer of 401 digits"),
        pytest.param("hands_mean", 10**5000, "hands_mean: an integer of 5001 digits", id="int-beyond-str-limit"),
        ("weights", 2**64, "weights: an integer of 20 digits"),
        ("hands_mean", [10**400] * 45, "hands_mean: expected an array, got list"),
        ("hands_mean", [[10**400]], "hands_mean: expected an array, got list"),
        ("hands_mean", float("1e400"), r"MANOModel.hands_mean: expected shape \(45,\)"),
        ("hands_mean", float("nan"), r"MANOModel.hands_mean: expected shape \(45,\)"),
        ("hands_mean", Ch(np.full(45, np.nan)), "MANOModel.hands_mean: contains 45 non-finite"),
        ("v_template", np.full((778, 3), -np.inf), "MANOModel.v_template: contains 2334 non-finite"),
        ("weights", np.full((778, 16), 1e308), "MANOModel.weights: rows must sum to 1"),  # the sum overflows
        ("kintree_table", _kt(np.float64, (0, 3), np.inf), "kintree_table: expected integers"),
        ("kintree_table", _kt(np.float64, (0, 3), 1e300), r"kintree_table: values must lie in \[-1, 4294967295\]"),
        ("kintree_table", _kt(np.uint64, (0, 0), 2**64 - 1), "kintree_table: values must lie in"),  # not -1
        ("f", _faces(np.float64, np.inf), "f: expected integers"),
        ("f", _faces(np.uint64, 2**64 - 1), r"f: values must lie in \[0, 4294967295\]"),
        ("f", _faces(np.int64, -(2**63)), "f: values must lie in"),
        ("shapedirs", _with_state(BASE["shapedirs"], preferred_shape=(10**400, 3, 10)), "entry 0 is more than"),
        (
            "shapedirs",
            _with_state(Select(Ch(np.zeros(4)), [0], (1,)), idxs=np.array([2**64 - 1], np.uint64)),
            "idxs.*does not fit",
        ),
        ("J_regressor", _with_state(BASE["J_regressor"], _shape=(16, 10**400)), r"csc _shape\): entry 1 is more"),
        ("posedirs", _FakeArray((2,), "\u1234" * 16), "posedirs: array data must be raw bytes, got text"),
        ("posedirs", _FakeArray((10**400,), b""), "posedirs: entry 0 is more than the limit"),
    ],
)
def test_pathological_values_name_the_file_and_the_field(tmp_path, field, value, match):  # MANO-23
    d = official_dict(MODEL)
    d[field] = value
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")  # no RuntimeWarning or FloatingPointError escapes either
        msg = _refused(_pkl(tmp_path, d), match)
    assert len(msg) < 600, msg  # the 401-digit number is never printed


def test_pathological_npz_integers_name_the_file_and_the_field(tmp_path):  # MANO-23
    for name, arrays, match in (
        ("parents", {"parents": np.array([2**64 - 1, *MODEL.parents[1:]], np.uint64)}, "kintree_table: values must"),
        ("faces", {"faces": _faces(np.float64, np.nan)}, "f: expected integers"),
        ("hands_mean", {"hands_mean": np.full(45, np.inf, np.float16)}, "MANOModel.hands_mean: contains 45"),
    ):
        path = tmp_path / f"{name}.npz"
        np.savez(path, **{**MODEL.arrays(), **arrays, "side": np.array("right")})
        with warnings.catch_warnings(), np.errstate(all="raise"):
            warnings.simplefilter("error")
            _refused(path, match)

"""Loading MANO models: the official .pkl (no chumpy, no code execution) and .npz (MANO-2, MANO-3,
MANO-17..MANO-21): every size is checked before anything is allocated."""

from __future__ import annotations

import io
import pickle
import pickletools
import struct

import numpy as np

from .. import _checks as C
from .. import _io
from .model import NUM_JOINTS, MANOModel

__all__ = ["load", "save_npz", "MANOLoadError"]

# MANO-18: limits. The largest array of a MANO file is posedirs (778 x 3 x 135 = 315,090 values,
# 2.5 MB) or hands_coeffs (1554 x 45); the release pkl is ~4 MB.
MAX_FILE_BYTES = 64 * 2**20
MAX_ARRAY_ELEMENTS = 2**21  # per array (16 MB as float64)
MAX_TOTAL_ELEMENTS = 2**23  # per file, every array counted
_MAX_DEPTH = 8  # nesting of chumpy records (Select of Ch of ...)
MAX_PICKLE_OPS = 2**20  # the release pkl has a few hundred opcodes


class MANOLoadError(ValueError):
    """A MANO file could not be read or was refused (names the file and the field)."""


# ---- inert records: the unpickler builds nothing but these, plain containers and bytes -----------


class _Record:
    """An inert stand-in for a pickled object: it only keeps its constructor args and state."""

    kind = "record"
    args = ()
    state = None

    def __init__(self, *args):
        self.args = args

    def __setstate__(self, state):
        self.state = state


class _ArrayRecord(_Record):
    kind = "numpy.ndarray"


class _DtypeRecord(_Record):
    kind = "numpy.dtype"


class _ChRecord(_Record):
    kind = "chumpy.ch.Ch"


class _SelectRecord(_Record):
    kind = "chumpy.reordering.Select"


class _CscRecord(_Record):
    kind = "scipy.sparse.csc_matrix"


def _reconstruct(cls, shape=None, typecode=None):  # numpy's _reconstruct(ndarray, (0,), b'b'): a record
    if cls is not _ArrayRecord:
        raise MANOLoadError(f"_reconstruct of {getattr(cls, 'kind', type(cls).__name__)}: only numpy.ndarray")
    return _ArrayRecord()


def _frombuffer(buf, dtype, shape, order):  # numpy's protocol-5 array reduction: a record, checked later
    rec = _ArrayRecord()
    rec.state = (1, shape, dtype, order == "F", buf)
    return rec


def _latin1_encode(text, encoding="latin1"):  # _codecs.encode as Python 3 protocol-2 pickles use it for bytes
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise MANOLoadError("_codecs.encode: only (str, 'latin1') is allowed")
    return text.encode("latin1")


# MANO-3: every global a MANO pickle may name, and what it becomes. Nothing else is resolved.
_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"): _reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _reconstruct,
    ("numpy.core.numeric", "_frombuffer"): _frombuffer,
    ("numpy._core.numeric", "_frombuffer"): _frombuffer,
    ("numpy", "ndarray"): _ArrayRecord,
    ("numpy", "dtype"): _DtypeRecord,
    ("__builtin__", "set"): set,
    ("builtins", "set"): set,
    ("_codecs", "encode"): _latin1_encode,
    ("chumpy.ch", "Ch"): _ChRecord,
    ("chumpy.reordering", "Select"): _SelectRecord,
    ("scipy.sparse.csc", "csc_matrix"): _CscRecord,
    ("scipy.sparse._csc", "csc_matrix"): _CscRecord,
}


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        obj = _ALLOWED.get((module, name))
        if obj is None:
            raise MANOLoadError(
                f"refused global '{module}.{name}': a MANO file only needs numpy arrays, "
                f"chumpy Ch/Select records and a scipy csc_matrix"
            )
        return obj


# ---- records -> arrays, every size checked before allocation (MANO-19) ----------------------------

_DTYPE_CODES = {"f8", "f4", "f2", "i8", "i4", "i2", "i1", "u8", "u4", "u2", "u1", "b1"}


def _dtype(rec, where):
    if not isinstance(rec, _DtypeRecord) or not rec.args or not isinstance(rec.args[0], str):
        raise MANOLoadError(f"{where}: expected a numpy dtype record, got {_kind(rec)}")
    code = rec.args[0]
    if code not in _DTYPE_CODES:
        raise MANOLoadError(f"{where}: dtype '{code:.20}' is not allowed (real numbers, integers or bool only)")
    order = rec.state[1] if isinstance(rec.state, tuple) and len(rec.state) > 1 else "|"
    if order not in ("<", ">", "|", "="):
        raise MANOLoadError(f"{where}: bad byte order {order!r:.20}")
    dt = np.dtype(code)
    return dt.newbyteorder(order) if order in "<>" else dt


def _array(rec, where, budget):
    """ndarray.__setstate__'s state (version, shape, dtype, is_fortran, raw bytes) -> a new array,
    built by frombuffer + reshape after checking len(raw) == prod(shape) * itemsize exactly."""
    st = rec.state
    if not isinstance(st, tuple) or len(st) not in (4, 5):
        raise MANOLoadError(f"{where}: an ndarray record without a valid state (never built by _reconstruct)")
    shape, dtype_rec, fortran, raw = st[-4:]
    if isinstance(shape, list):
        shape = tuple(shape)
    n = _io.checked_count(shape, where, MANOLoadError, MAX_ARRAY_ELEMENTS)
    dt = _dtype(dtype_rec, where)
    if isinstance(raw, str):  # a Python-2 str read with encoding="latin1"
        raw = raw.encode("latin1")
    if isinstance(raw, pickle.PickleBuffer):
        raw = raw.raw()
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        raise MANOLoadError(f"{where}: array data must be raw bytes, got {type(raw).__name__}")
    if len(raw) != n * dt.itemsize:  # len(memoryview) counts bytes: raw() is 1-D uint8
        raise MANOLoadError(f"{where}: shape {shape} {dt} needs {n * dt.itemsize} bytes, the file holds {len(raw)}")
    budget.take(n, where)
    arr = np.frombuffer(bytes(raw), dtype=dt, count=n).reshape(shape, order="F" if fortran else "C")
    return np.array(arr, dtype=dt.newbyteorder("="), copy=True)


class _Budget:
    """MANO-18's per-file total of allocated elements."""

    def __init__(self):
        self.used = 0

    def take(self, n, where):
        self.used += n
        if self.used > MAX_TOTAL_ELEMENTS:
            raise MANOLoadError(f"{where}: the file's arrays exceed {MAX_TOTAL_ELEMENTS} elements in total")


def _kind(obj):
    return getattr(obj, "kind", type(obj).__name__)


def _state(rec, keys, where):
    st = rec.state
    if isinstance(rec, _CscRecord) and isinstance(st, dict) and "_shape" not in st and "shape" in st:
        st = {**st, "_shape": st["shape"]}
    if not isinstance(st, dict) or any(k not in st for k in keys):
        raise MANOLoadError(f"{where}: {rec.kind} record without {'/'.join(keys)}")
    return st


def _numeric(obj, where, budget, depth=0):
    """Any record (array, Ch, Select, csc) -> a numeric ndarray."""
    if depth > _MAX_DEPTH:
        raise MANOLoadError(f"{where}: records nested deeper than {_MAX_DEPTH}")
    if isinstance(obj, _ArrayRecord):
        return _array(obj, where, budget)
    if isinstance(obj, _ChRecord):
        return _numeric(_state(obj, ("x",), where)["x"], where, budget, depth + 1)
    if isinstance(obj, _SelectRecord):
        return _select(obj, where, budget, depth)
    if isinstance(obj, _CscRecord):
        return _csc(obj, where, budget, depth)
    if isinstance(obj, (int, float)) and not isinstance(obj, bool):
        return np.asarray(obj, dtype=np.float64)
    raise MANOLoadError(f"{where}: expected an array, got {_kind(obj)}")


def _int_array(obj, where, budget, depth):
    a = _numeric(obj, where, budget, depth + 1)
    if a.dtype.kind not in "iu":
        raise MANOLoadError(f"{where}: expected integers, got dtype {a.dtype}")
    return a.astype(np.int64).ravel()


def _shape_tuple(value, where, max_elements):
    if isinstance(value, list):
        value = tuple(value)
    if isinstance(value, tuple):
        value = tuple(int(s) if isinstance(s, (int, np.integer)) and not isinstance(s, bool) else s for s in value)
    return value, _io.checked_count(value, where, MANOLoadError, max_elements)


def _select(rec, where, budget, depth):
    """chumpy Select: a.ravel()[idxs].reshape(preferred_shape), idxs checked in range and in size."""
    st = _state(rec, ("a", "idxs", "preferred_shape"), where)
    shape, n = _shape_tuple(st["preferred_shape"], f"{where} (Select preferred_shape)", MAX_ARRAY_ELEMENTS)
    idx = _int_array(st["idxs"], f"{where} (Select idxs)", budget, depth)
    if idx.size != n:
        raise MANOLoadError(f"{where}: Select has {idx.size} idxs for preferred_shape {shape} ({n} elements)")
    src = _numeric(st["a"], f"{where} (Select source)", budget, depth + 1).ravel()
    if idx.size and (idx.min() < 0 or idx.max() >= src.size):
        raise MANOLoadError(f"{where}: Select idxs out of range [0, {src.size}): [{idx.min()}, {idx.max()}]")
    budget.take(n, where)
    return src[idx].reshape(shape)


def _csc(rec, where, budget, depth):
    """scipy csc_matrix state -> dense (duplicates summed, as toarray), structure checked first."""
    st = _state(rec, ("_shape", "data", "indices", "indptr"), where)
    (rows, cols), n = _csc_shape(st["_shape"], where)
    data = _numeric(st["data"], f"{where} (csc data)", budget, depth + 1).ravel()
    if data.dtype.kind not in "fiu":
        raise MANOLoadError(f"{where}: csc data must be numeric, got dtype {data.dtype}")
    indices = _int_array(st["indices"], f"{where} (csc indices)", budget, depth)
    indptr = _int_array(st["indptr"], f"{where} (csc indptr)", budget, depth)
    if indptr.size != cols + 1 or indptr[0] != 0 or np.any(np.diff(indptr) < 0) or indptr[-1] != indices.size:
        raise MANOLoadError(f"{where}: csc indptr must be {cols + 1} non-decreasing offsets from 0 to nnz")
    if data.size != indices.size:
        raise MANOLoadError(f"{where}: csc data ({data.size}) and indices ({indices.size}) differ in length")
    if indices.size and (indices.min() < 0 or indices.max() >= rows):
        raise MANOLoadError(f"{where}: csc row indices out of range [0, {rows})")
    budget.take(n, where)
    dense = np.zeros((rows, cols))
    col = np.repeat(np.arange(cols), np.diff(indptr))
    np.add.at(dense, (indices, col), data.astype(np.float64))
    return dense


def _csc_shape(value, where):
    shape, n = _shape_tuple(value, f"{where} (csc _shape)", MAX_ARRAY_ELEMENTS)
    if len(shape) != 2:
        raise MANOLoadError(f"{where}: csc _shape must have 2 entries, got {shape}")
    return shape, n


# ---- the two formats ------------------------------------------------------------------------------

_NEED = [
    "v_template",
    "shapedirs",
    "posedirs",
    "J_regressor",
    "weights",
    "kintree_table",
    "f",
    "hands_components",
    "hands_mean",
]


def _kintree(kt, path):
    """MANO-20: kintree_table (2, 16) integers, row 1 = 0..15 (the joint ids); row 0 the parents."""
    if kt.shape != (2, NUM_JOINTS) or kt.dtype.kind not in "iuf":
        raise MANOLoadError(
            f"{path}: kintree_table: expected shape (2, {NUM_JOINTS}) integers, got {tuple(kt.shape)} {kt.dtype}"
        )
    if kt.dtype.kind == "f" and not np.all(kt == np.round(kt)):
        raise MANOLoadError(f"{path}: kintree_table: expected integers")
    if not np.array_equal(kt[1], np.arange(NUM_JOINTS)):
        raise MANOLoadError(f"{path}: kintree_table: row 1 must be the joint ids 0..15, got {kt[1].tolist()}")
    return kt[0].astype(np.int64)


def _model(vals, path, side):
    try:
        return MANOModel(
            v_template=vals["v_template"],
            shapedirs=vals["shapedirs"],
            posedirs=vals["posedirs"],
            J_regressor=vals["J_regressor"],
            weights=vals["weights"],
            parents=_kintree(vals["kintree_table"], path),
            faces=vals["f"],
            hands_components=vals["hands_components"],
            hands_mean=vals["hands_mean"],
            side=side,
        )
    except MANOLoadError:
        raise
    except (ValueError, TypeError) as exc:
        raise MANOLoadError(f"{path}: {exc}") from None


def _side(path, side, from_file):
    """MANO-21: the side is the file's own (npz 'side') or the argument; both given must agree."""
    if side is not None and side not in ("right", "left"):
        raise MANOLoadError(f"{path}: side: expected 'right', 'left' or None, got {side!r:.40}")
    if from_file is not None and from_file not in ("right", "left"):
        raise MANOLoadError(f"{path}: member 'side': expected 'right' or 'left', got {from_file!r:.40}")
    if side is not None and from_file is not None and side != from_file:
        raise MANOLoadError(f"{path}: side: the file is a {from_file!r} model, side={side!r} was passed")
    got = side or from_file
    if got is None:
        raise MANOLoadError(
            f"{path}: side: the file does not record its side (the official .pkl does not); "
            f"pass side='right' or side='left'"
        )
    return got


def _prescan(path, raw):
    """MANO-19: walk the opcodes first (no objects built): every counted string / bytes argument
    must fit in the file, so the unpickler never allocates a length the file does not hold."""
    try:
        for i, _ in enumerate(pickletools.genops(raw)):
            if i >= MAX_PICKLE_OPS:
                raise MANOLoadError(f"{path}: more than {MAX_PICKLE_OPS} pickle opcodes")
    except MANOLoadError:
        raise
    except (ValueError, EOFError, UnicodeDecodeError, OverflowError, struct.error) as exc:
        raise MANOLoadError(f"{path}: truncated or corrupt pickle ({type(exc).__name__}: {exc})") from None


def _load_pkl(path, raw, side):
    _prescan(path, raw)
    try:
        d = _RestrictedUnpickler(io.BytesIO(raw), encoding="latin1").load()
    except MANOLoadError as exc:
        raise MANOLoadError(f"{path}: {exc}") from None
    except RecursionError:
        raise MANOLoadError(f"{path}: pickle nested too deeply") from None
    except MemoryError:
        raise MANOLoadError(f"{path}: pickle needs more memory than a MANO file can") from None
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        AttributeError,
        IndexError,
        KeyError,
        OverflowError,
        UnicodeDecodeError,
        struct.error,
    ) as exc:
        raise MANOLoadError(f"{path}: truncated or corrupt pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(d, dict):
        raise MANOLoadError(f"{path}: expected a pickled dict, got {_kind(d)}")
    missing = [k for k in _NEED if k not in d]
    if missing:
        raise MANOLoadError(f"{path}: missing keys {missing}")
    budget = _Budget()
    vals = {k: _numeric(d[k], f"{path}: {k}", budget) for k in _NEED}
    return _model(vals, path, _side(path, side, None))


def _load_npz(path, side):
    d = _io.read_npz(
        path,
        MANOLoadError,
        max_bytes=MAX_FILE_BYTES,
        max_elements=MAX_ARRAY_ELEMENTS,
        max_total=MAX_TOTAL_ELEMENTS,
        text_members=("side",),
    )
    from_file = str(d.pop("side")[()]) if "side" in d else None
    if "kintree_table" not in d and "parents" in d:
        p = d["parents"]
        if p.shape != (NUM_JOINTS,):
            raise MANOLoadError(f"{path}: parents: expected shape ({NUM_JOINTS},), got {tuple(p.shape)}")
        d["kintree_table"] = np.stack([p, np.arange(NUM_JOINTS).astype(p.dtype)])  # MANO-20 checks the dtype
    if "f" not in d and "faces" in d:
        d["f"] = d["faces"]
    missing = [k for k in _NEED if k not in d]
    if missing:
        raise MANOLoadError(f"{path}: missing members {missing}")
    return _model(d, path, _side(path, side, from_file))


def load(path, side=None) -> MANOModel:
    """MANO-2/3/17..21. Load a MANO model from the official .pkl (Python-2 pickle, chumpy objects)
    or an .npz; the format is told by the file's first bytes, not its name.

    Only a regular file of at most 64 MB is opened (a FIFO, directory or device is refused before
    opening). .pkl: a restricted unpickler (latin1) resolves only the globals of MANO-3 into inert
    records; arrays are built afterwards by frombuffer with their byte counts checked and every
    size capped (MANO-18/19). .npz: members' headers and sizes are checked before reading, no
    pickles. side: the npz's `side` member or the argument (both given must agree); the official
    pkl does not record it, so it needs side=. Every failure is a MANOLoadError naming the file.
    """
    try:
        path = C.as_path(path, "path")
    except (TypeError, ValueError) as exc:
        raise MANOLoadError(str(exc)) from None
    if side is not None and side not in ("right", "left"):
        raise MANOLoadError(f"{path}: side: expected 'right', 'left' or None, got {side!r:.40}")
    fh = _io.open_regular(path, MANOLoadError, MAX_FILE_BYTES)
    with fh:
        head = fh.read(4)
        if head[:4] == b"PK\x03\x04" or head[:4] == b"PK\x05\x06":
            is_zip, raw = True, None
        else:
            is_zip, raw = False, head + _io.read_bounded(fh, path, MANOLoadError, MAX_FILE_BYTES - len(head))
    if is_zip:
        return _load_npz(path, side)
    if not raw:
        raise MANOLoadError(f"{path}: empty file")
    _side(path, side, None)  # the official pkl does not record its side: fail before parsing
    return _load_pkl(path, raw, side)


def save_npz(model: MANOModel, path) -> None:
    """MANO-2. Write `model` as an uncompressed .npz at exactly `path` (no suffix appended),
    atomically (a temporary file in the same directory, then os.replace); `load` reads it back
    bit-exact, side included."""
    if not isinstance(model, MANOModel):
        raise TypeError(f"model: expected a MANOModel, got {type(model).__name__}")
    _io.save_npz_exact(C.as_path(path, "path"), {"side": np.array(model.side), **model.arrays()})

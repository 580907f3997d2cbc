"""The .pkl side of MANO loading (MANO-3, MANO-18, MANO-19): the restricted unpickler, which
resolves only MANO-3's globals into inert records (`_Record` and its kinds; no code runs, nothing
else is built), and the decoding of those records (ndarray, chumpy Ch / Select, scipy csc_matrix)
into numeric arrays with every byte count and size checked against the MANO-18 limits before
anything is allocated. Used by `deformer_ref.mano.io` (load), which re-exports these names.
"""

from __future__ import annotations

import pickle

import numpy as np

from .. import _io
from ._limits import _MAX_DEPTH, MAX_ARRAY_ELEMENTS, MAX_TOTAL_ELEMENTS, MANOLoadError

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
    shape, n = _shape_tuple(shape, where, MAX_ARRAY_ELEMENTS)
    dt = _dtype(dtype_rec, where)
    if isinstance(raw, str):  # a Python-2 str read with encoding="latin1"
        try:
            raw = raw.encode("latin1")
        except UnicodeEncodeError:  # a unicode string with characters above U+00FF is not bytes
            raise MANOLoadError(f"{where}: array data must be raw bytes, got text beyond latin-1") from None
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
    if isinstance(obj, float):
        return np.asarray(obj, dtype=np.float64)
    if isinstance(obj, int) and not isinstance(obj, bool):  # MANO-23: never a raw OverflowError
        if not -(2**63) <= obj < 2**63:
            raise MANOLoadError(f"{where}: an integer of {_digits(obj)} digits does not fit in 64 bits")
        return np.asarray(obj, dtype=np.int64)
    raise MANOLoadError(f"{where}: expected an array, got {_kind(obj)}")


def _digits(n: int) -> int:
    """The number of decimal digits of |n|, without str() (which refuses ints of over 4300 digits)."""
    n, d = abs(n), max(0, int((n.bit_length() - 1) * 0.30102999566398120) - 1) if n else 0
    while 10**d <= n:
        d += 1
    return max(d, 1)


def _int_array(obj, where, budget, depth):
    a = _numeric(obj, where, budget, depth + 1)
    if a.dtype.kind not in "iu":
        raise MANOLoadError(f"{where}: expected integers, got dtype {a.dtype}")
    if a.dtype.kind == "u" and a.size and a.max() > np.iinfo(np.int64).max:  # MANO-23: never wrapped
        raise MANOLoadError(f"{where}: index {a.max()} does not fit in int64")
    return a.astype(np.int64).ravel()


def _shape_tuple(value, where, max_elements):
    if isinstance(value, list):
        value = tuple(value)
    if isinstance(value, tuple):
        value = tuple(int(s) if isinstance(s, (int, np.integer)) and not isinstance(s, bool) else s for s in value)
        for i, s in enumerate(value):
            if isinstance(s, int) and s > max_elements:  # MANO-23: not a 400-digit number in the message
                raise MANOLoadError(f"{where}: entry {i} is more than the limit of {max_elements} elements")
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

"""Loading MANO models: the official .pkl (no chumpy, no code execution) and .npz (MANO-2, MANO-3,
MANO-17..MANO-21, MANO-23): every size is checked before anything is allocated.

This module reads the two formats and writes .npz; the MANO-18 limits and MANOLoadError are
_limits.py, the restricted unpickler and its records -> arrays decoding (MANO-3, MANO-19)
_pickle.py; their names are re-exported here.
"""

from __future__ import annotations

import io
import pickle
import pickletools
import struct

import numpy as np

from .. import _checks as check
from .. import _guard as guard
from .. import _io
from ._limits import (
    MAX_ARRAY_ELEMENTS,
    MAX_FILE_BYTES,
    MAX_PICKLE_OPS,
    MAX_TOTAL_ELEMENTS,
    MANOLoadError,
)
from ._pickle import (
    _Budget,
    _kind,
    _numeric,
    _RestrictedUnpickler,
)
from .model import NUM_JOINTS, MANOModel

__all__ = ["load", "save_npz", "MANOLoadError"]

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


def _integers(a, where, low, high):
    """MANO-23. An integer field (kintree_table, f) as int64: integers, or integral finite floats,
    every value in [low, high]; refused, never wrapped or cast from inf (uint64 2^64 - 1 is not -1)."""
    if a.dtype.kind not in "iuf":
        raise MANOLoadError(f"{where}: expected integers, got dtype {a.dtype}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a) & (a == np.round(a))):
        raise MANOLoadError(f"{where}: expected integers, got non-integral or non-finite floats")
    if a.size and (a.min() < low or a.max() > high):
        raise MANOLoadError(f"{where}: values must lie in [{low}, {high}], got [{a.min()}, {a.max()}]")
    return a.astype(np.int64)


def _kintree(kt, path):
    """MANO-20: kintree_table (2, 16) integers, row 1 = 0..15 (the joint ids); row 0 the parents
    (-1 or 4294967295 for the root, MANO-23)."""
    if kt.shape != (2, NUM_JOINTS) or kt.dtype.kind not in "iuf":
        raise MANOLoadError(
            f"{path}: kintree_table: expected shape (2, {NUM_JOINTS}) integers, got {tuple(kt.shape)} {kt.dtype}"
        )
    kt = _integers(kt, f"{path}: kintree_table", -1, 2**32 - 1)
    if not np.array_equal(kt[1], np.arange(NUM_JOINTS)):
        raise MANOLoadError(f"{path}: kintree_table: row 1 must be the joint ids 0..15, got {kt[1].tolist()}")
    return kt[0]


def _model(vals, path, side):
    try:
        return MANOModel(
            v_template=vals["v_template"],
            shapedirs=vals["shapedirs"],
            posedirs=vals["posedirs"],
            J_regressor=vals["J_regressor"],
            weights=vals["weights"],
            parents=_kintree(vals["kintree_table"], path),
            faces=_integers(np.asarray(vals["f"]), f"{path}: f", 0, 2**32 - 1),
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
    vals = {}
    for k in _NEED:
        try:
            vals[k] = _numeric(d[k], f"{path}: {k}", budget)
        except MANOLoadError:
            raise
        except Exception as exc:  # MANO-23: whatever a value does, the error names the file and field
            raise MANOLoadError(f"{path}: {k}: {guard.why(exc)}") from None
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
        path = check.as_path(path, "path")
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
    if not is_zip and not raw:
        raise MANOLoadError(f"{path}: empty file")
    if not is_zip:
        _side(path, side, None)  # the official pkl does not record its side: fail before parsing
    with np.errstate(all="ignore"):  # MANO-23: every value is checked explicitly, none raises or warns
        try:
            return _load_npz(path, side) if is_zip else _load_pkl(path, raw, side)
        except MANOLoadError:
            raise
        except Exception as exc:  # MANO-23: a failure nothing above foresaw still names the file
            raise MANOLoadError(f"{path}: could not be read ({guard.why(exc)})") from None


def save_npz(model: MANOModel, path) -> None:
    """MANO-2. Write `model` as an uncompressed .npz at exactly `path` (no suffix appended),
    atomically (a temporary file in the same directory, then os.replace); `load` reads it back
    bit-exact, side included."""
    if not isinstance(model, MANOModel):
        raise TypeError(f"model: expected a MANOModel, got {type(model).__name__}")
    _io.save_npz_exact(check.as_path(path, "path"), {"side": np.array(model.side), **model.arrays()})

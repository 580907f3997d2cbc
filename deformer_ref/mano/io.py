"""Loading MANO models: the official .pkl (no chumpy, no code execution) and .npz (MANO-2, MANO-3)."""
from __future__ import annotations

import os
import pickle

import numpy as np

from .model import MANOModel

__all__ = ["load", "save_npz", "MANOLoadError"]


class MANOLoadError(ValueError):
    """A MANO file could not be read or was refused (names the file and the reason)."""


class _Record:
    """An inert stand-in for a pickled chumpy / scipy object: it only keeps its state."""
    kind = "record"

    def __init__(self, *args):
        self.args = args
        self.state = None

    def __setstate__(self, state):
        self.state = state


class _ChRecord(_Record):
    kind = "chumpy.ch.Ch"


class _SelectRecord(_Record):
    kind = "chumpy.reordering.Select"


class _CscRecord(_Record):
    kind = "scipy.sparse.csc_matrix"


_RECONSTRUCT = np.zeros(0).__reduce__()[0]  # numpy's array reconstructor, whatever its module path

# MANO-3: every global a MANO pickle may name, and what it becomes. Nothing else is resolved.
_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"): lambda: _RECONSTRUCT,
    ("numpy._core.multiarray", "_reconstruct"): lambda: _RECONSTRUCT,
    ("numpy", "ndarray"): lambda: np.ndarray,
    ("numpy", "dtype"): lambda: np.dtype,
    ("__builtin__", "set"): lambda: set,
    ("builtins", "set"): lambda: set,
    ("chumpy.ch", "Ch"): lambda: _ChRecord,
    ("chumpy.reordering", "Select"): lambda: _SelectRecord,
    ("scipy.sparse.csc", "csc_matrix"): lambda: _CscRecord,
    ("scipy.sparse._csc", "csc_matrix"): lambda: _CscRecord,
}


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        make = _ALLOWED.get((module, name))
        if make is None:
            raise MANOLoadError(f"refused global '{module}.{name}': a MANO file only needs numpy arrays, "
                                f"chumpy Ch/Select records and a scipy csc_matrix")
        return make()


def _resolve(obj, where):
    """Turn records into numpy arrays (chumpy value, Select gather, csc -> dense)."""
    if isinstance(obj, _ChRecord):
        st = obj.state if isinstance(obj.state, dict) else {}
        if "x" not in st:
            raise MANOLoadError(f"{where}: chumpy Ch record without 'x'")
        return np.asarray(_resolve(st["x"], where), dtype=np.float64)
    if isinstance(obj, _SelectRecord):
        st = obj.state if isinstance(obj.state, dict) else {}
        for k in ("a", "idxs", "preferred_shape"):
            if k not in st:
                raise MANOLoadError(f"{where}: chumpy Select record without '{k}'")
        src = np.asarray(_resolve(st["a"], where), dtype=np.float64).ravel()
        idx = np.asarray(_resolve(st["idxs"], where)).ravel().astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= src.size):
            raise MANOLoadError(f"{where}: Select indices out of range")
        return src[idx].reshape(tuple(int(s) for s in st["preferred_shape"]))
    if isinstance(obj, _CscRecord):
        st = obj.state if isinstance(obj.state, dict) else {}
        shape = st.get("_shape", st.get("shape"))
        if shape is None or not all(k in st for k in ("data", "indices", "indptr")):
            raise MANOLoadError(f"{where}: csc_matrix record without _shape/data/indices/indptr")
        from scipy.sparse import csc_matrix
        m = csc_matrix((np.asarray(st["data"], dtype=np.float64), np.asarray(st["indices"]),
                        np.asarray(st["indptr"])), shape=tuple(int(s) for s in shape))
        return m.toarray()
    return obj


def _side_from_name(path, side):
    if side is not None:
        return side
    base = os.path.basename(str(path)).upper()
    if "LEFT" in base:
        return "left"
    if "RIGHT" in base:
        return "right"
    raise MANOLoadError(f"{path}: cannot infer the side from the file name; pass side='right' or 'left'")


def _from_dict(d, path, side):
    need = ["v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f",
            "hands_components", "hands_mean"]
    missing = [k for k in need if k not in d]
    if missing:
        raise MANOLoadError(f"{path}: missing keys {missing}")
    vals = {k: _resolve(d[k], f"{path}['{k}']") for k in need}
    kt = np.asarray(vals["kintree_table"])
    if kt.ndim != 2 or kt.shape[0] != 2:
        raise MANOLoadError(f"{path}: kintree_table: expected shape (2, 16), got {tuple(kt.shape)}")
    try:
        return MANOModel(v_template=vals["v_template"], shapedirs=vals["shapedirs"],
                         posedirs=vals["posedirs"], J_regressor=vals["J_regressor"],
                         weights=vals["weights"], parents=kt[0].astype(np.int64), faces=vals["f"],
                         hands_components=vals["hands_components"], hands_mean=vals["hands_mean"],
                         side=side)
    except (ValueError, TypeError) as exc:
        raise MANOLoadError(f"{path}: {exc}") from exc


def load(path, side=None) -> MANOModel:
    """MANO-2. Load a MANO model from the official .pkl (Python-2 pickle, chumpy objects) or a .npz.

    .pkl: a restricted unpickler (latin1) resolves only the globals of MANO-3; chumpy and scipy
    objects become inert records, converted afterwards; chumpy need not be installed, and any
    other global (e.g. os.system) is refused before anything runs. .npz: allow_pickle=False.
    side: inferred from the file name (LEFT/RIGHT) or from the npz when not given.
    """
    path = os.fspath(path)
    if path.endswith(".npz"):
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as exc:
            raise MANOLoadError(f"{path}: not a readable .npz ({exc})") from exc
        if side is None and "side" in d:
            side = str(d["side"])
        if "kintree_table" not in d and "parents" in d:
            d["kintree_table"] = np.stack([d["parents"], np.arange(len(d["parents"]))])
        if "f" not in d and "faces" in d:
            d["f"] = d["faces"]
        return _from_dict(d, path, _side_from_name(path, side))
    try:
        with open(path, "rb") as fh:
            d = _RestrictedUnpickler(fh, encoding="latin1").load()
    except MANOLoadError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError,
            KeyError) as exc:
        raise MANOLoadError(f"{path}: truncated or corrupt pickle ({type(exc).__name__}: {exc})") from exc
    if not isinstance(d, dict):
        raise MANOLoadError(f"{path}: expected a pickled dict, got {type(d).__name__}")
    return _from_dict(d, path, _side_from_name(path, side))


def save_npz(model: MANOModel, path) -> None:
    """MANO-2. Write `model` as an uncompressed .npz that `load` reads back bit-exact."""
    arrays = model.arrays()
    np.savez(path, side=np.array(model.side), **arrays)

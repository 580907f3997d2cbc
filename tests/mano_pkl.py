"""Write MANO models in the official pkl layout (Python-2 style, chumpy objects) for the loader tests.

The chumpy / scipy classes are stand-ins defined here; the pickler writes them under the official
global names (chumpy.ch Ch, chumpy.reordering Select, scipy.sparse.csc csc_matrix,
numpy.core.multiarray _reconstruct), and byte strings as Python-2 str opcodes, so the file has
the official structure without chumpy (or Python 2) being installed.
"""

import copyreg
import io
import pickle
import struct

import numpy as np


class Ch:
    def __init__(self, x):
        self.state = {"x": np.asarray(x), "_cache": {}, "_depends_on_deps": {}}

    def __reduce_ex__(self, proto):
        return copyreg.__newobj__, (type(self),), self.state


class Select(Ch):
    def __init__(self, a, idxs, shape):
        self.state = {"a": a, "idxs": np.asarray(idxs, dtype=np.int64), "preferred_shape": tuple(shape), "_cache": {}}


class CscMatrix(Ch):
    def __init__(self, dense):
        from scipy.sparse import csc_matrix

        m = csc_matrix(dense)
        self.state = {
            "_shape": m.shape,
            "data": m.data,
            "indices": m.indices.astype(np.int32),
            "indptr": m.indptr.astype(np.int32),
            "maxprint": 50,
        }


_RECON = np.zeros(0).__reduce__()[0]
NAMES = {
    id(_RECON): ("numpy.core.multiarray", "_reconstruct"),
    id(np.ndarray): ("numpy", "ndarray"),
    id(np.dtype): ("numpy", "dtype"),
    id(Ch): ("chumpy.ch", "Ch"),
    id(Select): ("chumpy.reordering", "Select"),
    id(CscMatrix): ("scipy.sparse.csc", "csc_matrix"),
    id(set): ("__builtin__", "set"),
}


class Py2Pickler(pickle._Pickler):
    def save_global(self, obj, name=None):
        if id(obj) in NAMES:
            module, name = NAMES[id(obj)]
            self.write(pickle.GLOBAL + f"{module}\n{name}\n".encode("ascii"))
            self.memoize(obj)
            return
        super().save_global(obj, name)

    def save_bytes(self, obj):  # Python-2 str: BINSTRING / SHORT_BINSTRING
        if len(obj) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(obj)]) + obj)
        else:
            self.write(pickle.BINSTRING + struct.pack("<i", len(obj)) + obj)
        self.memoize(obj)

    dispatch = dict(pickle._Pickler.dispatch)
    dispatch[bytes] = save_bytes
    dispatch[type] = save_global


def official_dict(model):
    """The model as the official MANO_*.pkl dict (chumpy shapedirs via Select, csc J_regressor)."""
    big = np.concatenate([model.shapedirs, np.random.default_rng(7).normal(size=model.shapedirs.shape)], axis=2)
    idx = np.arange(big.size).reshape(big.shape)[:, :, :10].ravel()
    parents = model.parents.astype(np.int64).copy()
    parents[0] = 4294967295
    return {
        "v_template": model.v_template.copy(),
        "shapedirs": Select(Ch(big), idx, (778, 3, 10)),
        "posedirs": model.posedirs.copy(),
        "J_regressor": CscMatrix(model.J_regressor),
        "weights": model.weights.copy(),
        "kintree_table": np.stack([parents, np.arange(16)]).astype(np.uint32),
        "f": model.faces.astype(np.uint32),
        "J": model.J_regressor @ model.v_template,
        "hands_components": model.hands_components.copy(),
        "hands_mean": model.hands_mean.copy(),
        "hands_coeffs": np.zeros((4, 45)),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


def dumps_official(model) -> bytes:
    buf = io.BytesIO()
    Py2Pickler(buf, protocol=2).dump(official_dict(model))
    return buf.getvalue()


def write_official(model, path):
    with open(path, "wb") as fh:
        fh.write(dumps_official(model))

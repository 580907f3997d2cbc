"""The golden store: golden/<component>.npz (uncompressed, byte-reproducible) + golden/manifest.json."""
from __future__ import annotations

import hashlib
import io
import json
import os
import pathlib
import platform
import zipfile

import numpy as np

SCHEMA_VERSION = 1
_EPOCH = (1980, 1, 1, 0, 0, 0)


def default_dir() -> pathlib.Path:
    """golden/ next to the package in a source checkout (editable install), else the packaged copy."""
    import deformer_ref
    src = pathlib.Path(deformer_ref.__file__).resolve().parent.parent
    if (src / "pyproject.toml").exists() and (src / "golden").is_dir():
        return src / "golden"
    return pathlib.Path(deformer_ref.__file__).resolve().parent / "_golden_store"  # inside an installed wheel


def resolve_dir(golden_dir=None) -> pathlib.Path:
    return pathlib.Path(golden_dir) if golden_dir is not None else default_dir()


def sha256(a: np.ndarray) -> str:
    a = np.asarray(a, order="C")
    h = hashlib.sha256()
    h.update(f"{a.dtype.str}|{a.shape}|".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def stats(a: np.ndarray) -> dict:
    if a.size == 0 or not np.issubdtype(a.dtype, np.number):
        return {"size": int(a.size)}
    f = a.astype(np.float64)
    fin = f[np.isfinite(f)]
    out = {"size": int(a.size), "nan": int(np.isnan(f).sum())}
    if fin.size:
        out.update(min=float(fin.min()), max=float(fin.max()), mean=float(fin.mean()), absmax=float(np.abs(fin).max()))
    return out


def write_npz(path, arrays: dict) -> None:
    """np.load-compatible .npz with fixed timestamps and sorted names: identical bytes every time."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            b = io.BytesIO()
            np.lib.format.write_array(b, np.asarray(arrays[name], order="C"), allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=_EPOCH)
            info.external_attr = 0o644 << 16
            zf.writestr(info, b.getvalue())
    data = buf.getvalue()
    old = pathlib.Path(path).read_bytes() if os.path.exists(path) else None
    if old != data:
        pathlib.Path(path).write_bytes(data)


def read_npz(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def provenance() -> dict:
    import scipy

    import deformer_ref
    return {"deformer_ref": deformer_ref.__version__, "numpy": np.__version__, "scipy": scipy.__version__,
            "python": platform.python_version(), "platform": f"{platform.system()}-{platform.machine()}"}


def write_manifest(path, manifest: dict) -> None:
    text = json.dumps(manifest, indent=1, sort_keys=True) + "\n"
    old = pathlib.Path(path).read_text() if os.path.exists(path) else None
    if old != text:
        pathlib.Path(path).write_text(text)


def read_manifest(path) -> dict:
    m = json.loads(pathlib.Path(path).read_text())
    if m.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version {m.get('schema_version')!r}, this deformer-ref reads {SCHEMA_VERSION}")
    return m

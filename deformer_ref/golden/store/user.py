"""A golden store of your own weights and inputs (spec/golden-format.md GOLD-20..GOLD-22).

`write_store(directory, cases)` runs the oracle on inputs you give (your checkpoint's params from
`params.from_state_dict`, one real clip, any scale) and writes a store of the same format and
rules as the shipped one, marked `"user": true`; `deformer-ref golden verify --golden-dir DIR`
and `deformer-ref check BACKEND --golden-dir DIR` read it exactly as they read the shipped store
(same report, same chart, tolerances from the package's table for the function's component).
"""

from __future__ import annotations

import os
import pathlib

from .. import store
from ..cases import registry
from . import StoreDamaged
from .regen import RefusedWrite, _built, _entry, write_files
from .view import Store, forget

__all__ = ["write_store"]


def _case(name, function):
    cid = name if isinstance(name, str) and "/" in name else f"{str(function).split('.', 1)[0]}/{name}"
    return registry.user_case(cid, function)


def write_store(directory, cases, *, progress=None) -> list:
    """GOLD-20: write a user store of `cases` into `directory`; returns the case ids written.

    cases: {name: (function, args, kwargs)}. `function` is one of the oracle's public functions
    that golden cases call (`registry.user_functions()`: "model.forward", "model.forward_images",
    "roi.roi_align", "backbone.fpn", "mano.forward", ...; never arbitrary code); `args` a list and
    `kwargs` a dict of the values the oracle takes (numpy arrays, params dicts, MANOModel,
    MANOConfig, DeformerConfig, plain numbers, strings, bools). `name` is "name" or
    "component/name" (component = the function's module; the case id is "model/name"); it may not
    be a registry case id. The oracle runs once per case on the inputs exactly as they are stored
    and read back (MANO models rounded to float32, as in the shipped store).

    The directory is created if missing; an existing user store there is replaced (its files
    that are no longer used are deleted); anything else is refused (RefusedWrite): the shipped
    store, a registry store, a directory with store-like files but no manifest. Every file is
    written atomically, the manifest last.

        from .. import write_store
        write_store("my_store", {"clip0": ("model.forward", [feats, params, cfg, mano],
                                           {"roots3d": roots, "return_intermediates": True})})
        # deformer-ref check mypkg.backend:BACKEND --golden-dir my_store --report out.html
    """
    d = pathlib.Path(directory)
    if not isinstance(cases, dict) or not cases:
        raise ValueError(f"cases: expected a non-empty dict {{name: (function, args, kwargs)}}, got {cases!r:.80}")
    if d.resolve() == store.default_dir().resolve() or d.resolve() == store.resolve_dir(None, True).resolve():
        raise RefusedWrite(f"refusing to write a user store into the shipped store {d}")
    built = []
    for name, value in cases.items():
        if not (isinstance(value, (tuple, list)) and len(value) == 3):
            raise ValueError(f"cases[{name!r}]: expected (function, args, kwargs), got {type(value).__name__}")
        function, args, kwargs = value
        if not isinstance(args, (list, tuple)) or not isinstance(kwargs, dict):
            raise TypeError(f"cases[{name!r}]: args must be a list and kwargs a dict")
        built.append((_case(name, function), list(args), dict(kwargs)))
    ids = [c.id for c, _, _ in built]
    if len(set(ids)) != len(ids):
        raise ValueError(f"cases: two names give the same case id ({sorted(ids)})")
    d.mkdir(parents=True, exist_ok=True)
    old_manifest = {"cases": {}, "models": {}}
    if os.path.lexists(d / store.MANIFEST):
        try:
            old = Store(d)
        except StoreDamaged as exc:
            raise RefusedWrite(f"refusing to write into {d}: {exc}") from None
        if old.manifest.get("user") is not True:
            raise RefusedWrite(f"refusing to write into {d}: it holds a registry store, not a user store")
        old_manifest = old.manifest
    entries, models, files = {}, {}, {}
    for i, (c, args, kwargs) in enumerate(built):
        if progress:
            progress(f"[{i + 1}/{len(built)}] {c.id}")
        spec, arrays, used, outs = _built(c, (args, kwargs))
        models.update(used)
        entries[c.id] = _entry(c, spec, arrays, outs)
        entries[c.id]["seed"] = None
        f = files.setdefault(store.file_of(c.component), {})
        f.update({f"{c.local}/{k}": v for k, v in arrays.items()})
        f.update({f"{c.local}/out/{n}": a for n, _, a in outs})
    write_files(d, entries, files, models, old_manifest, user=True)
    forget(d)
    return ids

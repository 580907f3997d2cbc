"""regenerate / verify / check / show over the one registry and the store (spec/golden-format.md).

The registry decides what runs: a case's function, component and file come from its declaration;
the manifest only describes the stored bytes, and an entry that disagrees with the registry is a
tamper error naming the case (GOLD-11). Every per-case problem becomes that case's result.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shlex

import numpy as np

from . import backends, codec, registry, store
from .errata import ERRATA, applies
from .report import NOT_PROVIDED, CaseResult, Report, compare, first_failure
from .store import StoreDamaged
from .tolerances import TOLERANCES, VERIFY, tolerance

_HEX = re.compile(r"^[0-9a-f]{32,64}$")
_MEMBER = re.compile(r"^(in|out)(/[A-Za-z0-9_.\-]+)+$")
_OUTPUT = re.compile(r"^out(\.[A-Za-z0-9_\-]+)*$")  # out, out.0, out.intermediates.spatial_encoder.0
OPTIONAL = {"mano.forward": {"transforms"}}  # outputs a backend may leave out (GOLD-12), besides intermediates


class RefusedWrite(Exception):
    """regenerate would write over a file the store does not own."""


class _Interrupted(Exception):
    pass


# ------------------------------------------------------------------------------------ store reader
def _meta(m, where):
    """Validated (shape, dtype) of a manifest array description."""
    if not isinstance(m, dict):
        raise StoreDamaged(store.MANIFEST, f"{where}: expected an object")
    shape, dtype, digest = m.get("shape"), m.get("dtype"), m.get("sha256")
    if (
        not isinstance(shape, list)
        or len(shape) > 8
        or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= 1 << 26 for s in shape)
    ):
        raise StoreDamaged(store.MANIFEST, f"{where}: bad shape {shape!r}")
    try:
        dt = np.dtype(dtype) if isinstance(dtype, str) and len(dtype) <= 8 else None
    except TypeError:
        dt = None
    if dt is None or dt.kind not in store.ARRAY_KINDS:
        raise StoreDamaged(store.MANIFEST, f"{where}: bad dtype {dtype!r}")
    if not isinstance(digest, str) or not _HEX.match(digest):
        raise StoreDamaged(store.MANIFEST, f"{where}: bad sha256")
    return tuple(shape), dt, digest


class Store:
    """One store directory opened for reading; arrays are read lazily and checked once."""

    def __init__(self, directory):
        self.dir = directory
        self.manifest = store.read_manifest(directory)
        self._archives, self._arrays, self._models = {}, {}, {}

    @property
    def exists(self):
        return self.manifest is not None

    def ids(self):
        return set(self.manifest["cases"]) if self.manifest else set()

    def _archive(self, name):
        path = self.dir / name
        st = os.stat(path) if os.path.lexists(path) else None
        key = (st.st_mtime_ns, st.st_size, st.st_ino) if st else None
        hit = self._archives.get(name)
        if hit is None or hit[0] != key:
            if st is None:
                raise StoreDamaged(name, "missing file")
            hit = self._archives[name] = (key, store.Archive(path))
        return hit[1]

    def _array(self, fname, member, meta, where):
        shape, dt, digest = _meta(meta, where)
        key = (fname, member)
        if key not in self._arrays:
            a = self._archive(fname).read(member, shape, dt)
            if store.sha256(a) != digest:
                raise StoreDamaged(fname, f"array {member!r}: sha256 mismatch (the bytes changed)")
            self._arrays[key] = a
        return self._arrays[key]

    def entry(self, case):
        e = self.manifest["cases"].get(case.id)
        if not isinstance(e, dict):
            raise StoreDamaged(store.MANIFEST, f"case {case.id}: missing or not an object")
        if e.get("function") != case.function:
            raise StoreDamaged(
                store.MANIFEST,
                f"case {case.id}: function {e.get('function')!r} is not the "
                f"registry's {case.function!r} (tampered manifest)",
            )
        for key, kind in (("arrays", dict), ("outputs", list), ("inputs", dict)):
            if not isinstance(e.get(key), kind):
                raise StoreDamaged(store.MANIFEST, f"case {case.id}: '{key}' must be a {kind.__name__}")
        return e

    def model(self, digest):
        if digest not in self._models:
            spec = self.manifest["models"].get(digest) if _HEX.match(digest) else None
            if not isinstance(spec, dict) or not isinstance(spec.get("arrays"), dict):
                raise codec.CaseDamaged(f"MANO model {digest[:16]!r} is not in the store")
            fname = store.file_of(store.MODELS)
            arrays = {
                k: self._array(fname, f"{digest}/{k}", spec["arrays"].get(k), f"model {digest[:16]}: {k}")
                for k in codec.MODEL_FLOATS + codec.MODEL_INTS
            }
            if codec.model_digest(arrays, str(spec.get("side"))) != digest:
                raise StoreDamaged(
                    store.MANIFEST, f"MANO model {digest[:16]}: its side or arrays do not match its digest"
                )
            self._models[digest] = codec.model_from_arrays(arrays, spec.get("side"))
        return self._models[digest]

    def inputs(self, case, e):
        fname = store.file_of(case.component)

        def get_array(name):
            if name not in e["arrays"] or not _MEMBER.match(name):
                raise codec.CaseDamaged(f"{name}: no such stored array")
            return self._array(fname, f"{case.local}/{name}", e["arrays"][name], f"case {case.id}: {name}")

        return codec.decode_inputs(e["inputs"], get_array, self.model)

    def input_arrays(self, case, e):
        """{name: array} of every stored input array of the case."""
        fname = store.file_of(case.component)
        return {
            k: self._array(fname, f"{case.local}/{k}", m, f"case {case.id}: {k}")
            for k, m in e["arrays"].items()
            if _MEMBER.match(k)
        }

    def outputs(self, case, e):
        """[(name, path, expected array)] in stored (pipeline) order."""
        fname, out = store.file_of(case.component), []
        for i, o in enumerate(e["outputs"]):
            name, path = (o.get("name"), o.get("path")) if isinstance(o, dict) else (None, None)
            if (
                not isinstance(name, str)
                or not _OUTPUT.match(name)
                or not isinstance(path, list)
                or not all(isinstance(s, int) or (isinstance(s, str) and not s.startswith("_")) for s in path)
            ):
                raise StoreDamaged(store.MANIFEST, f"case {case.id}: output {i} is malformed")
            out.append((name, path, self._array(fname, f"{case.local}/out/{name}", o, f"case {case.id}: {name}")))
        return out


_OPEN: dict = {}


def open_store(directory):
    """A Store for `directory`, reused while its manifest file is unchanged (the plugin checks per case)."""
    path = directory / store.MANIFEST
    st = os.stat(path) if os.path.lexists(path) else None
    key = (st.st_mtime_ns, st.st_size, st.st_ino) if st else None
    hit = _OPEN.get(str(directory))
    if hit is None or hit[0] != key:
        hit = _OPEN[str(directory)] = (key, Store(directory))
    return hit[1]


# -------------------------------------------------------------------------------------- one case
def _optional(case, path):
    return path[:1] == ["intermediates"] or (bool(path) and path[-1] in OPTIONAL.get(case.function, ()))


def run_case(fn, st, case, atol, rtol, repro, timeout=None, profile=None) -> CaseResult:
    """Run `fn` on the stored inputs of `case` and compare every stored output.

    A failure is "known" when the case pins an erratum that can explain a failure under `profile`.
    """
    res = CaseResult(case.id, case.function, "pass", repro=repro, atol=atol, rtol=rtol, erratum=case.erratum)
    try:
        e = st.entry(case)
        args, kwargs = st.inputs(case, e)
        expected = st.outputs(case, e)
    except (StoreDamaged, codec.CaseDamaged) as exc:
        res.status, res.message = "error", str(exc) if isinstance(exc, StoreDamaged) else f"store damaged: {exc}"
        return res
    args, kwargs = backends.fresh_copies(args), backends.fresh_copies(kwargs)
    named = dict({f"in/args/{i}": a for i, a in enumerate(args)}, **{f"in/kwargs/{k}": v for k, v in kwargs.items()})
    before = {k: backends.fingerprint(v) for k, v in named.items()}
    outcome = backends.call(fn, args, kwargs, timeout)
    if "timeout" in outcome:
        res.status, res.message = "error", f"timeout: no result after {timeout:g} s (the call was abandoned)"
        return res
    if "error" in outcome:
        if outcome["kind"] == "NotImplementedError":
            res.status, res.message = "skip", outcome["error"]
            return res
        res.status, res.message = "error", f"the backend raised {outcome['error']}"
        if outcome["kind"] == "KeyboardInterrupt":
            raise _Interrupted(res)
        return res
    changed = [k for k, v in named.items() if backends.fingerprint(v) != before[k]]
    if changed:
        res.status, res.message = "error", f"the backend modified its input {changed[0]} in place"
        return res
    result = outcome["value"]
    for name, path, exp in expected:
        try:
            got = codec.resolve(result, path)
        except KeyboardInterrupt:
            raise _Interrupted(res) from None
        except BaseException as exc:  # KeyError, IndexError, AttributeError, a hostile __getitem__, SystemExit
            if _optional(case, path) and isinstance(exc, Exception):
                res.not_provided.append(name)
                continue
            got, missing = None, f"{name}: missing in the result ({backends.describe(exc)})"
        else:
            missing = ""
        if got is NOT_PROVIDED:
            res.not_provided.append(name)
            continue
        o = compare(name, got, exp, atol, rtol)
        if missing:
            o.passed, o.message, o.headroom = False, missing, float("inf")
        res.outputs.append(o)
    if not res.outputs:
        res.status, res.message = "fail", "the backend provided none of the outputs"
        return res
    bad = [o for o in res.outputs if not o.passed]
    if bad:
        known = profile is not None and applies(case.erratum, profile)
        res.status = "known" if known else "fail"
        res.first_failure = first_failure(res.outputs)
        res.message = bad[0].message
        if known:
            res.message = f"known difference {case.erratum}: {ERRATA.get(case.erratum, '')} -- {res.message}"
    elif res.not_provided:
        res.status = "partial"
    return res


def _checked_case(be, st, c, profile, repro, timeout) -> CaseResult:
    """One case of check(): the backend's function looked up and run; nothing the backend does
    escapes as an exception (a KeyboardInterrupt stops the run with the report so far)."""
    try:
        fn = backends.lookup(be, c.function)
        if fn is None:
            return CaseResult(c.id, c.function, "skip", repro=repro, message=f"the backend has no {c.function}")
        atol, rtol, _ = tolerance(c.id, c.component, profile)
        return run_case(fn, st, c, atol, rtol, repro, timeout, profile)
    except _Interrupted:
        raise
    except KeyboardInterrupt:
        raise _Interrupted(CaseResult(c.id, c.function, "error", repro=repro, message="interrupted")) from None
    except backends.BackendError as exc:
        return CaseResult(c.id, c.function, "error", repro=repro, message=f"the backend failed: {exc}")
    except BaseException as exc:  # e.g. SystemExit from a hostile __array__ while comparing
        return CaseResult(
            c.id, c.function, "error", repro=repro, message=f"the backend's result raised {backends.describe(exc)}"
        )


def _store_dirs(golden_dir, include_large):
    base = store.resolve_dir(golden_dir)
    large = store.resolve_dir(golden_dir, large=True)
    if include_large is None:
        include_large = os.path.lexists(large / store.MANIFEST)
    return [(base, False)] + ([(large, True)] if include_large else [])


def _open_stores(golden_dir, include_large, rep, opener):
    """(store, large) per store directory; one that cannot be opened is a single "(store)" error of rep."""
    for d, large in _store_dirs(golden_dir, include_large):
        try:
            st = opener(d)
        except StoreDamaged as exc:
            rep.results.append(CaseResult("(store)", "", "error", message=str(exc)))
            continue
        if not st.exists:
            rep.results.append(CaseResult("(store)", "", "error", message=f"store damaged: {d}: no {store.MANIFEST}"))
            continue
        yield st, large


def _cases_in(large, only):
    """The registry's cases of the normal (large=False) or the large store that match `only`."""
    return [c for c in registry.select(only, include_large=True) if c.large == large]


# ------------------------------------------------------------------------------------------ verify
def verify(golden_dir=None, include_large=None, progress=None) -> Report:
    """Recompute every stored case with the oracle from its stored inputs (tolerance VERIFY); fail on
    a damaged store, a registry case missing from the store, or a stored case the registry lacks."""
    rep = Report("deformer_ref (verify)", "verify")
    atol, rtol = VERIFY
    for st, large in _open_stores(golden_dir, include_large, rep, Store):
        cases = _cases_in(large, None)
        known = {c.id for c in registry.CASES}
        for cid in sorted(st.ids() - known):
            rep.results.append(CaseResult(cid, "", "error", message="orphan: in the store but not in the registry"))
        for i, c in enumerate(cases):
            if progress:
                progress(f"[{i + 1}/{len(cases)}] {c.id}")
            if c.id not in st.ids():
                rep.results.append(
                    CaseResult(
                        c.id, c.function, "error", message="missing from the store (run deformer-ref golden regenerate)"
                    )
                )
                continue
            rep.results.append(
                run_case(registry.oracle_function(c), st, c, atol, rtol, f"deformer-ref golden show {c.id}")
            )
    return rep


# ------------------------------------------------------------------------------------------- check
def check(
    backend,
    *,
    profile="float32",
    only=None,
    golden_dir=None,
    include_large=None,
    progress=None,
    timeout=None,
    allow_errata=False,
    name=None,
) -> Report:
    """Run `backend` on every stored case (or those matching `only`) and compare under `profile`.

    Never raises for a per-case problem; `timeout` (seconds) bounds each call.
    """
    if profile not in TOLERANCES:
        raise ValueError(f"profile: expected one of {sorted(TOLERANCES)}, got {profile!r}")
    if timeout is not None and not (isinstance(timeout, (int, float)) and timeout > 0):
        raise ValueError(f"timeout: expected a positive number of seconds, got {timeout!r}")
    if name is None:
        name = backend if isinstance(backend, str) else backends.name_of(backend)
    be = backends.load_backend(backend)
    rep = Report(name, profile, allow_errata=allow_errata)
    note = backends.set_profile(be, profile)
    if note:
        rep.notes.append(note)
    extra = f" --golden-dir {shlex.quote(str(golden_dir))}" if golden_dir is not None else ""
    try:
        for st, large in _open_stores(golden_dir, include_large, rep, open_store):
            cases = _cases_in(large, only)
            for i, c in enumerate(cases):
                if progress:
                    progress(f"[{i + 1}/{len(cases)}] {c.id}")
                repro = f"deformer-ref check {shlex.quote(name)} --profile {profile} --only {c.id}{extra}"
                if c.id not in st.ids():
                    rep.results.append(
                        CaseResult(
                            c.id,
                            c.function,
                            "error",
                            repro=repro,
                            message=f"store damaged: {store.MANIFEST}: case missing",
                        )
                    )
                    continue
                rep.results.append(_checked_case(be, st, c, profile, repro, timeout))
    except _Interrupted as stop:
        rep.results.append(stop.args[0])
        rep.notes.append("interrupted (KeyboardInterrupt): the remaining cases were not run")
    return rep


# -------------------------------------------------------------------------------------- regenerate
def _built(c):
    """(input spec, input arrays, models, outputs) of case c, computed by the oracle."""
    args, kwargs = c.build(np.random.default_rng(c.seed))
    arrays, models = {}, {}
    spec = {
        "args": [codec.encode(a, f"in/args/{i}", arrays, models) for i, a in enumerate(args)],
        "kwargs": {k: codec.encode(v, f"in/kwargs/{k}", arrays, models) for k, v in kwargs.items()},
    }
    built = {d: codec.model_from_arrays(a, side) for d, (side, a) in models.items()}
    args, kwargs = codec.decode_inputs(spec, arrays.__getitem__, built.__getitem__)  # the stored form is what runs
    outs = codec.flatten(registry.oracle_function(c)(*args, **kwargs))
    for n, _, a in outs:
        if a.dtype.kind not in store.ARRAY_KINDS:
            raise TypeError(f"{c.id}: output {n} has dtype {a.dtype}; the store holds bool/int/float only")
    return spec, arrays, models, outs


def _entry(c, spec, arrays, outs):
    return {
        "function": c.function,
        "component": c.component,
        "local": c.local,
        "seed": c.seed,
        "note": c.note,
        "erratum": c.erratum,
        "inputs": spec,
        "arrays": {
            k: {"shape": list(v.shape), "dtype": v.dtype.str, "sha256": store.sha256(v)}
            for k, v in sorted(arrays.items())
        },
        "outputs": [
            {
                "name": n,
                "path": p,
                "shape": list(a.shape),
                "dtype": a.dtype.str,
                "sha256": store.sha256(a),
                "stats": store.stats(a),
            }
            for n, p, a in outs
        ],
        "tolerance": {
            prof: dict(zip(("atol", "rtol", "reason"), tolerance(c.id, c.component, prof))) for prof in TOLERANCES
        },
    }


def _owned_files(manifest):
    if not manifest:
        return set()
    files, components = set(), {c.component for c in registry.CASES}
    for cid in manifest.get("cases", {}):
        comp = cid.split("/", 1)[0] if isinstance(cid, str) else ""
        if comp in components:  # a name from the registry, never one made up by the manifest
            files.add(store.file_of(comp))
    if manifest.get("models"):
        files.add(store.file_of(store.MODELS))
    return files


def regenerate(only=None, include_large=False, golden_dir=None, progress=None):
    """Rebuild the selected cases with the oracle and write the store (atomically, manifest last).

    Unselected cases already in the store are kept (rebuilt too if their stored form is
    unreadable). Deletes only files that the old manifest owned and that are no longer used;
    refuses to overwrite a file in a directory that is not a store. Returns the ids written.
    """
    selected = registry.select(only, include_large)
    written = []
    for large in (False, True):
        group = [c for c in selected if c.large == large]
        if not group:
            continue
        d = store.resolve_dir(golden_dir, large)
        d.mkdir(parents=True, exist_ok=True)
        try:
            old = Store(d)
            old_manifest = old.manifest
        except StoreDamaged as exc:
            if any(os.path.lexists(d / store.file_of(c.component)) for c in registry.CASES if c.large == large):
                raise RefusedWrite(
                    f"refusing to write into {d}: {exc} (not a readable store; remove its files or regenerate "
                    "into an empty directory)"
                ) from None
            old, old_manifest = None, {"cases": {}, "models": {}}
        entries, models, files = {}, {}, {}
        rebuild = list(group)
        for c in registry.CASES:
            if c.large != large or c in group or old is None or c.id not in old.ids():
                continue
            try:
                e = old.entry(c)
                args_kw = old.inputs(c, e)
                arrays = old.input_arrays(c, e)
                outs = old.outputs(c, e)
            except (StoreDamaged, codec.CaseDamaged):
                rebuild.append(c)
                continue
            entries[c.id] = {k: v for k, v in e.items() if k != "file"}
            entries[c.id].update(erratum=c.erratum, note=c.note, component=c.component, local=c.local)
            f = files.setdefault(store.file_of(c.component), {})
            f.update({f"{c.local}/{k}": v for k, v in arrays.items()})
            f.update({f"{c.local}/out/{n}": a for n, _, a in outs})
            for v in _walk_models(args_kw):
                a = codec.model_arrays(v)
                models[codec.model_digest(a, v.side)] = (v.side, a)
        for i, c in enumerate(rebuild):
            if progress:
                progress(f"[{i + 1}/{len(rebuild)}] {c.id}")
            spec, arrays, used, outs = _built(c)
            models.update(used)
            entries[c.id] = _entry(c, spec, arrays, outs)
            f = files.setdefault(store.file_of(c.component), {})
            f.update({f"{c.local}/{k}": v for k, v in arrays.items()})
            f.update({f"{c.local}/out/{n}": a for n, _, a in outs})
            if c in group:
                written.append(c.id)
        if models:
            files[store.file_of(store.MODELS)] = {f"{dg}/{k}": v for dg, (_, a) in models.items() for k, v in a.items()}
        is_store = os.path.lexists(d / store.MANIFEST)
        owned = _owned_files(old_manifest) if is_store else set()
        clash = [f for f in sorted(files) if not is_store and os.path.lexists(d / f)]
        if clash:
            raise RefusedWrite(
                f"refusing to overwrite {d / clash[0]}: {d} has no {store.MANIFEST}, so it is not a store"
            )
        manifest = {
            "schema_version": store.SCHEMA_VERSION,
            "provenance": store.provenance(),
            "cases": entries,
            "models": {
                dg: {
                    "side": side,
                    "arrays": {
                        k: {"shape": list(v.shape), "dtype": v.dtype.str, "sha256": store.sha256(v)}
                        for k, v in a.items()
                    },
                }
                for dg, (side, a) in models.items()
            },
        }
        for fname, arrs in sorted(files.items()):
            store.write_atomic(d / fname, store.npz_bytes(arrs))
        store.write_atomic(d / store.MANIFEST, store.manifest_bytes(manifest))
        for stale in sorted(owned - set(files)):
            p = d / stale
            if p.is_file() and not p.is_symlink():
                p.unlink()
        _OPEN.pop(str(d), None)
    return written


def _walk_models(value):
    if isinstance(value, codec.MANOModel):
        yield value
    elif isinstance(value, dict):
        for v in value.values():
            yield from _walk_models(v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            yield from _walk_models(v)


# -------------------------------------------------------------------------------------------- show
def show(case_id, golden_dir=None) -> str:
    """Everything about one stored case: function, every input (arrays, configs, values), outputs, tolerances."""
    try:
        c = registry.get(case_id)
    except KeyError:
        raise KeyError(f"no golden case {case_id!r} (deformer-ref golden cases lists them)") from None
    st = open_store(store.resolve_dir(golden_dir, c.large))
    if c.id not in st.ids():
        raise KeyError(f"golden case {case_id!r} is not in the store at {st.dir} (deformer-ref golden regenerate)")
    e = st.entry(c)
    args, kwargs = st.inputs(c, e)
    lines = [f"{c.id}: {c.function}  ({st.dir / store.file_of(c.component)})"]
    if c.note:
        lines.append(f"  note: {c.note}")
    if c.erratum:
        lines.append(f"  erratum: {c.erratum}: {ERRATA.get(c.erratum, '')}")
    lines.append("  inputs:")
    for label, v in [(f"args[{i}]", a) for i, a in enumerate(args)] + [(k, v) for k, v in kwargs.items()]:
        lines += [f"    {label}: {t}" if j == 0 else f"      {t}" for j, t in enumerate(_describe(v))]
    lines.append("  outputs:")
    for o in e["outputs"]:
        sts = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in o.get("stats", {}).items())
        lines.append(f"    {o['name']}: shape {tuple(o['shape'])} {o['dtype']}  [{sts}]")
    lines.append("  tolerance (atol, rtol):")
    for prof in TOLERANCES:
        a, r, why = tolerance(c.id, c.component, prof)
        lines.append(f"    {prof}: {a:.3g}, {r:.3g}  ({why})")
    lines.append(f"  repro: deformer-ref check BACKEND --profile float32 --only {c.id}")
    return "\n".join(lines)


def _describe(v, depth=0):
    if isinstance(v, np.ndarray):
        return [
            f"array {v.shape} {v.dtype}" + (f" = {np.array2string(v, threshold=8, precision=4)}" if v.size <= 8 else "")
        ]
    if isinstance(v, codec.MANOModel):
        return [f"MANOModel(side={v.side!r}, stored in {store.file_of(store.MODELS)})"]
    if dataclasses.is_dataclass(v):
        return [
            f"{type(v).__name__}(" + ", ".join(f"{f.name}={getattr(v, f.name)!r}" for f in dataclasses.fields(v)) + ")"
        ]
    if isinstance(v, dict):
        if len(v) > 12 and all(isinstance(x, np.ndarray) for x in v.values()):
            return [
                f"dict of {len(v)} arrays ({sum(x.size for x in v.values())} values): "
                + ", ".join(list(v)[:4])
                + ", ..."
            ]
        out = ["{"]
        for k, x in v.items():
            sub = _describe(x, depth + 1)
            out += [f"  {k}: {sub[0]}"] + [f"  {s}" for s in sub[1:]]
        return out + ["}"]
    if isinstance(v, list) and any(isinstance(x, (np.ndarray, dict)) for x in v):
        return [f"[{', '.join(_describe(x, depth + 1)[0] for x in v)}]"]
    return [repr(v)]


def stored_inputs(case_id, golden_dir=None):
    """(args, kwargs) of a stored case exactly as check() passes them to a backend (read-only arrays)."""
    c = registry.get(case_id)
    st = open_store(store.resolve_dir(golden_dir, c.large))
    e = st.entry(c)
    return st.inputs(c, e)

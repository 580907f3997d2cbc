"""regenerate / verify / check / show / calibrate / mutants over the one registry of cases."""
from __future__ import annotations

import importlib
import importlib.util
import json
import pathlib
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from . import codec, registry, store
from .tolerances import TOLERANCES, VERIFY, tolerance


# ------------------------------------------------------------------------------------- internals
def _oracle_fn(path):
    obj = importlib.import_module("deformer_ref")
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _build(case):
    rng = np.random.default_rng(case.seed)
    args, kwargs = case.build(rng)
    arrays = {}
    spec = {"args": [codec.encode(a, f"in/args/{i}", arrays) for i, a in enumerate(args)],
            "kwargs": {k: codec.encode(v, f"in/kwargs/{k}", arrays) for k, v in kwargs.items()}}
    return spec, arrays


def _decode_inputs(spec, arrays):
    args = [codec.decode(s, f"in/args/{i}", arrays) for i, s in enumerate(spec["args"])]
    kwargs = {k: codec.decode(s, f"in/kwargs/{k}", arrays) for k, s in spec["kwargs"].items()}
    return args, kwargs


def _local(case_id):
    return case_id.split("/", 1)[1]


def _dirs(golden_dir):
    base = store.resolve_dir(golden_dir)
    return base, base / "large"


_MANIFESTS: dict = {}  # path -> ((mtime_ns, size), manifest): one parse per file version


def _load_store(d):
    mpath = d / "manifest.json"
    if not mpath.exists():
        return None
    st = mpath.stat()
    key = (st.st_mtime_ns, st.st_size)
    hit = _MANIFESTS.get(mpath)
    if hit is None or hit[0] != key:  # the pytest plugin calls check() once per case
        hit = _MANIFESTS[mpath] = (key, store.read_manifest(mpath))
    return hit[1]


def _case_arrays(d, entry, cache):
    """The stored arrays of one case (names relative to the case). A corrupt member raises
    ValueError naming it, so only that case fails."""
    f = d / entry["file"]
    if f not in cache:
        cache[f] = np.load(f, allow_pickle=False) if f.exists() else {}
    z = cache[f]
    prefix = entry["local"] + "/"
    out = {}
    for k in (z.files if hasattr(z, "files") else []):
        if k.startswith(prefix):
            try:
                out[k[len(prefix):]] = z[k]
            except Exception as exc:  # zip CRC errors, truncated members, bad headers
                raise ValueError(f"corrupt array {k!r} in {f.name}: {type(exc).__name__}: {exc}") from None
    return out


# ----------------------------------------------------------------------------------- regenerate
def regenerate(only=None, include_large=False, golden_dir=None, progress=None):
    """Rebuild the selected cases from the registry with the oracle and write the store.

    Returns the list of case ids written. Unselected cases already in the store are kept.
    """
    base, large = _dirs(golden_dir)
    cases = registry.select(only, include_large)
    written = []
    for d, group in ((base, [c for c in cases if not c.large]), (large, [c for c in cases if c.large])):
        if not group:
            continue
        d.mkdir(parents=True, exist_ok=True)
        old = _load_store(d) or {"cases": {}}
        known = {c.id for c in registry.CASES}
        entries = {k: v for k, v in old["cases"].items() if k in known}
        cache, files = {}, {}
        for cid, e in entries.items():  # keep arrays of the cases not regenerated
            if cid not in {c.id for c in group}:
                files.setdefault(e["file"], {}).update(
                    {f"{e['local']}/{k}": v for k, v in _case_arrays(d, e, cache).items()})
        for i, c in enumerate(group):
            if progress:
                progress(f"[{i + 1}/{len(group)}] {c.id}")
            spec, arrays = _build(c)
            args, kwargs = _decode_inputs(spec, arrays)
            result = _oracle_fn(c.function)(*args, **kwargs)
            outs = codec.flatten(result)
            entry = {"function": c.function, "component": c.component, "file": f"{c.component}.npz",
                     "local": _local(c.id), "seed": c.seed, "note": c.note, "inputs": spec,
                     "arrays": {k: {"shape": list(v.shape), "dtype": v.dtype.str, "sha256": store.sha256(v)}
                                for k, v in sorted(arrays.items())},
                     "outputs": [{"name": n, "path": p, "shape": list(a.shape), "dtype": a.dtype.str,
                                  "sha256": store.sha256(a), "stats": store.stats(a)} for n, p, a in outs],
                     "tolerance": {prof: dict(zip(("atol", "rtol", "reason"), tolerance(c.id, c.component, prof)))
                                   for prof in TOLERANCES}}
            entries[c.id] = entry
            arrays.update({f"out/{n}": a for n, _, a in outs})
            files.setdefault(entry["file"], {}).update({f"{entry['local']}/{k}": v for k, v in arrays.items()})
            written.append(c.id)
        for fname, arrs in files.items():
            store.write_npz(d / fname, arrs)
        for stale in {p.name for p in d.glob("*.npz")} - set(files):
            (d / stale).unlink()
        store.write_manifest(d / "manifest.json", {"schema_version": store.SCHEMA_VERSION,
                                                   "provenance": store.provenance(), "cases": entries})
    return written


# --------------------------------------------------------------------------------------- reports
@dataclass
class OutputResult:
    name: str
    passed: bool
    max_abs: float = 0.0
    max_rel: float = 0.0
    headroom: float = 0.0
    worst_index: tuple = ()
    got: float = float("nan")
    expected: float = float("nan")
    message: str = ""


@dataclass
class CaseResult:
    id: str
    function: str
    status: str                      # pass | fail | skip | error
    outputs: list = field(default_factory=list)
    message: str = ""
    first_failure: str = ""
    repro: str = ""
    atol: float = 0.0
    rtol: float = 0.0


@dataclass
class Report:
    backend: str
    profile: str
    results: list = field(default_factory=list)

    @property
    def passed(self):
        return [r.id for r in self.results if r.status == "pass"]

    @property
    def failed(self):
        return [r.id for r in self.results if r.status in ("fail", "error")]

    @property
    def skipped(self):
        return [r.id for r in self.results if r.status == "skip"]

    @property
    def ok(self):
        return not self.failed

    def summary(self):
        return f"{len(self.passed)} passed, {len(self.failed)} failed, {len(self.skipped)} skipped"

    def to_json(self):
        def conv(o):
            if isinstance(o, (np.integer,)):
                return int(o)
            if isinstance(o, (np.floating,)):
                return float(o)
            return str(o)
        data = {"backend": self.backend, "profile": self.profile, "summary": self.summary(),
                "passed": self.passed, "failed": self.failed, "skipped": self.skipped,
                "results": [r.__dict__ | {"outputs": [o.__dict__ for o in r.outputs]} for r in self.results]}
        return json.dumps(data, indent=1, default=conv)

    def to_markdown(self):
        lines = [f"# deformer-ref check: `{self.backend}` (profile {self.profile})", "", f"**{self.summary()}**", "",
                 "| case | status | max abs | max rel | headroom | worst index (got / expected) | first failure |",
                 "|---|---|---|---|---|---|---|"]
        for r in self.results:
            if r.status == "skip":
                continue
            worst = max(r.outputs, key=lambda o: o.headroom, default=None)
            if worst is None:
                lines.append(f"| {r.id} | {r.status} | | | | | {r.message} |")
                continue
            lines.append(f"| {r.id} | {r.status} | {worst.max_abs:.3g} | {worst.max_rel:.3g} | {worst.headroom:.3g} | "
                         f"{worst.name}{list(worst.worst_index)} ({worst.got:.6g} / {worst.expected:.6g}) | "
                         f"{r.first_failure or r.message} |")
        fails = [r for r in self.results if r.status in ("fail", "error")]
        if fails:
            lines += ["", "## Reproduce", ""] + [f"- `{r.repro}`" for r in fails]
        if self.skipped:
            lines += ["", f"## Skipped ({len(self.skipped)}: the backend lacks the function)", "",
                      ", ".join(self.skipped)]
        return "\n".join(lines) + "\n"


def compare(name, got, expected, atol, rtol):
    """OutputResult for one array under |got - exp| <= atol + rtol |exp| (NaN must meet NaN)."""
    try:
        got = np.asarray(got)
        if got.dtype == object:
            got = got.astype(np.float64)
    except (TypeError, ValueError) as exc:
        return OutputResult(name, False, message=f"not numeric: {exc}")
    if got.shape != expected.shape:
        return OutputResult(name, False, message=f"shape {tuple(got.shape)}, expected {tuple(expected.shape)}")
    if expected.size == 0:
        return OutputResult(name, True)
    if expected.dtype.kind in "biu":
        bad = got != expected
        ok = not bad.any()
        idx = tuple(int(i) for i in np.unravel_index(np.argmax(bad), bad.shape)) if bad.any() else ()
        return OutputResult(name, ok, float(bad.sum()), 0.0, float(bad.any()), idx,
                            float(got[idx]) if idx else 0.0, float(expected[idx]) if idx else 0.0,
                            "" if ok else "integer/bool outputs must match exactly")
    g, e = got.astype(np.float64), expected.astype(np.float64)
    nan_e, nan_g = np.isnan(e), np.isnan(g)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        err = np.where(nan_e & nan_g, 0.0, np.abs(g - e))
        err = np.where(nan_e ^ nan_g, np.inf, err)
        err = np.where(np.isinf(e) & (g == e), 0.0, err)
        allowed = atol + rtol * np.abs(np.where(np.isfinite(e), e, 0.0))
        ratio = np.where(err == 0, 0.0, err / allowed)
        rel = np.where((e != 0) & np.isfinite(e), err / np.abs(e), np.where(err == 0, 0.0, np.inf))
    ratio = np.where(np.isnan(ratio), np.inf, ratio)
    k = int(np.argmax(ratio))
    idx = tuple(int(i) for i in np.unravel_index(k, e.shape))
    head = float(ratio.flat[k])
    return OutputResult(name, head <= 1.0, float(np.max(err)), float(np.max(rel)), head, idx,
                        float(g.flat[k]), float(e.flat[k]))


def _first_failure(outputs):
    bad = [o.name for o in outputs if not o.passed]
    inter = [n for n in bad if ".intermediates." in n]
    if inter:
        return f"first failing intermediate: {inter[0].split('.intermediates.', 1)[1]}"
    return bad[0] if bad else ""


def _iter_entries(golden_dir, include_large, only):
    base, large = _dirs(golden_dir)
    for d in (base,) + ((large,) if include_large else ()):
        m = _load_store(d)
        if m is None:
            continue
        sel = {c.id for c in registry.select(only, include_large=True)}
        for cid, e in m["cases"].items():
            if cid in sel:
                yield d, cid, e


def _run_case(fn, d, cid, e, cache, atol, rtol, repro):
    try:
        arrays = _case_arrays(d, e, cache)
    except ValueError as exc:
        return CaseResult(cid, e["function"], "error", message=str(exc), repro=repro)
    args, kwargs = _decode_inputs(e["inputs"], arrays)
    res = CaseResult(cid, e["function"], "pass", repro=repro, atol=atol, rtol=rtol)
    try:
        result = fn(*args, **kwargs)
    except NotImplementedError as exc:  # the backend's way to say "not this variant"
        res.status, res.message = "skip", f"NotImplementedError: {exc}"
        return res
    except Exception as exc:  # a backend may fail in any way: report it, keep going
        res.status, res.message = "error", f"{type(exc).__name__}: {exc}"
        return res
    no_inter = hasattr(result, "keys") and "intermediates" not in result
    for o in e["outputs"]:
        exp = arrays[f"out/{o['name']}"]
        if no_inter and o["path"][:1] == ["intermediates"]:
            continue  # a backend need not expose intermediates; if it does, they are compared
        try:
            got = codec.resolve(result, o["path"])
        except (KeyError, IndexError, AttributeError, TypeError) as exc:
            res.outputs.append(OutputResult(o["name"], False, message=f"missing in the result: {exc!r}"))
            continue
        res.outputs.append(compare(o["name"], got, exp, atol, rtol))
    if not all(o.passed for o in res.outputs):
        res.status = "fail"
        res.first_failure = _first_failure(res.outputs)
        bad = next(o for o in res.outputs if not o.passed)
        res.message = bad.message or f"{bad.name}: max abs {bad.max_abs:.3g}, headroom {bad.headroom:.3g}"
    return res


# ------------------------------------------------------------------------------------------ verify
def verify(golden_dir=None, include_large=None, progress=None) -> Report:
    """Recompute every stored case with the oracle from its stored inputs (tolerance VERIFY);
    fail on a sha256 mismatch, a registry case missing from the store, or a stored case the
    registry does not know."""
    base, large = _dirs(golden_dir)
    if include_large is None:
        include_large = (large / "manifest.json").exists()
    rep = Report("deformer_ref (verify)", "verify")
    m = _load_store(base)
    if m is None:
        rep.results.append(CaseResult("(store)", "", "error", message=f"no manifest.json in {base}"))
        return rep
    stored = set(m["cases"])
    if include_large:
        stored |= set((_load_store(large) or {"cases": {}})["cases"])
    known = {c.id for c in registry.CASES if include_large or not c.large}
    for cid in sorted(known - stored):
        rep.results.append(CaseResult(cid, registry.get(cid).function, "error",
                                      message="missing from the store (run deformer-ref golden regenerate)"))
    for cid in sorted(stored - {c.id for c in registry.CASES}):
        rep.results.append(CaseResult(cid, "", "error", message="orphan: in the store but not in the registry"))
    cache = {}
    atol, rtol = VERIFY
    entries = [x for x in _iter_entries(golden_dir, include_large, None)]
    for i, (d, cid, e) in enumerate(entries):
        if progress:
            progress(f"[{i + 1}/{len(entries)}] {cid}")
        try:
            arrays = _case_arrays(d, e, cache)
        except ValueError as exc:
            rep.results.append(CaseResult(cid, e["function"], "error", message=f"sha256 mismatch: {exc}"))
            continue
        names = set(e["arrays"]) | {f"out/{o['name']}" for o in e["outputs"]}
        hashes = dict({k: v["sha256"] for k, v in e["arrays"].items()},
                      **{f"out/{o['name']}": o["sha256"] for o in e["outputs"]})
        bad = [n for n in sorted(names) if n not in arrays or store.sha256(arrays[n]) != hashes[n]]
        if bad:
            rep.results.append(CaseResult(cid, e["function"], "error",
                                          message=f"sha256 mismatch or missing array: {', '.join(bad[:5])}"))
            continue
        try:
            rep.results.append(_run_case(_oracle_fn(e["function"]), d, cid, e, cache, atol, rtol,
                                         f"deformer-ref golden show {cid}"))
        except ValueError as exc:
            rep.results.append(CaseResult(cid, e["function"], "error", message=str(exc)))
    return rep


# ------------------------------------------------------------------------------------------- check
def load_backend(spec):
    """'pkg.module:attr' (attr may be dotted) or 'pkg.module' -> the backend object."""
    if not isinstance(spec, str):
        return spec
    import os
    if os.getcwd() not in sys.path:  # as `python -m` would: backends next to the caller are importable
        sys.path.insert(0, os.getcwd())
    mod, _, attr = spec.partition(":")
    obj = importlib.import_module(mod)
    for part in filter(None, attr.split(".")):
        obj = getattr(obj, part)
    return obj


def _backend_fn(backend, path):
    obj = backend
    for part in path.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj if callable(obj) else None


def check(backend, *, profile="float32", only=None, golden_dir=None, include_large=None, progress=None) -> Report:
    """Run `backend` on every stored case (or those matching `only`) and compare under `profile`."""
    name = backend if isinstance(backend, str) else getattr(backend, "__name__", type(backend).__name__)
    be = load_backend(backend)
    if profile not in TOLERANCES:
        raise ValueError(f"profile: expected one of {sorted(TOLERANCES)}, got {profile!r}")
    _, large = _dirs(golden_dir)
    if include_large is None:
        include_large = (large / "manifest.json").exists()
    rep = Report(name, profile)
    cache = {}
    entries = list(_iter_entries(golden_dir, include_large, only))
    for i, (d, cid, e) in enumerate(entries):
        if progress:
            progress(f"[{i + 1}/{len(entries)}] {cid}")
        fn = _backend_fn(be, e["function"])
        repro = f"deformer-ref check {name} --profile {profile} --only {cid}"
        if fn is None:
            rep.results.append(CaseResult(cid, e["function"], "skip", message=f"backend has no {e['function']}",
                                          repro=repro))
            continue
        atol, rtol, _ = tolerance(cid, e["component"], profile)
        rep.results.append(_run_case(fn, d, cid, e, cache, atol, rtol, repro))
    return rep


# -------------------------------------------------------------------------------------------- show
def show(case_id, golden_dir=None) -> str:
    for d, cid, e in _iter_entries(golden_dir, True, None):
        if cid == case_id:
            lines = [f"{cid}: {e['function']}  ({d / e['file']})", f"  note: {e['note']}" if e["note"] else "",
                     "  inputs:"]
            lines += [f"    {k}: shape {tuple(v['shape'])} {v['dtype']}" for k, v in e["arrays"].items()]
            static = {k: v["value"] for k, v in e["inputs"]["kwargs"].items() if v["kind"] == "json"}
            static.update({f"arg{i}": v["value"] for i, v in enumerate(e["inputs"]["args"]) if v["kind"] == "json"})
            if static:
                lines.append(f"    static: {static}")
            lines.append("  outputs:")
            for o in e["outputs"]:
                st = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in o["stats"].items())
                lines.append(f"    {o['name']}: shape {tuple(o['shape'])} {o['dtype']}  [{st}]")
            lines.append("  tolerance (atol, rtol):")
            for prof, t in e["tolerance"].items():
                lines.append(f"    {prof}: {t['atol']:.3g}, {t['rtol']:.3g}  ({t['reason']})")
            lines.append(f"  repro: deformer-ref check BACKEND --profile float32 --only {cid}")
            return "\n".join(x for x in lines if x)
    raise KeyError(f"no golden case {case_id!r} (deformer-ref golden list shows them)")


# --------------------------------------------------------------------------------------- calibrate
def calibrate(backends, golden_dir=None, out=None, progress=None) -> str:
    """Observed worst float32 errors per component for each backend, next to the chosen tolerances."""
    rows = {}
    for be in backends:
        rep = check(be, profile="float32", golden_dir=golden_dir, progress=progress)
        for r in rep.results:
            if r.status == "skip":
                continue
            comp = r.id.split("/", 1)[0]
            cur = rows.setdefault((comp, rep.backend), {"head": 0.0, "abs": 0.0, "case": "", "n": 0, "fail": 0})
            cur["n"] += 1
            cur["fail"] += r.status != "pass"
            for o in r.outputs:
                if o.headroom > cur["head"]:
                    cur.update(head=o.headroom, abs=o.max_abs, case=f"{r.id}:{o.name}")
    lines = ["# Tolerances (float32 profile, calibrated)", "",
             "Generated by `deformer-ref golden calibrate`. A value passes when |got - expected| <= atol + rtol |expected|.",
             "headroom = worst error / allowed error over the component's cases (1.0 = at the limit); margin = 1 / headroom.",
             "bfloat16 = float32 x ~1e3 (atol x 3e3, rtol x 3e2, capped at 0.5); float64 = atol 1e-10, rtol 1e-9 everywhere;",
             "golden verify uses atol 1e-12, rtol 1e-11.", "",
             "| component | atol | rtol | backend | cases | worst headroom | margin | worst abs error | at | reason |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (comp, be), v in sorted(rows.items()):
        atol, rtol, why = TOLERANCES["float32"][comp]
        margin = f"{1 / v['head']:.0f}x" if v["head"] > 0 else "inf"
        lines.append(f"| {comp} | {atol:g} | {rtol:g} | {be} | {v['n']} ({v['fail']} failed) | {v['head']:.3g} | {margin} | "
                     f"{v['abs']:.3g} | {v['case']} | {why} |")
    text = "\n".join(lines) + "\n"
    if out:
        pathlib.Path(out).write_text(text)
    return text


# ----------------------------------------------------------------------------------------- mutants
MUTANTS_PACKAGE = "deformer_ref.golden.mutants"


def _mutant_row(mod, name):
    return name, mod.BACKEND, (mod.__doc__ or "").strip().splitlines()[0]


def _package_name(directory):
    """'a.b.c' when `directory` is a package inside packages (each level has __init__.py), with the folder
    above the top package put on sys.path (as running from there would); None for a plain folder."""
    d = directory.resolve()
    if not (d / "__init__.py").exists():
        return None
    parts = [d.name]
    while (d.parent / "__init__.py").exists():
        d = d.parent
        parts.insert(0, d.name)
    if str(d.parent) not in sys.path:
        sys.path.insert(0, str(d.parent))
    return ".".join(parts)


def load_mutants(directory=None):
    """The one-bug backends -> [(name, BACKEND, what)]; `what` is the first docstring line.

    directory=None: the packaged catalogue (deformer_ref.golden.mutants, imported normally, so it
    works from an installed wheel). A directory that is a package (has __init__.py): its mutant_*.py
    modules imported normally by their dotted name (relative imports such as `from ._base import
    mutate` work). A plain folder: each mutant_*.py loaded as a standalone module, not entered in
    sys.modules (use absolute imports: `from deformer_ref.golden.mutants._base import mutate`).
    """
    import pkgutil
    pkg = importlib.import_module(MUTANTS_PACKAGE)
    pkg_dir = pathlib.Path(pkg.__file__).resolve().parent
    if directory is None or pathlib.Path(directory).resolve() == pkg_dir:
        names = sorted(m.name for m in pkgutil.iter_modules([str(pkg_dir)]) if m.name.startswith("mutant_"))
        return [_mutant_row(importlib.import_module(f"{MUTANTS_PACKAGE}.{n}"), n[len("mutant_"):]) for n in names]
    directory = pathlib.Path(directory)
    dotted = _package_name(directory)
    out = []
    for f in sorted(directory.glob("mutant_*.py")):
        if dotted:
            mod = importlib.import_module(f"{dotted}.{f.stem}")
        else:
            spec = importlib.util.spec_from_file_location(f"deformer_ref_extra_mutant_{f.stem}", f)
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
        out.append(_mutant_row(mod, f.stem[len("mutant_"):]))
    return out


def mutants(directory=None, golden_dir=None, profile="float32", *, invariants=False, hypothesis_profile="ci",
            extra_dirs=(), only=None):
    """[(name, killed, what, evidence, seconds)] for every mutant (packaged, or `directory`, plus extra_dirs).

    invariants=False: the golden check under `profile`; evidence = the failed case ids.
    invariants=True: the invariant suite alone (those matching `only`); evidence = "INV-n:name" of each
    invariant that failed.
    """
    rows = []
    catalogue = load_mutants(directory)
    for d in extra_dirs:
        catalogue += load_mutants(d)
    for name, be, what in catalogue:
        t = time.perf_counter()
        if invariants:
            from .invariants import run as run_invariants
            rep = run_invariants(be, only=only, profile=profile, hypothesis_profile=hypothesis_profile)
            evidence = [f"{r.id}:{r.name}" for r in rep.results if r.status in ("fail", "error")]
        else:
            rep = check(be, profile=profile, golden_dir=golden_dir)
            evidence = rep.failed[:3]
        rows.append((name, bool(evidence), what, evidence, time.perf_counter() - t))
    return rows

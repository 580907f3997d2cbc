"""Running user cases (spec/golden-format.md GOLD-20..22): the command-line writer of a user
store, which imports the user's case module as a backend is imported, and the check that a user
case's stored outputs are the oracle's (a user case has no declaration in the package)."""

from __future__ import annotations

from .. import store
from ..cases import registry
from ..report.text import describe, one_line, printable, text_of
from ..store import codec
from ..store.regen import RefusedWrite
from ..store.user import write_store
from . import backends


def write_store_from(spec, directory, progress=None) -> list:
    """`deformer-ref golden write-store DIR --cases SPEC`: write_store(directory, cases) with the
    cases of `spec` ("pkg.module:attr", a dict or a function returning one; the user's own
    module, imported as a backend is). Every refusal is a ValueError (one line, exit 2)."""
    try:
        cases = backends.load_backend(spec)
        if callable(cases):
            try:
                cases = cases()
            except BaseException as exc:
                if isinstance(exc, KeyboardInterrupt):
                    raise
                raise ValueError(f"cases {printable(spec)}: calling it raised {describe(exc)}") from None
        return write_store(directory, cases, progress=progress)
    except backends.BackendLoadError as exc:
        raise ValueError(printable(str(exc).replace("backend", "cases", 1))) from None
    except (TypeError, ValueError) as exc:  # a bad case or input: the oracle's named error, one line
        raise ValueError(one_line(text_of(exc))) from None
    except RefusedWrite as exc:
        raise RefusedWrite(one_line(text_of(exc))) from None
    except BaseException as exc:  # MemoryError, SystemExit, ...: one named line, exit 2
        if isinstance(exc, KeyboardInterrupt):
            raise
        raise ValueError(f"cases {printable(spec)}: writing the store raised {describe(exc)}") from None


def structure_error(st, c, result=None) -> str:
    """'' when the oracle's result for user case `c` has exactly the outputs (names, paths, shapes,
    dtypes, in order) its store entry lists, else the reason (GOLD-22). A user case has no
    declaration in the package, so this is what fixes the outputs a check compares: `result` is
    the oracle's result when the caller ran it (verify); otherwise the oracle runs here on the
    stored inputs, once per case and store (check)."""
    if c.id in st.user_checked:
        return ""
    e = st.entry(c)
    if result is None:
        args, kwargs = st.inputs(c, e)
        result = registry.oracle_function(c)(*backends.fresh_copies(args), **backends.fresh_copies(kwargs))
    got = [[n, p, list(a.shape), a.dtype.str] for n, p, a in codec.flatten(result)]
    want = [[o.get(k) for k in ("name", "path", "shape", "dtype")] if isinstance(o, dict) else o for o in e["outputs"]]
    if got != want:
        missing = [g[0] for g in got if g not in want]
        extra = [w[0] if isinstance(w, list) else w for w in want if w not in got]
        return (
            f"store damaged: {store.MANIFEST}: case {c.id}: its outputs are not the oracle's "
            f"(missing {missing[:3]}, not the oracle's {extra[:3]}; tampered manifest)"
        )
    st.user_checked.add(c.id)
    return ""

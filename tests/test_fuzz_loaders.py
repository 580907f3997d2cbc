"""Fuzz the loaders with hostile input (spec/inputs.md INPUT-12..16, spec/mano.md MANO-17..23).

`params.from_state_dict` gets mappings with hostile keys, values and duplicates; `mano.load` gets
pickles in the official layout (tests/mano_pkl.py) with one field replaced by a pathological
value. Every call must end in either the right result (a harmless edit: the same params, the
same model) or a ValueError / TypeError naming the argument (MANOLoadError naming the file), never
another exception, a RuntimeWarning or a FloatingPointError, and never a wrong pass (an accepted
edit that changes the result).
"""

import dataclasses
import io
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deformer_ref import mano, model, params
from tests.hostile import BadItems, BadShape, BadStr, Declared, Raises, Unprintable, zero_stride
from tests.mano_pkl import Ch, CscMatrix, Py2Pickler, Select, official_dict
from tests.test_mano_io import _FakeArray, _Strided

TINY = model.DeformerConfig.tiny()
PARAMS = params.init_params(TINY, seed=3)
NAMES = sorted(PARAMS)
MODEL = mano.synthetic("right", 0)
OFFICIAL = official_dict(MODEL)
FUZZ = settings(
    max_examples=80,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def _strict(fn, *args, **kwargs):
    """fn(...) with every warning an error and numpy raising on every floating-point error."""
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        return fn(*args, **kwargs)


def _hostile_values(v):
    """(label, harmless, value) replacing the param value v."""
    return [
        ("list", True, v.tolist()),
        ("declared", True, Declared(v.shape, v)),
        ("lying shape", False, Declared(v.shape, np.zeros(v.size + 1))),
        ("wrong shape", False, Declared((v.size + 3,), np.zeros(v.size + 3))),
        ("zero-stride 2^32", False, zero_stride(2**32)),
        ("SystemExit", False, Raises(SystemExit(3), v.shape)),
        ("MemoryError", False, Raises(MemoryError(), v.shape)),
        ("RecursionError", False, Raises(RecursionError())),
        ("unprintable", False, Raises(Unprintable(), v.shape)),
        ("bad .shape", False, BadShape()),
        ("shape of strings", False, Declared(("a",) * v.ndim, v)),
        ("huge ints", False, [[10**400] * v.shape[-1]] * (v.shape[0] if v.ndim > 1 else 1)),
        ("nan", False, np.full(v.shape, np.nan)),
        ("inf", False, np.full(v.shape, -np.inf)),
        ("complex", False, v + 1j),
        ("bool", False, v > 0),
        ("object", False, object()),
        ("str", False, "1.0"),
        ("None", False, None),
    ]


@FUZZ
@given(data=st.data())
def test_fuzz_from_state_dict(data):  # INPUT-12 .. INPUT-15
    prefix = data.draw(st.sampled_from(["", "module.", "honet.", "honet.module."]), label="prefix")
    inner = {prefix + k: v for k, v in PARAMS.items()}
    harmless = True
    names = data.draw(st.lists(st.sampled_from(NAMES), min_size=1, max_size=3, unique=True), label="names")
    for name in names:  # one edit per name
        edit = data.draw(st.sampled_from(["value", "unknown", "duplicate", "key", "drop"]), label="edit")
        if edit in ("value", "unknown"):
            label, ok, value = data.draw(st.sampled_from(_hostile_values(PARAMS[name])), label="value")
            inner[prefix + name if edit == "value" else f"unknown.{name}"] = value
            harmless &= ok and edit == "value"
        elif edit == "duplicate":
            other = data.draw(st.sampled_from([p for p in ("", "module.", "honet.") if p != prefix]), label="other")
            inner[other + name] = PARAMS[name]
            harmless = False
        elif edit == "key":
            inner[data.draw(st.sampled_from([BadStr(), 3, (1, 2), b"bytes", None]), label="key")] = PARAMS[name]
            harmless = False
        else:
            del inner[prefix + name]
            harmless = False
    sd = {"state_dict": inner, "epoch": 3} if data.draw(st.booleans(), label="wrapped") else inner
    if data.draw(st.booleans(), label="hostile mapping") and not harmless:
        sd = BadItems(sd)
    try:
        got = _strict(params.from_state_dict, sd, TINY)
    except (TypeError, ValueError) as exc:
        assert str(exc).startswith("state_dict"), f"message names no argument: {exc!s:.300}"
        assert not harmless, f"a harmless edit was refused: {exc!s:.300}"
        return
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: BLE001 - SystemExit too: it must not escape the loader
        pytest.fail(f"{type(exc).__name__} escaped from_state_dict")
    assert harmless, "a harmful edit was accepted (wrong pass)"
    assert got.keys() == PARAMS.keys() and all(np.array_equal(got[k], PARAMS[k]) for k in PARAMS)


# ---- mano.load --------------------------------------------------------------------------------------

HUGE = [10**400, -(10**400), 2**64, 2**63, -(2**63) - 1, 10**19]
SCALARS = HUGE + [0, -1, 7, 1.5, float("nan"), float("inf"), -0.0, 1e308, True, None, "x", b"raw", (), [], {}, {1, 2}]


def _arrays(shape):
    return [
        np.full(shape, np.nan),
        np.full(shape, np.inf),
        np.full(shape, 1e308),
        np.full(shape, 2**64 - 1, np.uint64),
        np.full(shape, -(2**63), np.int64),
        np.full(shape, 65504, np.float16),
        np.ones(shape, bool),
        np.zeros(shape[:-1]),
        np.zeros((*shape, 1)),
    ]


ATTR = {"f": "faces", "kintree_table": "parents"}  # the pkl key -> the MANOModel field


def _records(field):
    """Pathological records standing where the official value of `field` belongs."""
    out = [Ch(s) for s in HUGE[:3]] + [Ch([[h] * 3] * 2) for h in HUGE[:2]]
    out += [_FakeArray((10**400,), b""), _FakeArray((2, 3), "\u1234" * 48), _FakeArray((3,), b"\0" * 24, "<u8")]
    out += [_Strided((2**33,)), Select(Ch(np.zeros(4)), [0], (10**400,))]
    sel = Select(Ch(np.zeros(4)), [0], (1,))
    sel.state["idxs"] = np.array([2**64 - 1], np.uint64)
    out.append(sel)
    for key, bad in (("_shape", (16, 10**400)), ("_shape", (-1, 778)), ("data", np.full(3, np.inf))):
        csc = CscMatrix(MODEL.J_regressor)
        csc.state[key] = bad
        out.append(csc)
    attr = ATTR.get(field, field)
    shape = getattr(MODEL, attr).shape if hasattr(MODEL, attr) else (4, 3)
    return out + _arrays(shape if field != "kintree_table" else (2, 16))


def _expected(field, value):
    """The model a load must give when OFFICIAL[field] is replaced by value, or None if it must
    refuse: unused keys are never read; a plain float-field array must give the MANOModel made
    with it (the loader decodes exactly and adds nothing); every other value here is invalid."""
    if field not in mano.io._NEED:
        return MODEL
    if isinstance(value, np.ndarray) and field not in ATTR:
        try:
            return dataclasses.replace(MODEL, **{field: value})
        except (TypeError, ValueError):
            return None
    return None


def _equivalents(field):
    """Values that hold exactly the official content in another form: loading must give MODEL."""
    v = OFFICIAL[field]
    if field == "kintree_table":
        return [v.astype(np.int64), v.astype(np.float64)]
    if field == "f":
        return [v.astype(np.int64), v.astype(np.float64)]
    if field == "J_regressor":
        return [MODEL.J_regressor.copy(), Ch(MODEL.J_regressor.copy())]
    if field == "shapedirs":
        return [MODEL.shapedirs.copy()]
    if isinstance(v, np.ndarray) and v.dtype == np.float64:
        return [Ch(v.copy())]
    return []


def _dump(d, path):
    buf = io.BytesIO()
    Py2Pickler(buf, protocol=2).dump(d)
    path.write_bytes(buf.getvalue())


def _same_model(m, want):
    return m.side == want.side and all(np.array_equal(a, getattr(m, k)) for k, a in want.arrays().items())


@FUZZ
@given(data=st.data())
def test_fuzz_mano_load_hostile_pickles(tmp_path_factory, data):  # MANO-17 .. MANO-23
    field = data.draw(st.sampled_from(sorted(OFFICIAL)), label="field")
    kind = data.draw(st.sampled_from(["scalar", "record", "equivalent", "delete"]), label="kind")
    d = dict(OFFICIAL)
    want = MODEL if field not in mano.io._NEED else None
    if kind == "scalar":
        d[field] = data.draw(st.sampled_from(SCALARS), label="value")
    elif kind == "record":
        d[field] = data.draw(st.sampled_from(_records(field)), label="value")
        want = _expected(field, d[field])
    elif kind == "equivalent":  # (a field without another form keeps its official value)
        if _equivalents(field):
            d[field] = data.draw(st.sampled_from(_equivalents(field)), label="value")
        want = MODEL
    elif kind == "delete":
        del d[field]
    path = tmp_path_factory.mktemp("pkl") / "MANO_RIGHT.pkl"
    _dump(d, path)
    try:
        got = _strict(mano.load, path, side="right")
    except mano.MANOLoadError as exc:
        assert str(exc).startswith(str(path)), f"message does not name the file: {exc!s:.300}"
        assert want is None, f"a harmless edit of {field} was refused: {exc!s:.300}"
        return
    except Exception as exc:
        pytest.fail(f"{field} <- {kind}: {type(exc).__name__}: {exc!s:.300}")
    assert want is not None, f"{field} <- {kind}: accepted instead of refused (wrong pass)"
    assert _same_model(got, want), f"{field} <- {kind}: loaded a different model than the file holds"

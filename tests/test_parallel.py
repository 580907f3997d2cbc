"""parallel: PAR-1..PAR-4 (slices on every core change nothing but the time)."""

import os
import sys
import threading
import time

import numpy as np
import pytest

from deformer_ref import attention as A
from deformer_ref import parallel, transformer
from deformer_ref.golden.cases.builders import layer_params, mha_params


@pytest.fixture
def threads():
    """Run a body at several thread counts; the default is restored afterwards."""
    before = parallel.get_num_threads()
    yield parallel.set_num_threads
    parallel.set_num_threads(before)


def test_map_slices_is_the_loop(threads):  # PAR-1: same results, in item order
    for n in (1, 2, 3):
        threads(n)
        assert parallel.map_slices(lambda x: x * x, range(50)) == [x * x for x in range(50)]
        assert parallel.map_slices(lambda x: x, []) == []


def _within(seconds, fn):
    """fn() on a daemon thread; fails (instead of hanging the suite) if it takes longer than `seconds`."""
    box = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - re-raised below
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"did not finish within {seconds} s (deadlock?)"
    if "error" in box:
        raise box["error"]
    return box["value"]


def _slow_name(_):
    threading.Event().wait(0.01)  # long enough for the pool's worker to take some items
    return threading.current_thread().name


def test_map_slices_uses_other_threads_and_runs_nested_calls_inline(threads):  # PAR-1
    threads(2)
    names = parallel.map_slices(_slow_name, range(8))
    assert any(n.startswith("deformer_ref") for n in names)
    assert threading.current_thread().name in names  # the calling thread runs queued items too
    nested = _within(
        30, lambda: parallel.map_slices(lambda i: parallel.map_slices(lambda j: (i, j), range(3)), range(4))
    )
    assert nested == [[(i, j) for j in range(3)] for i in range(4)]  # a slice's own map runs as a loop
    threads(1)
    names = parallel.map_slices(lambda _: threading.current_thread().name, range(8))
    assert names == [threading.current_thread().name] * 8


def test_map_slices_raises_the_slice_error(threads):  # PAR-1
    threads(2)

    def fn(i):
        if i == 5:
            raise ZeroDivisionError("slice 5")
        return i

    with pytest.raises(ZeroDivisionError, match="slice 5"):
        parallel.map_slices(fn, range(10))


def test_a_slice_helper_thread_that_maps_cannot_deadlock(threads):  # PAR-1: the caller runs queued items
    threads(2)

    def slice_with_helper(i):  # waits for its own thread, which maps while every worker is busy
        out = {}
        t = threading.Thread(target=lambda: out.update(v=parallel.map_slices(lambda j: i * j, range(4))))
        t.start()
        t.join()
        return out["v"]

    got = _within(30, lambda: parallel.map_slices(slice_with_helper, range(6)))
    assert got == [[i * j for j in range(4)] for i in range(6)]


def test_slices_see_the_callers_numpy_error_state(threads):  # PAR-1: a copy of the caller's context
    big = np.array([1000.0])

    def probe(_):
        threading.Event().wait(0.01)  # let the worker take items too
        try:
            with np.errstate(invalid="ignore"):  # an unrelated setting changed inside the slice
                np.exp(big)
            return threading.current_thread().name, "quiet"
        except FloatingPointError:
            return threading.current_thread().name, "raised"

    for n in (1, 2, 3):
        threads(n)
        with np.errstate(over="raise"):
            got = parallel.map_slices(probe, range(8))
        assert [r for _, r in got] == ["raised"] * 8, got
        assert n == 1 or any(name.startswith("deformer_ref") for name, _ in got)
        with np.errstate(over="ignore"):
            assert [r for _, r in parallel.map_slices(probe, range(8))] == ["quiet"] * 8


def test_set_num_threads_while_other_threads_map(threads):  # PAR-3: no "cannot schedule" errors
    threads(2)
    errors, stop = [], threading.Event()

    def mapper():
        while not stop.is_set():
            try:
                assert parallel.map_slices(lambda x: x + 1, range(20)) == list(range(1, 21))
            except BaseException as exc:  # noqa: BLE001 - collected for the assert
                errors.append(exc)
                return

    ts = [threading.Thread(target=mapper) for _ in range(3)]
    for t in ts:
        t.start()
    for k in range(200):
        parallel.set_num_threads(1 + k % 3)
    stop.set()
    for t in ts:
        t.join(30)
    assert not errors, errors[0]
    threads(2)
    assert _within(30, lambda: parallel.map_slices(lambda _: parallel.set_num_threads(3), range(4))) == [None] * 4
    assert parallel.map_slices(lambda x: -x, range(5)) == [0, -1, -2, -3, -4]  # the pool still works


def test_small_attention_stays_on_the_calling_thread(monkeypatch, rng):  # PAR-1: the 2^16 threshold
    def refuse(*_):
        raise AssertionError("map_slices called for a small attention")

    monkeypatch.setattr(parallel, "map_slices", refuse)
    q = rng.normal(size=(2, 3, 16, 8))  # 2 * 3 * 16 * 16 = 1536 scores
    A.scaled_dot_product_attention(q, q, q)
    big = rng.normal(size=(2, 1, 256, 8))  # 2 x 65536 scores: threaded
    with pytest.raises(AssertionError, match="small attention"):
        A.scaled_dot_product_attention(big, big, big)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None, parallel.MAX_THREADS + 1, 10**30])
def test_set_num_threads_refuses_bad_counts(bad):  # PAR-3
    before = parallel.get_num_threads()
    with pytest.raises((ValueError, TypeError), match=r"^n: "):
        parallel.set_num_threads(bad)
    assert parallel.get_num_threads() == before


@pytest.mark.parametrize("masked", [False, True])
def test_attention_bits_do_not_depend_on_threads(threads, monkeypatch, rng, masked):  # PAR-2
    monkeypatch.setattr(parallel, "MIN_WORK_FOR_THREADS", 0)  # small inputs take the threaded path too
    p = mha_params(rng, 16)
    q, kv = rng.normal(size=(5, 7, 16)), rng.normal(size=(5, 9, 16))
    kpm = None
    if masked:
        kpm = rng.random((5, 9)) < 0.3
        kpm[:, 0] = False
    results = []
    for n in (1, 2, 3):
        threads(n)
        results.append(A.multi_head_attention(q, kv, kv, p, 4, key_padding_mask=kpm))
    monkeypatch.setattr(parallel, "MIN_WORK_FOR_THREADS", 2**16)  # PAR-6: one stacked call, the same bits
    results.append(A.multi_head_attention(q, kv, kv, p, 4, key_padding_mask=kpm))
    for out, w in results[1:]:
        assert np.array_equal(out, results[0][0]) and np.array_equal(w, results[0][1])


def test_paper_scale_encoder_layer_bits_do_not_depend_on_threads(threads, rng):  # PAR-2, at the real sizes
    e, tokens = 256, 1024  # one ROI frame: 32 x 32 tokens, 8 heads (8 M scores: the threaded path)
    p = layer_params(rng, e, 1024)
    src, pos = rng.normal(size=(1, tokens, e)), rng.normal(size=(1, tokens, e))
    outs = []
    for n in (1, 2, 3):
        threads(n)
        outs.append(transformer.encoder_layer(src, p, 8, pos=pos))
    assert np.array_equal(outs[0], outs[1]) and np.array_equal(outs[0], outs[2])


def test_repeated_threaded_runs_agree(threads, monkeypatch, rng):  # PAR-2: no dependence on completion order
    monkeypatch.setattr(parallel, "MIN_WORK_FOR_THREADS", 0)
    threads(max(2, os.cpu_count() or 1))
    q, k, v = rng.normal(size=(6, 4, 64, 8)), rng.normal(size=(6, 4, 80, 8)), rng.normal(size=(6, 4, 80, 8))
    first = A.scaled_dot_product_attention(q, k, v)
    for _ in range(20):
        out, w = A.scaled_dot_product_attention(q, k, v)
        assert np.array_equal(out, first[0]) and np.array_equal(w, first[1])


def test_user_threads_calling_attention_at_once_get_the_serial_bits(threads, monkeypatch, rng):  # PAR-2
    monkeypatch.setattr(parallel, "MIN_WORK_FOR_THREADS", 0)
    p = mha_params(rng, 16)
    xs = [rng.normal(size=(3, 40, 16)) for _ in range(4)]
    threads(1)
    want = [A.multi_head_attention(x, x, x, p, 4) for x in xs]
    threads(3)
    got = [None] * 4

    def run(i):
        got[i] = A.multi_head_attention(xs[i], xs[i], xs[i], p, 4)

    ts = [threading.Thread(target=run, args=(i,)) for i in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(60)
    for (wo, ww), (go, gw) in zip(want, got):
        assert np.array_equal(wo, go) and np.array_equal(ww, gw)


@pytest.mark.skipif(not hasattr(os, "fork") or sys.platform == "darwin", reason="needs os.fork")
def test_a_forked_child_gets_a_working_pool(threads):  # PAR-4
    threads(2)
    assert parallel.map_slices(lambda x: x + 1, range(4)) == [1, 2, 3, 4]  # the parent's pool exists
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: must not hang on the parent's (absent) worker threads
        os.close(r)
        try:
            ok = parallel.map_slices(lambda x: x * 2, range(6)) == [0, 2, 4, 6, 8, 10]
            os.write(w, b"1" if ok else b"0")
        finally:
            os._exit(0)
    os.close(w)
    import select

    ready, _, _ = select.select([r], [], [], 30)
    got = os.read(r, 1) if ready else b""
    os.close(r)
    if not ready:
        os.kill(pid, 9)
    os.waitpid(pid, 0)
    assert got == b"1"


def test_map_slices_raises_only_after_every_item_has_finished(threads):  # PAR-5
    threads(2)
    finished, raised_at = {}, []

    def fn(i):
        if i == 0:
            raise ZeroDivisionError("slice 0")  # the pool's worker takes it first and fails at once
        threading.Event().wait(0.3 if i == 1 else 0.02)  # slice 1 is still running on the worker
        finished[i] = time.monotonic()
        return i

    with pytest.raises(ZeroDivisionError, match="slice 0"):
        try:
            parallel.map_slices(fn, range(10))
        finally:
            raised_at.append(time.monotonic())
    assert sorted(finished) == list(range(1, 10))  # every other item ran ...
    assert max(finished.values()) <= raised_at[0]  # ... and had finished before the call raised


def test_map_slices_raises_the_first_error_in_item_order(threads):  # PAR-5
    threads(3)

    def fn(i):
        if i == 2:
            threading.Event().wait(0.2)  # fails last in time, first in item order
            raise KeyError("slice 2")
        if i in (5, 9):
            raise ZeroDivisionError(f"slice {i}")
        return i

    for _ in range(3):
        with pytest.raises(KeyError, match="slice 2"):
            parallel.map_slices(fn, range(10))


@pytest.mark.parametrize("where", ["first", "last"])
def test_map_slices_lets_keyboard_interrupt_through(threads, where):  # PAR-5
    threads(2)
    stop = 0 if where == "first" else 7  # the first item runs on the pool, the last on the caller

    def fn(i):
        if i == stop:
            raise KeyboardInterrupt
        threading.Event().wait(0.01)
        return i

    with pytest.raises(KeyboardInterrupt):
        parallel.map_slices(fn, range(8))
    assert parallel.map_slices(lambda x: x + 1, range(6)) == list(range(1, 7))  # the pool still works

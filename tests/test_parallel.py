"""parallel: PAR-1..PAR-4 (slices on every core change nothing but the time)."""

import os
import sys
import threading

import numpy as np
import pytest

from deformer_ref import attention as A
from deformer_ref import parallel, transformer
from deformer_ref.golden.builders import layer_params, mha_params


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


def test_map_slices_uses_other_threads_and_runs_nested_calls_inline(threads):  # PAR-1
    threads(2)
    names = parallel.map_slices(lambda _: threading.current_thread().name, range(8))
    assert any(n.startswith("deformer_ref") for n in names)
    nested = parallel.map_slices(lambda i: parallel.map_slices(lambda j: (i, j), range(3)), range(4))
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


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None])
def test_set_num_threads_refuses_bad_counts(bad):  # PAR-3
    before = parallel.get_num_threads()
    with pytest.raises((ValueError, TypeError), match=r"^n: "):
        parallel.set_num_threads(bad)
    assert parallel.get_num_threads() == before


@pytest.mark.parametrize("masked", [False, True])
def test_attention_bits_do_not_depend_on_threads(threads, monkeypatch, rng, masked):  # PAR-2
    monkeypatch.setattr(A, "_PARALLEL", 0)  # small inputs take the threaded path too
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
    monkeypatch.setattr(A, "_PARALLEL", 0)
    threads(max(2, os.cpu_count() or 1))
    q, k, v = rng.normal(size=(6, 4, 64, 8)), rng.normal(size=(6, 4, 80, 8)), rng.normal(size=(6, 4, 80, 8))
    first = A.scaled_dot_product_attention(q, k, v)
    for _ in range(20):
        out, w = A.scaled_dot_product_attention(q, k, v)
        assert np.array_equal(out, first[0]) and np.array_equal(w, first[1])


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

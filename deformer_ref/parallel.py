"""Independent slices of one computation on every core.

Spec: spec/parallel.md (PAR-1 .. PAR-6).

`map_slices(fn, items)` is `[fn(x) for x in items]`, run on up to `get_num_threads()` threads.
numpy releases the GIL inside its ufuncs, reductions and BLAS calls, so slices that are array
work (one attention head) run side by side. Each slice is computed exactly as the loop would
compute it, in a copy of the caller's context (numpy's error state included), so the result
never depends on the number of threads or on the order in which slices finish (PAR-2).
The thread count and the pool are the package's only process-wide state (PAR-3).
`map_heads(fn, arrays)` runs a formula written for stacks of matrices (attention) over every
leading index: one stacked call for small work, one slice per index on the threads otherwise.
"""

from __future__ import annotations

import contextvars
import math
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor, wait

import numpy as np

from . import _checks as check

__all__ = ["map_slices", "map_heads", "set_num_threads", "get_num_threads", "MAX_THREADS"]

_PREFIX = "deformer_ref-slice"  # names of the pool's threads: a slice's own map_slices runs as a loop


def _cores():
    """The cores this process may run on (affinity and cpusets count), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no sched_getaffinity (macOS, Windows)
        return max(1, os.cpu_count() or 1)


MAX_THREADS = 32  # numpy's OpenBLAS keeps buffers for a bounded number of concurrent callers (128 measured)
_lock = threading.Lock()
_threads = min(_cores(), MAX_THREADS)
_pool = None  # ThreadPoolExecutor with _threads - 1 workers; the calling thread is the last one


def set_num_threads(n):
    """PAR-3. Threads map_slices may use, the calling thread included: 1 (the plain loop) .. MAX_THREADS.

    Default: the cores this process may run on, at most MAX_THREADS. Safe to call while other
    threads map: their slices finish on the pool they started on.
    """
    global _threads, _pool
    n = check.positive_int(n, "n")
    if n > MAX_THREADS:
        raise ValueError(
            f"n: expected at most {MAX_THREADS} threads (numpy's OpenBLAS corrupts memory with more than"
            f" about 128 concurrent callers), got {n}"
        )
    with _lock:
        if n == _threads:
            return
        old, _pool, _threads = _pool, None, n
    if old is not None:
        old.shutdown(wait=False)  # queued slices still run; no join (this may be a slice's thread)


def get_num_threads():
    """PAR-3. The thread count map_slices uses."""
    return _threads


def _forget_pool():  # a forked child has the pool object but none of its threads (PAR-4)
    global _pool, _lock
    _pool, _lock = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _run_here(fn, x):
    """fn(x) on this thread, as a Future (an exception is kept for map_slices to raise in order,
    as a pool thread keeps it; KeyboardInterrupt propagates at once)."""
    done = Future()
    try:
        done.set_result(contextvars.copy_context().run(fn, x))
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # SystemExit too: a pool thread would keep it in its Future
        done.set_exception(exc)
    return done


def _submit_all(fn, items):
    """Queue every item on the pool, each in its own copy of the caller's context; None if the
    pool cannot take work (one thread, or the interpreter is shutting down)."""
    global _pool
    with _lock:  # set_num_threads cannot shut this pool down between creation and submission
        if _threads == 1:
            return None
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=_threads - 1, thread_name_prefix=_PREFIX)
        try:
            return [_pool.submit(contextvars.copy_context().run, fn, x) for x in items]
        except RuntimeError:  # "cannot schedule new futures after interpreter shutdown"
            return None


def map_slices(fn, items):
    """PAR-1/PAR-5. [fn(x) for x in items], on up to get_num_threads() threads; results in item order.

    fn may read shared inputs and write only its own part of a shared output (as one attention
    head writes out[i]); slices must not depend on each other. The pool's threads take items
    from the front while the calling thread runs the ones still queued from the back, so a call
    always finishes, even if every pool thread is busy elsewhere. The call returns or raises only
    after every item has finished; then the first exception in item order is raised, as the loop
    would raise it. A KeyboardInterrupt in the calling thread cancels the still-queued items and
    propagates at once.
    """
    items = list(items)
    inside = threading.current_thread().name.startswith(_PREFIX)
    futures = None if len(items) < 2 or inside else _submit_all(fn, items)
    if futures is None:
        return [fn(x) for x in items]  # one thread, one item, inside a slice, or no pool
    try:
        for i in reversed(range(len(items))):
            if futures[i].cancel():  # still queued: run it here
                futures[i] = _run_here(fn, items[i])
        wait(futures)  # the pool's threads finish the items they took (PAR-5)
    except KeyboardInterrupt:
        for f in futures:
            f.cancel()
        raise
    return [f.result() for f in futures]


MIN_WORK_FOR_THREADS = 2**16  # PAR-6: below this much work in all, one stacked call beats handing slices out


def map_heads(fn, arrays, *, work=1, keep=None):
    """PAR-6. fn over every leading index of `arrays`, each index on its own.

    arrays: ndarrays (or None) of shape (..., m_i, n_i) whose leading dims broadcast together
    to `lead`; fn(*matrices) -> tuple of arrays (..., a_j, b_j), written for stacks as well as
    single matrices (matmul, last-axis reductions), so that slice i of fn(stacks) is fn(slice
    i): numpy's matmul runs one GEMM per slice and reduces each row alone. Returns the tuple of
    outputs with shape lead + (a_j, b_j) (None where keep[j] is false, or fn gave None).
    `work` is the cost of one slice (attention: Lq * Lk scores). If len(lead) * work is below
    MIN_WORK_FOR_THREADS, fn runs once on the broadcast stacks; otherwise one index at a time
    through map_slices (on every thread, each slice's temporaries alone). Both give the same bits.
    """
    leads = [a.shape[:-2] for a in arrays if a is not None]
    lead = leads[0] if all(s == leads[0] for s in leads) else np.broadcast_shapes(*leads)
    n = math.prod(lead)
    if n < 2 or n * work < MIN_WORK_FOR_THREADS:  # one stacked call; matmul broadcasts the stacks itself
        res = fn(*(a if a is None or a.shape[:-2] == lead else np.broadcast_to(a, lead + a.shape[-2:]) for a in arrays))
        return res if keep is None else tuple(r if k else None for r, k in zip(res, keep))
    stacks = [None if a is None else np.broadcast_to(a, lead + a.shape[-2:]) for a in arrays]
    items = list(np.ndindex(*lead))
    first = fn(*(None if a is None else a[items[0]] for a in stacks))
    outs = [
        None if r is None or (keep is not None and not keep[j]) else np.empty(lead + r.shape, r.dtype)
        for j, r in enumerate(first)
    ]

    def one(i, res=None):  # writes only index i of each output
        res = fn(*(None if a is None else a[i] for a in stacks)) if res is None else res
        for o, r in zip(outs, res):
            if o is not None:
                o[i] = r

    one(items[0], first)
    map_slices(one, items[1:])
    return tuple(outs)

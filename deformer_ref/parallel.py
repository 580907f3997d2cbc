"""Independent slices of one computation on every core (spec/parallel.md, PAR-1 .. PAR-4).

`map_slices(fn, items)` is `[fn(x) for x in items]`, run on up to `get_num_threads()` threads.
numpy releases the GIL inside its ufuncs and reductions, so slices that are pure array work
(one attention head's softmax) run side by side. Each slice is computed exactly as the loop
would compute it, so the result never depends on the number of threads or on the order in
which slices finish (PAR-2).
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

from . import _checks as C

__all__ = ["map_slices", "set_num_threads", "get_num_threads"]

_lock = threading.Lock()
_pool = None
_threads = os.cpu_count() or 1


def set_num_threads(n):
    """PAR-3. Threads map_slices may use (>= 1; 1 = the plain loop). Default: os.cpu_count()."""
    global _threads, _pool
    n = C.positive_int(n, "n")
    with _lock:
        if _pool is not None and n != _threads:
            _pool.shutdown(wait=True)
            _pool = None
        _threads = n


def get_num_threads():
    """PAR-3. The thread count map_slices uses."""
    return _threads


def _executor():
    global _pool
    with _lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=_threads, thread_name_prefix="deformer_ref")
        return _pool


def _forget_pool():  # a forked child has the pool object but none of its threads
    global _pool, _lock
    _pool, _lock = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def map_slices(fn, items):
    """PAR-1. [fn(x) for x in items], slices on up to get_num_threads() threads, results in order.

    fn may read shared inputs and write only its own part of a shared output (as one
    attention head writes out[i]); slices must not depend on each other.
    An exception in any slice is raised here, as the loop would raise it.
    """
    items = list(items)
    if _threads == 1 or len(items) < 2 or threading.current_thread().name.startswith("deformer_ref"):
        return [fn(x) for x in items]  # one thread, one slice, or already inside a slice
    return list(_executor().map(fn, items))

"""Shared timing helpers for the benchmark scripts."""

import time
import tracemalloc


def best(fn, reps):
    """The fastest of `reps` runs of fn(), in seconds."""
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def best_pair(fa, fb, reps, block=3):
    """The fastest run of fa and of fb, in seconds, timed in alternating blocks of `block` warm runs.

    Alternating blocks give both functions the same share of the machine's slow and fast spells
    (on a shared VM these last seconds), so the ratio is not skewed by when each was timed.
    """
    ta, tb = [], []
    for _ in range(max(1, reps // block)):
        ta.append(best(fa, block))
        tb.append(best(fb, block))
    return min(ta), min(tb)


def peak_mb(fn):
    """Peak memory traced by tracemalloc (numpy reports its buffers to it) during fn(), in MiB."""
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20

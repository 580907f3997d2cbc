"""Shared timing helper for the benchmark scripts."""
import time


def best(fn, reps):
    """The fastest of `reps` runs of fn(), in seconds."""
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)

"""Shared timing helper of the benchmark scripts: median of repeats and the spread."""

import time

import jax


def median_time(fn, repeats):
    """(median seconds, (min, max), last result) of `repeats` calls of fn (blocked until ready)."""
    import numpy as np

    ts, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), (min(ts), max(ts)), out

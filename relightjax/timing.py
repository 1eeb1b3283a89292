"""One timing helper for benchmarks, the demo, the experiment runner and the reference experiments.

Every timed call ends with ``jax.block_until_ready`` (JAX dispatches asynchronously: without it
a timer measures the dispatch, not the work); the first ``warmup`` calls compile and are timed
apart (``compile_s``). Absolute times on a shared machine are noise: report ratios against a peer
measured in the same run.
"""

from __future__ import annotations

import math
import time

__all__ = ["time_calls", "timed_calls"]


def timed_calls(fn, n: int, *, warmup: int = 1, budget_s: float = math.inf):
    """``(first_result, stats)``: ``warmup`` untimed-apart calls (compile; the first one's result
    is returned, or that of the first timed call when ``warmup == 0``), then ``n`` timed calls, or
    fewer (at least 2) once the timed calls have taken ``budget_s`` seconds. ``stats``: ``median_ms``,
    ``min_ms``, ``max_ms``, ``n`` and, with a warm-up, ``compile_s`` (the warm-up calls' total)."""
    import jax
    import numpy as np

    out, first = None, True
    t0 = time.perf_counter()
    for _ in range(max(int(warmup), 0)):
        r = jax.block_until_ready(fn())
        if first:
            out, first = r, False
    compile_s = time.perf_counter() - t0
    ts = []
    for i in range(max(int(n), 1)):
        if i >= 2 and sum(ts) > budget_s:
            break
        t0 = time.perf_counter()
        r = jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
        if first:
            out, first = r, False
    ms = np.asarray(ts) * 1e3
    stats = {"median_ms": float(np.median(ms)), "min_ms": float(ms.min()), "max_ms": float(ms.max()),
             "n": int(ms.size)}
    if warmup > 0:
        stats = {"compile_s": compile_s, **stats}
    return out, stats


def time_calls(fn, n: int, *, warmup: int = 1, budget_s: float = math.inf) -> dict:
    """The ``stats`` of :func:`timed_calls` (``compile_s``, ``median_ms``, ``min_ms``, ``max_ms``, ``n``)."""
    return timed_calls(fn, n, warmup=warmup, budget_s=budget_s)[1]

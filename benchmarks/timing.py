"""Wall-clock timing shared by the benchmarks."""

from __future__ import annotations

import time


def best_time(fn, repeat: int, warmup: bool = True) -> float:
    """The shortest of ``repeat`` wall-clock runs of ``fn()`` in seconds (after one untimed run when ``warmup``)."""
    if warmup:
        fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best

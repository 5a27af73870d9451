"""Timing helper shared by the speed scripts."""

from __future__ import annotations

import time


def best_time(fn, repeat: int = 5) -> float:
    """Best wall time (s) of ``repeat`` calls: the least disturbed by other jobs on the machine."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best

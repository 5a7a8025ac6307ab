"""Shared timing helpers of the benchmark scripts: the times of repeated runs, their median."""

from __future__ import annotations

import statistics
import time
from typing import Callable


def sample_seconds(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> list[float]:
    """Wall time [s] of each of ``repeats`` runs of ``fn()`` after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def median_seconds(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> float:
    """Median wall time [s] of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    return statistics.median(sample_seconds(fn, repeats, warmup))

"""Timing helpers shared by the benchmark scripts: medians and spreads, never single runs."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def median_iqr(samples: list[float]) -> tuple[float, float]:
    """Median and interquartile range of ``samples``."""
    q1, _, q3 = statistics.quantiles(samples, n=4)
    return statistics.median(samples), q3 - q1


def per_call_us(f: Callable[[], object], repeats: int, inner: int = 200) -> tuple[float, float]:
    """Median and interquartile range of one call of ``f`` [µs] over ``repeats`` batches."""
    f()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            f()
        samples.append((time.perf_counter() - start) / inner * 1e6)
    return median_iqr(samples)

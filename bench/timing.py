"""Timing helpers shared by the benchmark scripts: medians and spreads, never single runs."""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path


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


def ilc_pin_command() -> list[str]:
    """``ilc-pin`` beside this Python (a virtualenv need not be activated), else ``-m``."""
    script = Path(sys.executable).with_name("ilc-pin")
    return [str(script)] if script.exists() else [sys.executable, "-m", "ilc_pin"]


def wall_seconds(args: list[str]) -> float:
    """Wall time of one command run to its end [s] (it must succeed)."""
    start = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True)
    return time.perf_counter() - start

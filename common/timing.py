"""Timing helpers for the benchmark commands (wall-clock and CPU medians; benchmarks, never tests)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def timed(fn: Callable[[], object], repeat: int, warmup: int = 2) -> list[float]:
    """Run ``fn`` ``warmup`` times untimed, then ``repeat`` times; each run's wall time [ms]."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def timed_each(fn: Callable[[int], object], n: int) -> tuple[list[float], list[float]]:
    """Call ``fn(i)`` for i in 0..n-1; each call's wall time and this thread's CPU time [ms] (the CPU
    time leaves out waiting for a core while other processes compete for it)."""
    wall, cpu = [], []
    for i in range(n):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn(i)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return wall, cpu


def ms_since(t0: float) -> float:
    """Milliseconds since ``t0``, a ``time.perf_counter()`` reading."""
    return (time.perf_counter() - t0) * 1e3


def median(xs: list[float]) -> float:
    """Median of ``xs``."""
    return float(np.median(xs))


def percentile(xs: list[float], q: float) -> float:
    """The ``q``-th percentile (0-100) of ``xs``."""
    return float(np.percentile(xs, q))

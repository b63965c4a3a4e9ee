"""What every benchmark module returns, and small timing helpers.

A benchmark module is `benchmarks/bench_<area>.py` with a function `run()` that returns
a list of `Figure`. Each figure is measured together with its baseline in the same run
(these machines are noisy), and `benchmarks/run.py` reports the ratio value / baseline.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


@dataclass
class Figure:
    """One measured figure and the baseline it is compared with.

    name: what was measured; value, unit: the measurement; baseline: what it is
    compared with (label) and baseline_value (same unit); target: the aim in words,
    e.g. "< 500 us"; note: how it was measured or what bounds it.
    """

    name: str
    value: float
    unit: str
    baseline: str = ""
    baseline_value: float | None = None
    target: str = ""
    note: str = ""

    @property
    def ratio(self) -> float | None:
        """value / baseline_value, or None without a baseline."""
        if self.baseline_value in (None, 0):
            return None
        return self.value / self.baseline_value


def time_calls(fn, repeat: int) -> np.ndarray:
    """Wall time in seconds of `repeat` calls of fn(), one entry a call."""
    out = np.empty(repeat)
    for i in range(repeat):
        start = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - start
    return out


def percentiles_us(seconds: np.ndarray) -> dict[str, float]:
    """Median, p95 and max of a sample of durations, in microseconds."""
    us = np.asarray(seconds) * 1e6
    return {"median": float(np.median(us)), "p95": float(np.percentile(us, 95)), "max": float(us.max())}

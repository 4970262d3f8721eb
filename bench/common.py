"""Shared helpers for benchmarks: timing loops and the one-line result format.

Every benchmark reports a figure next to a baseline measured in the same run, as a ratio, because
these machines are shared and noisy: absolute times mean little, ratios travel.
"""
from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Callable


@dataclass
class Result:
    """One benchmark line: `name: figure unit (baseline: b unit) ratio x [goal]`."""

    name: str
    figure: float
    unit: str
    baseline: float
    baseline_name: str
    ratio: float
    goal: str = ""
    note: str = ""

    def line(self) -> str:
        goal = f"  goal {self.goal}" if self.goal else ""
        note = f"  ({self.note})" if self.note else ""
        return (
            f"{self.name:<48} {self.figure:12.4g} {self.unit:<10} "
            f"baseline[{self.baseline_name}] {self.baseline:10.4g}  ratio {self.ratio:6.3f}x{goal}{note}"
        )


def time_calls(fn: Callable[[], object], repeat: int, warmup: int = 3) -> list[float]:
    """Seconds per call of `fn`, `repeat` samples after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return samples


def median(samples: list[float]) -> float:
    return statistics.median(samples)


def percentile(samples: list[float], q: float) -> float:
    ordered = sorted(samples)
    index = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return ordered[index]

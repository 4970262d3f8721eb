"""Shared helpers for benchmarks: interleaved timing of a subject and its baseline, and the result line.

Every benchmark reports a figure next to a baseline measured the same way in the same run, as a
ratio, because these machines are shared and noisy: absolute times mean little, ratios travel.
`interleaved` takes the two sample lists in alternation (ABBA...), so a burst of load elsewhere
falls on both rather than on one; `compare` makes the `Result`, whose line shows both medians, the
ratio of medians and the spread (p25-p75) of each, so a reader sees how far the figure can be
trusted. A figure is never compared with a number copied from a card, a budget or another run.
"""
from __future__ import annotations

import os
import statistics
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable


@dataclass
class Result:
    """One benchmark line: `name: figure unit (baseline: b unit) ratio x [goal] [spread]`."""

    name: str
    figure: float
    unit: str
    baseline: float
    baseline_name: str
    ratio: float
    goal: str = ""
    note: str = ""
    spread: str = ""  # e.g. "p25-p75 1.21-1.40 vs 0.98-1.02 ms" (see `compare`)

    def line(self) -> str:
        goal = f"  goal {self.goal}" if self.goal else ""
        spread = f"  [{self.spread}]" if self.spread else ""
        note = f"  ({self.note})" if self.note else ""
        return (
            f"{self.name:<48} {self.figure:12.4g} {self.unit:<10} "
            f"baseline[{self.baseline_name}] {self.baseline:10.4g}  ratio {self.ratio:6.3f}x{goal}{spread}{note}"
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


def interleaved(subject: Callable[[], object], baseline: Callable[[], object], rounds: int,
                warmup: int = 2) -> tuple[list[float], list[float]]:
    """Seconds per call of `subject` and of `baseline`, one of each per round, in ABBA order.

    Alternating which goes first cancels what running second costs or gains (a warm cache, a
    collection triggered by the other); `warmup` untimed rounds first.
    """
    found = in_rounds({"subject": subject, "baseline": baseline}, rounds, warmup)
    return found["subject"], found["baseline"]


def in_rounds(calls: dict[str, Callable[[], object]], rounds: int, warmup: int = 2) -> dict[str, list[float]]:
    """Seconds per call of each of `calls`, each called once per round, the order reversed every
    other round (ABC CBA ...), so that all of them see the same moments of the machine's load."""
    items = list(calls.items())
    for _ in range(warmup):
        for _name, fn in items:
            fn()
    samples: dict[str, list[float]] = {name: [] for name in calls}
    clock = time.perf_counter
    for index in range(rounds):
        for name, fn in (items if index % 2 == 0 else items[::-1]):
            start = clock()
            fn()
            samples[name].append(clock() - start)
    return samples


def spread_text(subject: list[float], baseline: list[float], scale: float, unit: str) -> str:
    """`p25-p75 S25-S75 vs B25-B75 unit`, both scaled by `scale`."""
    def quartiles(samples: list[float]) -> str:
        return f"{percentile(samples, 25) * scale:.4g}-{percentile(samples, 75) * scale:.4g}"

    return f"p25-p75 {quartiles(subject)} vs {quartiles(baseline)} {unit}"


def compare(name: str, subject: list[float], baseline: list[float], baseline_name: str, *, scale: float = 1e3,
            unit: str = "ms", goal: str = "", note: str = "") -> Result:
    """The `Result` of two sample lists (seconds): medians scaled to `unit`, their ratio, the spread."""
    figure, base = median(subject) * scale, median(baseline) * scale
    return Result(name, figure, unit, base, baseline_name, figure / base if base else float("inf"), goal=goal,
                  note=note, spread=spread_text(subject, baseline, scale, unit))


def median(samples: list[float]) -> float:
    return statistics.median(samples)


def percentile(samples: list[float], q: float) -> float:
    ordered = sorted(samples)
    index = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return ordered[index]


@contextmanager
def home_with_agents(agents: list[str]) -> Iterator[Path]:
    """A temporary AGENTPKG_HOME (no AGENTPKG_REGISTRY) whose embedded registry holds the shipped `agents`."""
    root = Path(__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory() as home:
        os.environ["AGENTPKG_HOME"] = home
        os.environ.pop("AGENTPKG_REGISTRY", None)
        from agentpkg.client.registry import open_registry

        with open_registry() as registry:
            for name in agents:
                registry.publish(root / "agents" / name)
        yield Path(home)

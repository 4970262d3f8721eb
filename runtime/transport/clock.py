"""The run's clocks (`runtime.transport.base.Clock`): simulated time as fast as it goes, or paced.

Every transport steps the world one tick at a time on simulated time (the world owns it: a tick is
one world step), so a run is deterministic whatever its clock. The clock only decides when a tick
may start: `SimulatedClock` at once (quiet ticks may then run in one go), `WallClock`
(`--realtime`) once the wall clock since the episode began has caught up with the tick.
"""
from __future__ import annotations

import time


class SimulatedClock:
    """Ticks as fast as the nodes step: nothing waits, nothing is bounded."""

    paced = False

    def begin(self, hz: float) -> None:
        pass

    def wait(self, tick: int) -> None:
        pass

    def budget_us(self, tick: int) -> float | None:
        return None


class WallClock:
    """`--realtime`: tick n starts n / hz seconds after the episode began, not earlier."""

    paced = True

    def __init__(self):
        self.origin, self.hz = time.perf_counter(), 1.0

    def begin(self, hz: float) -> None:
        self.origin, self.hz = time.perf_counter(), hz

    def wait(self, tick: int) -> None:
        ahead = tick / self.hz - (time.perf_counter() - self.origin)
        if ahead > 0:
            time.sleep(ahead)

    def budget_us(self, tick: int) -> float | None:
        return (self.origin + (tick + 1) / self.hz - time.perf_counter()) * 1e6


def clock_for(realtime: bool) -> SimulatedClock | WallClock:
    return WallClock() if realtime else SimulatedClock()

"""A third transport, registered the way a pip-installed package registers one (tests/test_transports.py).

It runs every node in this process through the scheduler, on a clock of its own that follows the
run's clock tick by tick and counts what it saw, and it reports those counts: a registry entry plus
an implementation of `runtime.transport.base.Transport`, with no branch for it in the runtime.
"""
from __future__ import annotations

import contextlib

from agentpkg.runtime.transport.base import RunOptions, TransportInfo


class CountingClock:
    """Follows another clock tick by tick (`paced`: no quiet ticks run in one go) and counts them."""

    paced = True

    def __init__(self, inner):
        self.inner, self.episodes, self.ticks = inner, 0, 0

    def begin(self, hz: float) -> None:
        self.episodes += 1
        self.inner.begin(hz)

    def wait(self, tick: int) -> None:
        self.ticks += 1
        self.inner.wait(tick)

    def budget_us(self, tick: int) -> float | None:
        return self.inner.budget_us(tick)


class Counted:
    def __init__(self, loaded, clock: CountingClock):
        from agentpkg.runtime.scheduler import Scheduler

        self.clock = clock
        self.scheduler = Scheduler(loaded.built, clock=clock)

    def run_episode(self, episode, on_tick=None):
        return self.scheduler.run_episode(episode, on_tick)

    def report(self) -> dict:
        return {"kind": "counted", "episodes": self.clock.episodes, "ticks": self.clock.ticks}


@contextlib.contextmanager
def open_counted(loaded, options: RunOptions):
    yield Counted(loaded, CountingClock(options.clock))


TRANSPORT = TransportInfo(name="counted", summary="in this process, every tick counted (a test's plugin)",
                          supports=frozenset(), open=open_counted)
NOT_A_TRANSPORT = "a string where a TransportInfo belongs"

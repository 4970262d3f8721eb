"""The in-process transport: every node steps in this process, on the scheduler's latched bus.

The default. Starting it builds nothing more (the stack is built when it is loaded); messages are
latched values on `runtime.scheduler.Bus`; stopping it leaves nothing behind, since nothing else
was started. It alone runs with the world here, so it supports `--gif` and `--perturb`; `--record` taps its bus
(`runtime.recording.feeds.BusTap`).
"""
from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Iterator

from agentpkg.runtime.transport.base import RunOptions, TransportInfo

if TYPE_CHECKING:
    from agentpkg.runtime.scheduler import Scheduler
    from agentpkg.runtime.session import LoadedStack


@contextlib.contextmanager
def open_inprocess(loaded: LoadedStack, options: RunOptions) -> Iterator[Scheduler]:
    from agentpkg.runtime.scheduler import Scheduler

    on_bus = None
    if options.recorder is not None:
        from agentpkg.runtime.recording.feeds import BusTap

        on_bus = BusTap(options.recorder).attach
    yield Scheduler(loaded.built, clock=options.clock, perturbation=options.perturbation, on_bus=on_bus)


TRANSPORT = TransportInfo(
    name="inprocess",
    summary="every node in this process (the default)",
    supports=frozenset({"gif", "perturbations", "record"}),
    open=open_inprocess,
)

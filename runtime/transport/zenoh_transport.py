"""The Zenoh transport: every node its own OS process (or host), driven in lockstep by a coordinator.

`open_zenoh` starts the coordinator (`runtime.transport.coordinator`) with a live start-up table
per node, and stops every node process on leaving, however the run ends. Nodes may run on other
hosts (`--external`, a node's `host`, `--listen`); the world is in another process, so `--gif`
and `--perturb` are not supported. docs/multiprocess.md describes it.
"""
from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

from agentpkg.runtime.transport.base import RunOptions, TransportInfo

if TYPE_CHECKING:
    from agentpkg.runtime.session import LoadedStack
    from agentpkg.runtime.transport.coordinator import Coordinator


@contextlib.contextmanager
def open_coordinated(loaded: LoadedStack, options: RunOptions, bus: str = "zenoh") -> Iterator[Coordinator]:
    """A started coordinator on `bus` (runtime.transport.bus), with a live start-up row per node."""
    from agentpkg.runtime.transport.coordinator import zenoh_coordinator
    from agentpkg.runtime.transport.startup_view import startup_view

    with contextlib.ExitStack() as scope:
        shown = options.show_progress and options.console is not None
        with startup_view(options.console, enabled=shown) as view:  # a row per node until all are up
            coordinator = scope.enter_context(zenoh_coordinator(
                loaded, clock=options.clock, listen=options.listen, external=options.external,
                status=view.update, gui=options.gui, say=options.say, recorder=options.recorder, bus=bus))
        yield coordinator


def open_zenoh(loaded: LoadedStack, options: RunOptions) -> contextlib.AbstractContextManager[Coordinator]:
    return open_coordinated(loaded, options)


def prestart(stack_path: Path, gui: bool) -> None:
    """The node launcher starts importing and loading while `runtime run` loads and checks the stack."""
    from agentpkg.runtime.transport import launcher

    launcher.prestart(stack_path, gui)


TRANSPORT = TransportInfo(
    name="zenoh",
    summary="every node its own process over Zenoh, on this host or others (docs/multiprocess.md)",
    supports=frozenset({"external", "listen", "record"}),
    open=open_zenoh,
    prestart=prestart,
)

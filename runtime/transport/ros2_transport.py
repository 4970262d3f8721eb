"""The ROS 2 transport: every node its own process and ROS 2 node, in the same lockstep as Zenoh.

`runtime run STACK --transport ros2` starts the coordinator (`runtime.transport.coordinator`) on
the ROS 2 bus (`runtime.transport.ros2_bus`): the node processes are forked by the same launcher,
driven by the same rounds (`runtime.transport.rounds`, `runtime.scheduler.TickPlan`), so every
decision equals the in-process run's; only the bus differs. Each process is a ROS 2 node
`/STACK/NODE` on `use_sim_time`, each wired output a topic, and the world publishes `/clock`.
Discovery is DDS's, in this process's `ROS_DOMAIN_ID` (`ROS_AUTOMATIC_DISCOVERY_RANGE` bounds
it): `--external NODE` waits for a node started by hand with
`runtime ros2 node NODE --stack STACK` (or by a launch file running that command), on this host
or any other the domain reaches. docs/ros2.md describes it.
"""
from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Iterator

from agentpkg.runtime.transport.base import RunOptions, TransportInfo
from agentpkg.runtime.transport.zenoh_transport import prestart

if TYPE_CHECKING:
    from agentpkg.runtime.session import LoadedStack
    from agentpkg.runtime.transport.coordinator import Coordinator


@contextlib.contextmanager
def open_ros2(loaded: LoadedStack, options: RunOptions) -> Iterator[Coordinator]:
    from agentpkg.runtime.transport.bus import ROS2_ENDPOINT
    from agentpkg.runtime.transport.coordinator import zenoh_coordinator
    from agentpkg.runtime.transport.ros2_bus import check_rclpy
    from agentpkg.runtime.transport.startup_view import startup_view

    check_rclpy()
    with contextlib.ExitStack() as scope:
        shown = options.show_progress and options.console is not None
        with startup_view(options.console, enabled=shown) as view:
            coordinator = scope.enter_context(zenoh_coordinator(
                loaded, clock=options.clock, external=options.external, status=view.update, gui=options.gui,
                say=options.say, recorder=options.recorder, bus=ROS2_ENDPOINT))
        yield coordinator


TRANSPORT = TransportInfo(
    name="ros2",
    summary="every node its own process and ROS 2 node over DDS, in lockstep on /clock (docs/ros2.md)",
    supports=frozenset({"external", "record"}),
    open=open_ros2,
    prestart=prestart,
)

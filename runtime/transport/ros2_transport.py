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
from typing import TYPE_CHECKING

from agentpkg.runtime.transport.base import RunOptions, TransportInfo
from agentpkg.runtime.transport.zenoh_transport import open_coordinated, prestart

if TYPE_CHECKING:
    from agentpkg.runtime.session import LoadedStack
    from agentpkg.runtime.transport.coordinator import Coordinator


def open_ros2(loaded: LoadedStack, options: RunOptions) -> contextlib.AbstractContextManager[Coordinator]:
    from agentpkg.runtime.transport.bus import ROS2_ENDPOINT
    from agentpkg.runtime.transport.ros2_bus import check_rclpy

    check_rclpy()
    return open_coordinated(loaded, options, bus=ROS2_ENDPOINT)


TRANSPORT = TransportInfo(
    name="ros2",
    summary="every node its own process and ROS 2 node over DDS, in lockstep on /clock (docs/ros2.md)",
    supports=frozenset({"external", "record"}),
    open=open_ros2,
    prestart=prestart,
)

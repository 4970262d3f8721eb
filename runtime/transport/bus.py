"""The bus a multi-process run talks over: named byte channels, whatever carries them.

The lockstep machinery (`coordinator`, `control_link`, `node_process`, `rounds`) needs four things
from a network, and nothing else: a reliable, ordered, blocking-on-congestion `publisher(key)`
whose `matched()` says its subscribers are there; a `subscribe(key, callback)` that hands over
each message's bytes and whose `matched()` says a publisher is known to it (a node is ready only
when both ends of each of its wires know each other: a DDS message sent before the reader knows
the writer waits for a retransmission, seconds); best-effort `lossy` channels for heartbeats; and, where the
network has them, liveliness tokens (`token(key)`, `watch(keys, on_gone)`) that say at once when a
process went away (without them, the watchdog's heartbeat timeout says so within a second).
`advance_clock(t)` tells the bus the world's simulated time (ROS 2 publishes `/clock`; Zenoh has
no such convention).

A run's endpoint says which bus: `tcp/HOST:PORT` (and Zenoh's other schemes) is Zenoh
(`ZenohBus`); `ros2` is ROS 2 over rclpy in this process's `ROS_DOMAIN_ID`
(`runtime.transport.ros2_bus`). Keys are `/`-separated (`runtime.transport.wire`); each bus maps
them onto its own names.
"""
from __future__ import annotations

from typing import Callable, Protocol

ROS2_ENDPOINT = "ros2"


class Publisher(Protocol):
    def put(self, data: bytes) -> None: ...

    def matched(self) -> bool:
        """Whether at least one subscriber is known (a put before that may be lost)."""


class Subscription(Protocol):
    def matched(self) -> bool:
        """Whether a publisher is known to this subscriber (DDS discovers each side on its own)."""


class Bus(Protocol):
    def publisher(self, key: str, lossy: bool = False, subscribers: int = 1) -> Publisher:
        """`subscribers`: how many subscriptions `matched()` waits for, where the bus can count them."""

    def subscribe(self, key: str, callback: Callable[[bytes], None], lossy: bool = False) -> Subscription: ...

    def token(self, key: str) -> None:
        """Declares this process alive under `key` until the bus closes (a no-op without tokens)."""

    def watch(self, keys: dict[str, str], on_gone: Callable[[str], None]) -> None:
        """`on_gone(name)` when the token `keys[name]` is withdrawn (never, without tokens)."""

    def advance_clock(self, t: float) -> None:
        """The world's simulated time is now `t` seconds."""

    @property
    def is_open(self) -> bool: ...

    def close(self) -> None: ...


def is_ros2(endpoint: str) -> bool:
    return endpoint == ROS2_ENDPOINT


def open_bus(endpoint: str, listen: bool, name: str) -> Bus:
    """The bus `endpoint` names: this process listens there (the run's coordinator) or connects.
    `name` is this process's node name (a ROS 2 node's)."""
    if is_ros2(endpoint):
        from agentpkg.runtime.transport.ros2_bus import Ros2Bus

        return Ros2Bus(name)
    from agentpkg.runtime.transport.zenoh_session import open_session

    return ZenohBus(open_session(listen=[endpoint]) if listen else open_session(connect=[endpoint]))


class _ZenohPublisher:
    __slots__ = ("_pub", "put")

    def __init__(self, pub):
        self._pub, self.put = pub, pub.put

    def matched(self) -> bool:
        return bool(self._pub.matching_status.matching)


class _Known:
    """A Zenoh subscription: routed through the router, it has nothing to wait for."""

    @staticmethod
    def matched() -> bool:
        return True


class ZenohBus:
    """A Zenoh session as a `Bus`: keys are key expressions, tokens are liveliness tokens."""

    def __init__(self, session):
        import zenoh

        self._zenoh, self.session = zenoh, session
        self._keep: list = []  # declared subscribers and tokens live as long as the session

    def publisher(self, key: str, lossy: bool = False, subscribers: int = 1) -> _ZenohPublisher:
        # lockstep: a dropped message would stall the run, so puts block rather than drop
        control = self._zenoh.CongestionControl.DROP if lossy else self._zenoh.CongestionControl.BLOCK
        return _ZenohPublisher(self.session.declare_publisher(key, congestion_control=control))

    def subscribe(self, key: str, callback: Callable[[bytes], None], lossy: bool = False) -> _Known:
        self._keep.append(self.session.declare_subscriber(key, lambda sample: callback(sample.payload.to_bytes())))
        return _Known()

    def token(self, key: str) -> None:
        self._keep.append(self.session.liveliness().declare_token(key))

    def watch(self, keys: dict[str, str], on_gone: Callable[[str], None]) -> None:
        names = {key: name for name, key in keys.items()}
        delete = self._zenoh.SampleKind.DELETE

        def changed(sample) -> None:
            name = names.get(str(sample.key_expr))
            if name is not None and sample.kind == delete:
                on_gone(name)

        for key in keys.values():
            self._keep.append(self.session.liveliness().declare_subscriber(key, changed))

    def advance_clock(self, t: float) -> None:
        pass

    @property
    def is_open(self) -> bool:
        return not self.session.is_closed()

    def close(self) -> None:
        if self.is_open:
            self.session.close()

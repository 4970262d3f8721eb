"""ROS 2 as a `Bus` (runtime.transport.bus): one rclpy node per process, one topic per key.

A key `agentpkg/STACK/NODE/PORT` is the topic `/agentpkg/STACK/NODE/PORT`: one topic per wired
output, so one per wire source. Control keys (`agentpkg/STACK/_ctl/NODE`, `_ack`, `_hb`) start a
token with `_`, which ROS 2 tools treat as hidden topics. Every message is a
`std_msgs/msg/UInt8MultiArray` (published and taken serialized) holding the bytes the Zenoh
transport sends (docs/wire-format.md): the data header carries the episode, sequence number and
simulated time that lockstep needs and that no standard message has; `runtime run --record` writes the same wires as their standard
messages (docs/recording.md), which is what Foxglove and `ros2 bag` show.

QoS: data and control are RELIABLE, KEEP_ALL, VOLATILE: lockstep waits for every message, so
none may be dropped or replaced by a newer one (Zenoh's BLOCK congestion control); heartbeats are
BEST_EFFORT, depth 1: only the latest matters and a lost one costs nothing.

Each process is a ROS 2 node in the namespace `/STACK` (the coordinator `agentpkg_coordinator`),
with `use_sim_time` set: the world's process publishes `rosgraph_msgs/msg/Clock` on `/clock` after
each step (`advance_clock`), kept monotonic across episodes (each episode's time starts where the
last one ended, as a bag's time line must). rclpy runs in its own context with no signal handlers
(the runtime handles SIGINT and SIGTERM itself) and an executor thread that hands each message's
bytes to the callback. ROS 2 has no liveliness tokens here: a process that goes away is found by
its heartbeat (within a second) or, when local, by its exit.
"""
from __future__ import annotations

import re
import struct
import threading
from typing import Callable

from agentpkg.manifests.errors import ConfigError

_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
CLOCK_TOPIC = "/clock"


def topic_of(key: str) -> str:
    """The ROS 2 topic of a bus key; ConfigError for a key part that is not a ROS 2 name token."""
    for part in key.split("/"):
        if not _TOKEN.match(part):
            raise ConfigError(f"'{part}' (in '{key}') cannot be part of a ROS 2 topic name",
                              hint="Over ROS 2, stack and node names use letters, digits and '_' only "
                                   "(no '.' or '-'), and do not start with a digit.")
    return "/" + key


def check_rclpy(what: str = "--transport ros2") -> None:
    """ConfigError saying how to get ROS 2 when rclpy or the standard messages cannot be imported."""
    try:
        import rclpy  # noqa: F401
        import std_msgs.msg  # noqa: F401
    except ImportError as error:
        raise ConfigError(f"{what} needs ROS 2's Python client (rclpy) and std_msgs, which cannot be imported "
                          f"({error})", hint="Install the extra (pip install 'agentpkg[ros2]'), or source your own "
                                             "ROS 2 Jazzy before running (docs/ros2.md).") from None


# A UInt8MultiArray with an empty layout, serialized (CDR, little-endian): the encapsulation
# header, no dims, data_offset 0, then the data's length and bytes. Publishing and taking these
# bytes as they are (rclpy's serialized publish and raw subscriptions) skips building a Python
# message of every byte: a lockstep round is a few dozen messages.
_CDR_HEAD = b"\x00\x01\x00\x00" + bytes(8)
_LENGTH = struct.Struct("<I")


def _serialized(data: bytes) -> bytes:
    return b"".join((_CDR_HEAD, _LENGTH.pack(len(data)), data))


def _payload(raw: bytes, cls) -> bytes:
    """The data of a serialized UInt8MultiArray: read in place when its layout is empty (ours),
    else deserialized (another publisher's)."""
    if len(raw) >= 16 and raw.startswith(_CDR_HEAD):
        (size,) = _LENGTH.unpack_from(raw, 12)
        if len(raw) >= 16 + size:
            return raw[16:16 + size]
    from rclpy.serialization import deserialize_message

    return deserialize_message(raw, cls).data.tobytes()


class _Publisher:
    __slots__ = ("_pub", "_wanted")

    def __init__(self, pub, wanted: int):
        self._pub, self._wanted = pub, wanted

    def put(self, data: bytes) -> None:
        self._pub.publish(_serialized(data))

    def matched(self) -> bool:
        return self._pub.get_subscription_count() >= self._wanted


class _Subscription:
    __slots__ = ("_sub",)

    def __init__(self, sub):
        self._sub = sub

    def matched(self) -> bool:
        return self._sub.get_publisher_count() > 0


class Ros2Bus:
    def __init__(self, name: str, sim_time: bool = True):
        """`name`: "STACK/NODE", this process's ROS 2 node (node NODE in namespace /STACK)."""
        check_rclpy()
        import rclpy
        from rclpy.parameter import Parameter
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import UInt8MultiArray

        namespace, _, node = name.rpartition("/")
        topic_of(f"{namespace}/{node}")
        self._rclpy, self._bytes = rclpy, UInt8MultiArray
        self.reliable = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL,
                                   durability=DurabilityPolicy.VOLATILE, depth=0)
        self.lossy = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=1)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(node, namespace="/" + namespace if namespace else None, context=self.context,
                                      parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, sim_time)])
        self.executor = _executor(rclpy, self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name="ros2-bus", daemon=True)
        self._thread.start()
        self._clock = None
        self._clock_base = self._clock_last = 0.0

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - the context was shut down under it: the bus is closing
            pass

    def publisher(self, key: str, lossy: bool = False, subscribers: int = 1) -> _Publisher:
        qos = self.lossy if lossy else self.reliable
        return _Publisher(self.node.create_publisher(self._bytes, topic_of(key), qos), subscribers)

    def subscribe(self, key: str, callback: Callable[[bytes], None], lossy: bool = False) -> _Subscription:
        cls = self._bytes
        return _Subscription(self.node.create_subscription(
            cls, topic_of(key), lambda raw: callback(_payload(raw, cls)), self.lossy if lossy else self.reliable,
            raw=True))

    def token(self, key: str) -> None:
        pass  # no liveliness tokens: heartbeats and process exits say when a node is gone

    def watch(self, keys: dict[str, str], on_gone: Callable[[str], None]) -> None:
        pass

    def advance_clock(self, t: float) -> None:
        if self._clock is None:
            from rosgraph_msgs.msg import Clock

            self._clock_msg = Clock
            self._clock = self.node.create_publisher(Clock, CLOCK_TOPIC, 10)
        if self._clock_base + t < self._clock_last:  # a new episode: its time goes on from the last one's end
            self._clock_base = self._clock_last
        now = self._clock_last = self._clock_base + t
        message = self._clock_msg()
        message.clock.sec, message.clock.nanosec = int(now), int(round((now % 1.0) * 1e9)) % 1_000_000_000
        self._clock.publish(message)

    @property
    def is_open(self) -> bool:
        return self.context.ok()

    def close(self) -> None:
        if not self.context.ok():
            return
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)
        self._thread.join(timeout=1.0)


def _executor(rclpy, context):
    """The single-threaded executor. (Jazzy's experimental EventsExecutor deadlocks when a
    publisher is created while it spins, which the coordinator's recorder does.)"""
    return rclpy.executors.SingleThreadedExecutor(context=context)

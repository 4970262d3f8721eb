"""The coordinator's end of the control wire (docs/wire-format.md): a control key per node, replies into one inbox.

`open` makes this process the
run's listening end of its bus (`runtime.transport.bus`: the Zenoh router, or a ROS 2 node);
`send(node, frame)` puts a control frame on the node's `_ctl` key; every reply on the node's
`_ack` key is decoded and checked to come from the node it names (a frame that does not is an
`error` in its sender's name) and put on the coordinator's inbox, in arrival order. Heartbeats
(`_hb`) and withdrawn liveliness tokens (`_alive`) are recorded for the watchdog in `beats`
(node -> last monotonic time) and `gone` (node -> why).
"""
from __future__ import annotations

import queue
import time

from agentpkg.runtime.transport import control, wire
from agentpkg.runtime.transport.bus import Bus, open_bus

COORDINATOR_NODE = "agentpkg_coordinator"  # the coordinator's name on a bus with node names (ROS 2)


class ControlLink:
    def __init__(self, stack_name: str, names: list[str], codec: control.Codec, inbox: queue.SimpleQueue):
        self.stack_name, self.names, self.codec, self.inbox = stack_name, names, codec, inbox
        self.beats: dict[str, float] = {}
        self.gone: dict[str, str] = {}
        self.bus: Bus | None = None

    def open(self, endpoint: str) -> None:
        self.bus = bus = open_bus(endpoint, listen=True, name=f"{self.stack_name}/{COORDINATOR_NODE}")
        key = lambda channel, name: wire.control_key(self.stack_name, channel, name)  # noqa: E731
        for name in self.names:
            bus.subscribe(key("_ack", name), lambda data, sender=name: self._on_ack(sender, data))
            bus.subscribe(key("_hb", name), lambda data, sender=name: self._on_beat(sender), lossy=True)
        bus.watch({name: key("_alive", name) for name in self.names}, self._on_gone)
        bus.token(key("_alive", wire.COORDINATOR))
        self.ctl = {name: bus.publisher(key("_ctl", name)) for name in self.names}

    @property
    def is_open(self) -> bool:
        return self.bus is not None and self.bus.is_open

    def send(self, name: str, frame: bytes) -> None:
        self.ctl[name].put(frame)

    def _on_ack(self, sender: str, data: bytes) -> None:
        try:
            reply = self.codec.decode(data)
        except ValueError as error:
            reply = {"op": "error", "node": sender, "error": f"sent an invalid control message: {error}"}
        if reply["node"] != sender:
            reply = {"op": "error", "node": sender, "error": f"sent a control message in the name of '{reply['node']}'"}
        self.inbox.put(reply)

    def _on_beat(self, sender: str) -> None:
        self.beats[sender] = time.monotonic()

    def _on_gone(self, name: str) -> None:
        self.gone[name] = "its session closed (liveliness token withdrawn)"

    def close(self) -> None:
        if self.is_open:
            self.bus.close()

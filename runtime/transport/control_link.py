"""The coordinator's Zenoh session: the run's router, a control key per node, replies into one inbox.

The coordinator's end of the control wire (docs/wire-format.md): `open` makes this process the
run's router on its endpoint; `send(node, frame)` puts a control frame on the node's `_ctl` key;
every reply on `_ack/*` is decoded and checked to come from the node it names (a frame that does
not is an `error` in its sender's name) and put on the coordinator's inbox, in arrival order.
Heartbeats (`_hb/*`) and withdrawn liveliness tokens (`_alive/*`) are recorded for the watchdog
in `beats` (node -> last monotonic time) and `gone` (node -> why).
"""
from __future__ import annotations

import queue
import time

import zenoh

from agentpkg.runtime.transport import control, wire
from agentpkg.runtime.transport.zenoh_session import open_session


class ControlLink:
    def __init__(self, stack_name: str, names: list[str], codec: control.Codec, inbox: queue.SimpleQueue):
        self.stack_name, self.names, self.codec, self.inbox = stack_name, names, codec, inbox
        self.beats: dict[str, float] = {}
        self.gone: dict[str, str] = {}
        self.session: zenoh.Session | None = None

    def open(self, endpoint: str) -> None:
        self.session = session = open_session(listen=[endpoint])
        root = f"{wire.ROOT}/{self.stack_name}"
        self._subs = [
            session.declare_subscriber(f"{root}/_ack/*", self._on_ack),
            session.declare_subscriber(f"{root}/_hb/*", self._on_beat),
            session.liveliness().declare_subscriber(f"{root}/_alive/*", self._on_liveliness),
        ]
        self.token = session.liveliness().declare_token(wire.control_key(self.stack_name, "_alive", wire.COORDINATOR))
        self.ctl = {name: session.declare_publisher(wire.control_key(self.stack_name, "_ctl", name),
                                                    congestion_control=zenoh.CongestionControl.BLOCK)
                    for name in self.names}

    @property
    def is_open(self) -> bool:
        return self.session is not None and not self.session.is_closed()

    def send(self, name: str, frame: bytes) -> None:
        self.ctl[name].put(frame)

    def _on_ack(self, sample: zenoh.Sample) -> None:
        sender = str(sample.key_expr).rsplit("/", 1)[1]
        try:
            reply = self.codec.decode(sample.payload.to_bytes())
        except ValueError as error:
            reply = {"op": "error", "node": sender, "error": f"sent an invalid control message: {error}"}
        if reply["node"] != sender:
            reply = {"op": "error", "node": sender, "error": f"sent a control message in the name of '{reply['node']}'"}
        self.inbox.put(reply)

    def _on_beat(self, sample: zenoh.Sample) -> None:
        self.beats[str(sample.key_expr).rsplit("/", 1)[1]] = time.monotonic()

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[1]
        if sample.kind == zenoh.SampleKind.DELETE and name in self.names:
            self.gone[name] = "its Zenoh session closed (liveliness token withdrawn)"

    def close(self) -> None:
        if self.is_open:
            self.session.close()

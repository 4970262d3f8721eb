"""How each transport hands a recording its messages: a tap on the in-process bus, one on the wires.

- `BusTap` (in process): each episode's bus (`runtime.scheduler.Bus`, or a perturbed one) publishes
  as before, then every wired output's value is kept, and written once its tick is over. The
  scheduler attaches it only when recording (`Scheduler(on_bus=...)`): an unrecorded run pays nothing.
- `WireTap` (a node per process): the coordinator's process subscribes, on the run's bus
  (`runtime.transport.bus`: Zenoh or ROS 2), to every wired output's data key itself and decodes
  the wire format (`runtime.transport.wire`), the very data the nodes exchange; the receiving
  thread only keeps the bytes. When an episode ends, `settle` waits until every message its nodes
  said they published has arrived, then writes them.

Both hand the recorder (output, time, sequence number, value) and it writes them in one order
(`Recorder.write`), so a run records the same file in process and over node processes.
"""
from __future__ import annotations

import struct
import threading
import time
from typing import TYPE_CHECKING, Callable

import numpy as np

from agentpkg.manifests.errors import RuntimeFailure
from agentpkg.runtime.transport import control, wire

if TYPE_CHECKING:
    from agentpkg.runtime.recording.recorder import Key, Recorder
    from agentpkg.runtime.scheduler import Bus

SETTLE_S = 10.0  # how long an ended episode's messages may take to reach the recording


class BusTap:
    """Keeps what a bus publishes on wired outputs during a tick and writes it when the next tick's
    messages begin (or the episode ends), so a tick's messages are ordered as for every transport."""

    def __init__(self, recorder: Recorder):
        self.recorder = recorder
        self.tick: list = []  # (key, t, seq, value) of the tick being published
        self.seq: dict = {}
        recorder.settles.append(self.flush)

    def attach(self, bus: Bus) -> None:
        """Records what `bus` publishes on wired outputs, after its own checks (a refused value ends
        the episode unrecorded)."""
        publish, topics, hz, tick, seq = bus.publish, self.recorder.topics, self.recorder.tick_hz, self.tick, self.seq
        seq.clear()

        def publish_and_record(node: str, outputs: dict) -> None:
            publish(node, outputs)
            t = bus.now / hz
            if tick and tick[-1][1] != t:
                self.flush()
            for port, value in outputs.items():
                key = (node, port)
                if key in topics:
                    seq[key] = seq.get(key, 0) + 1
                    tick.append((key, t, seq[key], np.array(value)))  # a copy: a node may reuse its buffer

        bus.publish = publish_and_record  # type: ignore[method-assign]

    def flush(self) -> None:
        self.recorder.write(self.tick)
        self.tick.clear()


class WireTap:
    """What the node processes put on the wired outputs' data keys, written when each episode ends.

    Complete by construction, on any bus: every node's DONE frames (on its `_ack` key, which the tap
    reads too) say the sequence number each output reached, and `settle` waits until that many
    messages of the episode arrived on each key, after a round every node answers (so the tap has
    seen every DONE before it: one key's messages arrive in order). A bus that keeps order across
    keys (Zenoh, one link per process) has them all by then; ROS 2 (a topic per key) may need a
    moment more. Past `SETTLE_S` it raises, naming the topics short of messages.
    """

    def __init__(self, recorder: Recorder, stack_name: str, bus, codec: control.Codec,
                 round_trip: Callable[[], object]):
        self.recorder, self.codec, self.round_trip = recorder, codec, round_trip
        self.readers = {key: wire.PortReader(topic.port, topic.name, topic.port, ".".join(key))
                        for key, topic in recorder.topics.items()}
        self.arrived: list[tuple[Key, bytes]] = []  # appended by the bus's receiving threads
        self.received: dict[tuple[int, Key], int] = {}  # (episode, key) -> messages arrived
        self.announced: dict[tuple[int, Key], int] = {}  # (episode, key) -> the seq its node's DONE said
        self.answers: dict[str, int] = {}  # node -> stats replies seen (one per settle)
        self.settled = 0
        self.names = codec.t.names
        self._changed = threading.Condition()
        self.subscriptions = {
            **{".".join(key): bus.subscribe(wire.data_key(stack_name, *key), lambda data, key=key: self._on_data(key, data))
               for key in recorder.topics},
            **{f"{name}'s replies": bus.subscribe(wire.control_key(stack_name, "_ack", name), self._on_reply)
               for name in self.names}}
        recorder.settles.append(self.settle)

    def wait_connected(self, timeout_s: float = 10.0) -> None:
        """Returns once every subscription knows its publisher (at once on Zenoh; DDS discovers each
        end on its own, and what a node puts before it knows the tap is not recorded)."""
        deadline = time.monotonic() + timeout_s
        waiting = list(self.subscriptions)
        while waiting:
            waiting = [what for what in waiting if not self.subscriptions[what].matched()]
            if waiting and time.monotonic() > deadline:
                raise RuntimeFailure(f"--record: no publisher found within {timeout_s:g} s for {', '.join(waiting)}")
            time.sleep(0.002)

    def _on_data(self, key: Key, data: bytes) -> None:
        try:
            episode = wire.HEADER.unpack_from(data)[5]
        except struct.error:
            episode = -1  # decoded (and refused, naming the topic) when the episode settles
        with self._changed:
            self.arrived.append((key, data))
            self.received[episode, key] = self.received.get((episode, key), 0) + 1
            self._changed.notify_all()

    def _on_reply(self, data: bytes) -> None:
        try:
            reply = self.codec.decode(data)
        except ValueError:
            return  # the coordinator reads the same frame and stops the run naming its sender
        with self._changed:
            if reply["op"] == "done":
                for port, (seq, *_) in reply["published"].items():
                    key = (reply["node"], port)
                    if key in self.readers and seq > self.announced.get((reply["episode"], key), 0):
                        self.announced[reply["episode"], key] = seq
            elif reply["op"] == "stats":
                self.answers[reply["node"]] = self.answers.get(reply["node"], 0) + 1
            self._changed.notify_all()

    def _missing(self, episode: int) -> dict[str, int]:
        """Topic -> messages announced but not arrived (or every node, while its answer is still on its way)."""
        if any(self.answers.get(name, 0) < self.settled for name in self.names):
            return {name: 1 for name in self.names if self.answers.get(name, 0) < self.settled}
        return {self.recorder.topics[key].name: expected - self.received.get((index, key), 0)
                for (index, key), expected in self.announced.items()
                if index == episode and self.received.get((index, key), 0) < expected}

    def settle(self) -> None:
        """Writes the ending episode's messages, in time order, once all of them have arrived."""
        self.round_trip()
        self.settled += 1
        episode = self.recorder.episodes[-1]["episode"]
        with self._changed:
            if not self._changed.wait_for(lambda: not self._missing(episode), timeout=SETTLE_S):
                short = ", ".join(f"{topic} ({n})" for topic, n in sorted(self._missing(episode).items()))
                raise RuntimeFailure(f"--record: episode {episode}'s messages did not all reach the recording "
                                     f"within {SETTLE_S:g} s: {short}")
            taken, self.arrived = self.arrived, []
        decoded = []
        for key, data in taken:
            message = self.readers[key].decode(data)  # InterfaceMismatch naming the topic for a bad header
            if message.episode == episode:
                decoded.append((key, message.t, message.seq, message.value))
        self.recorder.write(decoded)  # in the recording's order: arrival order across keys is none

"""One run's recording: every wired output's messages as ROS 2 CDR in an MCAP file, on one time line.

`Recorder(path, loaded, transport)` opens the file (a temporary one beside `path`) with a channel
per wired output (`runtime.ros2.topics`: `/<stack>/<node>/<port>`), typed by the port's standard
ROS 2 message (`runtime.ros2.messages.mapping_for`) and carrying that message's full definition
(`runtime.ros2.msgdefs`), so Foxglove and `ros2 bag` read it without this package. The run calls
`start_episode` and `end_episode` around each episode; a feed (`runtime.recording.feeds`) calls
`write` with each message's episode time. `close` finishes the file and puts it under its name
(fsync, then `os.replace`); `abort` removes it: a run that fails or is killed leaves no half file.

The time line: a message's log and publish time, and its header stamp, are its sim time in ns. An
episode's sim time starts at 0, so episode k is laid after episode k-1, from the first whole second
after it ended (episode 0 from 0): time never goes back. `/agentpkg/episode` (std_msgs/String,
JSON) marks each episode's start (index, trial) and end (success, failure, decisions, sim time),
and the metadata record `agentpkg.episodes` lists every episode's start and end times. The stack
file and the resolved agents (`lock.json`, and the stack's lock file when the run used one) are
attachments; the metadata record `agentpkg` names the stack, the transport and this time line.
"""
from __future__ import annotations

import array
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import EncoderFunction, serialize_dynamic

from agentpkg.manifests.package_io.files import new_file_mode
from agentpkg.manifests.stack import WORLD
from agentpkg.runtime.lock import lock_path
from agentpkg.runtime.ros2 import msgdefs
from agentpkg.runtime.ros2.messages import Mapping, mapping_for
from agentpkg.runtime.ros2.topics import wire_topics

if TYPE_CHECKING:
    from agentpkg.manifests.ports import Port
    from agentpkg.runtime.scheduler import EpisodeResult
    from agentpkg.runtime.session import LoadedStack

Key = tuple[str, str]  # (node, port)
SECOND_NS = 1_000_000_000
EPISODE_TOPIC = "/agentpkg/episode"
EPISODE_TYPE = "std_msgs/msg/String"
TIME_LINE = ("log and publish time = the message's sim time in ns; episode 0 starts at 0, episode k at the "
             "first whole second after episode k-1 ended")
_TYPECODES = {"float32": "f", "float64": "d", "int32": "i", "int64": "q", "uint16": "H"}


@dataclass
class Topic:
    """One wired output's channel."""

    name: str
    port: Port
    mapping: Mapping
    channel: int
    encode: EncoderFunction
    index: int  # its wire's place in the stack file: a tick's messages are written in this order
    count: int = 0


class Recorder:
    def __init__(self, path: Path, loaded: LoadedStack, transport: str):
        self.path = Path(path)
        self.tick_hz = loaded.built.world.tick_hz
        nodes = loaded.built.all_nodes()
        names = wire_topics(loaded.stack)
        ports = {key: nodes[key[0]].outputs[key[1]] for key in names}
        mappings = {key: mapping_for(port) for key, port in ports.items()}
        types = sorted({m.message for m in mappings.values()} | {EPISODE_TYPE})
        definitions = {name: msgdefs.full_definition(name) for name in types}  # refused before a file exists
        fd, temporary = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        self._temporary = Path(temporary)
        os.fchmod(fd, new_file_mode())
        self._file = os.fdopen(fd, "wb")
        try:
            self.writer = Writer(self._file, compression=CompressionType.ZSTD)
            self.writer.start(profile="ros2", library="agentpkg")
            schemas = {name: self.writer.register_schema(name, SchemaEncoding.ROS2, text.encode())
                       for name, text in definitions.items()}
            encoders = {name: serialize_dynamic(name, text)[name] for name, text in definitions.items()}
            self.topics: dict[Key, Topic] = {}
            for index, (key, port) in enumerate(ports.items()):
                message = mappings[key].message
                channel = self.writer.register_channel(names[key], MessageEncoding.CDR, schemas[message])
                self.topics[key] = Topic(names[key], port, mappings[key], channel, encoders[message], index)
            self._episode_channel = self.writer.register_channel(EPISODE_TOPIC, MessageEncoding.CDR,
                                                                 schemas[EPISODE_TYPE])
            self._encode_text = encoders[EPISODE_TYPE]
            self._describe(loaded, transport)
        except BaseException:
            self.abort()
            raise
        self._ranks = {name: index for index, name in enumerate(loaded.stack.nodes)}
        self.episodes: list[dict] = []
        self.settles: list[Callable[[], None]] = []  # feeds that write an episode's messages once it ended
        self.start_ns = 0  # the current episode's start on the time line
        self._next_start_ns = 0
        self._markers = 0

    def _describe(self, loaded: LoadedStack, transport: str) -> None:
        from agentpkg.client.cli.errors import package_version

        self.writer.add_metadata("agentpkg", {
            "stack": loaded.stack.name, "stack_file": str(loaded.path), "transport": transport,
            "agentpkg_version": package_version(), "tick_hz": repr(self.tick_hz), "time_line": TIME_LINE})
        now = time.time_ns()
        self.writer.add_attachment(now, 0, loaded.path.name, "application/toml", loaded.text.encode())
        self.writer.add_attachment(now, 0, "lock.json", "application/json",
                                   json.dumps(loaded.lock, indent=2, sort_keys=True).encode())
        lock = lock_path(loaded.path)
        if loaded.used_lock and lock.is_file():
            self.writer.add_attachment(now, 0, lock.name, "application/toml", lock.read_bytes())

    # ---- the run's episodes ---------------------------------------------------------------------
    def start_episode(self, index: int, trial: dict) -> None:
        self.start_ns = self._next_start_ns
        self.episodes.append({"episode": index, "start_ns": self.start_ns})
        self._marker({"episode": index, "event": "start", "trial": trial}, self.start_ns)

    def end_episode(self, result: EpisodeResult) -> None:
        for settle in self.settles:
            settle()
        end_ns = self.start_ns + round(result.sim_time_s * SECOND_NS)
        self.episodes[-1]["end_ns"] = end_ns
        self._marker({"episode": result.index, "event": "end", "success": result.success,
                      "failure": result.failure, "high_steps": result.high_steps,
                      "sim_time_s": round(result.sim_time_s, 6)}, end_ns)
        self._next_start_ns = (end_ns // SECOND_NS + 1) * SECOND_NS

    def _marker(self, fields: dict, stamp_ns: int) -> None:
        self._markers += 1
        self.writer.add_message(self._episode_channel, stamp_ns, self._encode_text({"data": json.dumps(fields)}),
                                stamp_ns, self._markers)

    # ---- messages -------------------------------------------------------------------------------
    def write(self, messages: list[tuple[Key, float, int, np.ndarray]]) -> None:
        """Messages of the current episode, each (output, episode time in s, its sequence number in the
        episode, value), in the one order every transport writes: by time, then, within a tick, the
        world's reset, the nodes in stack order, the world's step; one output's by sequence number;
        one node's outputs in wire order. What order they arrived in across processes says nothing."""
        for key, t, _, value in sorted(messages, key=self._place):
            topic = self.topics[key]
            stamp_ns = self.start_ns + round(t * SECOND_NS)
            fields = topic.mapping.encode(topic.port, value, stamp_ns)
            topic.count += 1
            self.writer.add_message(topic.channel, stamp_ns, topic.encode(_cdr_ready(fields)), stamp_ns, topic.count)

    def _place(self, message: tuple) -> tuple:
        (node, port), t, seq, _ = message
        if node == WORLD:  # its reset publishes at 0 (sequence 1) before the nodes' steps; its steps after them
            rank = -1 if t == 0.0 and seq == 1 else len(self._ranks)
        else:
            rank = self._ranks[node]
        return t, rank, seq, self.topics[node, port].index

    # ---- the end --------------------------------------------------------------------------------
    def close(self) -> dict:
        """Finishes the file and puts it under its name; what was recorded, for the report."""
        self.writer.add_metadata("agentpkg.episodes", {str(e["episode"]): json.dumps(e) for e in self.episodes})
        self.writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self._temporary, self.path)
        counts = {topic.name: topic.count for topic in self.topics.values()}
        return {"path": str(self.path), "messages": sum(counts.values()), "topics": len(counts),
                "episodes": len(self.episodes), "bytes": self.path.stat().st_size, "counts": counts}

    def abort(self) -> None:
        """Removes the temporary file: nothing is left under the recording's name or beside it."""
        if not self._file.closed:
            self._file.close()
        self._temporary.unlink(missing_ok=True)


def _cdr_ready(fields: dict) -> dict:
    """`Mapping.encode`'s fields with numpy sequences as the CDR encoder takes them (bytes, array.array)."""
    ready = {}
    for name, value in fields.items():
        if isinstance(value, dict):
            value = _cdr_ready(value)
        elif isinstance(value, np.ndarray):
            value = value.tobytes() if value.dtype == np.uint8 else array.array(_TYPECODES[value.dtype.name], value)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            value = [_cdr_ready(item) for item in value]
        ready[name] = value
    return ready

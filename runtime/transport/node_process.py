"""One node of a stack in its own process: the same node class, behind Zenoh subscriptions.

The process subscribes to the sources of its wired inputs and to its control key, and answers the
coordinator's commands: `reset` (publish the reset outputs), `step` (wait until every input has
reached the sequence number the coordinator names, step, publish, acknowledge with the new sequence
numbers), `stop` (a world sends zero velocity to the robot), `stats`, `quit`. Everything that
arrives, control or data, goes through one queue, so the main thread blocks in one place.
A heartbeat thread shows the process is alive; a child also exits when its parent is gone.
"""
from __future__ import annotations

import ctypes
import os
import queue
import signal
import socket
import sys
import threading
import time
import traceback

import numpy as np
import zenoh

from manifests.errors import AgentpkgError
from manifests.stack import WORLD
from runtime.graph import BuiltStack
from runtime.nodes.base import Episode, EpisodeFailure, Trial, WorldNode
from runtime.scheduler import PortCheck, check_value
from runtime.transport import wire

HEARTBEAT_S = 0.1
_DATA, _CONTROL = 0, 1
VELOCITY_TYPES = ("joint_velocities",)


class WireStats:
    """Messages, late messages and latencies (publish to arrival, wall clock) of one wire."""

    def __init__(self):
        self.messages = 0
        self.late = 0
        self.latencies_ns: list[int] = []

    def summary(self) -> dict:
        lat = np.asarray(self.latencies_ns, dtype=float) / 1e3
        pct = (lambda q: round(float(np.percentile(lat, q)), 1)) if lat.size else (lambda q: None)
        return {"messages": self.messages, "late": self.late, "latency_p50_us": pct(50), "latency_p99_us": pct(99)}


class NodeProcess:
    def __init__(self, built: BuiltStack, name: str, session: zenoh.Session, lock: dict,
                 parent_pid: int | None = None):
        stack = built.stack
        self.stack_name = wire.check_key_name(stack.name, "stack name")
        self.name = wire.check_key_name(name, "node name")
        self.node = built.node(name)
        self.session = session
        self.lock = lock
        self.parent_pid = parent_pid
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.deferred: list = []
        self.episode = -1
        self.seq: dict[str, int] = {}
        self.checks = {port: PortCheck(spec) for port, spec in self.node.outputs.items()}
        self.encoders = {port: wire.PortEncoder(spec) for port, spec in self.node.outputs.items()}
        block = zenoh.CongestionControl.BLOCK  # lockstep: a dropped message would stall the run
        self.publishers = {port: session.declare_publisher(wire.data_key(self.stack_name, name, port),
                                                           congestion_control=block)
                           for port in self.node.outputs}
        self.consumed = {w.src[1] for w in stack.wires if w.src[0] == name}
        self.ack = session.declare_publisher(wire.control_key(self.stack_name, "_ack", name), congestion_control=block)
        # inputs: one subscription per source, read by one or more input ports
        self.sources: list[tuple[str, str]] = []
        self.readers: dict[tuple[str, str], list[tuple[str, wire.PortReader]]] = {}
        self.stats: dict[str, WireStats] = {}
        for w in stack.wires:
            if w.dst[0] != name:
                continue
            if w.src not in self.readers:
                self.sources.append(w.src)
                self.readers[w.src] = []
            reader = wire.PortReader(self.node.inputs[w.dst[1]], w.to, built.node(w.src[0]).outputs[w.src[1]], w.from_)
            self.readers[w.src].append((w.dst[1], reader))
            self.stats[f"{w.from_} -> {w.to}"] = WireStats()
        self.latest: dict[tuple[str, str], wire.Message] = {}
        self.arrived_for: dict[tuple[str, str], int] = {}  # source -> seq it was last waited for
        self._subscribers = [
            session.declare_subscriber(wire.control_key(self.stack_name, "_ctl", name),
                                       lambda s: self.inbox.put((_CONTROL, s.payload.to_bytes()))),
            *[session.declare_subscriber(wire.data_key(self.stack_name, *src),
                                         lambda s, i=i: self.inbox.put((_DATA, i, s.payload.to_bytes(), time.time_ns())))
              for i, src in enumerate(self.sources)],
        ]
        self.token = session.liveliness().declare_token(wire.control_key(self.stack_name, "_alive", name))
        self._heartbeat = session.declare_publisher(wire.control_key(self.stack_name, "_hb", name))
        self._alive = True

    # ---- receiving --------------------------------------------------------------------------
    def _on_data(self, index: int, data: bytes, arrived_ns: int) -> None:
        source = self.sources[index]
        for port, reader in self.readers[source]:
            message = reader.decode(data)  # InterfaceMismatch on a header that does not fit
            stats = self.stats[f"{reader.src_name} -> {reader.dst_name}"]
            stats.messages += 1
            stats.latencies_ns.append(arrived_ns - message.wall_ns)
            if message.episode == self.episode and message.seq <= self.arrived_for.get(source, 0):
                stats.late += 1  # the step that needed it went ahead without it
        self.latest[source] = message

    def _has(self, source, seq: int) -> bool:
        message = self.latest.get(source)
        return message is not None and message.episode == self.episode and message.seq >= seq

    def _wait_inputs(self, wanted: list, budget_us: float | None) -> None:
        deadline = None if budget_us is None else time.perf_counter() + budget_us / 1e6
        missing = [(node, port, seq) for _, node, port, seq in wanted if not self._has((node, port), seq)]
        while missing:
            timeout = None if deadline is None else max(0.0, deadline - time.perf_counter())
            try:
                item = self.inbox.get(timeout=timeout)
            except queue.Empty:
                break  # realtime: step on what has arrived; the rest is counted late
            if item[0] == _DATA:
                self._on_data(*item[1:])
            else:
                self.deferred.append(item)  # a control message mid-step is handled after the step
            missing = [m for m in missing if not self._has(m[:2], m[2])]
        for _, node, port, seq in wanted:  # what arrives later for these is counted late, not used as fresh
            self.arrived_for[(node, port)] = max(self.arrived_for.get((node, port), 0), seq)

    def _inputs(self, wanted: list) -> dict[str, np.ndarray]:
        inputs = {}
        for dst_port, node, port, _ in wanted:
            message = self.latest.get((node, port))
            if message is not None and message.episode == self.episode:
                inputs[dst_port] = message.value
        return inputs

    # ---- publishing -------------------------------------------------------------------------
    def _publish(self, outputs: dict, t: float) -> dict:
        arrays = {port: check_value(self.name, port, value, self.checks[port]) for port, value in outputs.items()}
        published = {}
        for port, array in arrays.items():
            seq = self.seq[port] = self.seq.get(port, 0) + 1
            if port in self.consumed:
                self.publishers[port].put(self.encoders[port].encode(array, self.episode, seq, t))
            published[port] = [seq, bool(array.reshape(-1)[0])]
        return published

    def _world_state(self, reply: dict, judged: bool) -> dict:
        if isinstance(self.node, WorldNode):
            reply["completing"] = bool(self.node.completing())
            if judged:
                verdict = self.node.status()
                reply["status"] = None if verdict is None else [bool(verdict[0]), verdict[1]]
        return reply

    # ---- commands ---------------------------------------------------------------------------
    def _handle(self, msg: dict) -> dict:
        op = msg["op"]
        if op == "reset":
            self.episode, self.seq, self.arrived_for = msg["index"], {}, {}
            trial = Trial.from_dict(msg["trial"])
            outputs = self.node.reset(Episode(index=msg["index"], trial=trial, seed=msg["seed"]))
            return self._world_state({"op": "done", "published": self._publish(outputs, 0.0)}, judged=False)
        if op == "step":
            self._wait_inputs(msg["inputs"], msg.get("budget_us"))
            if msg.get("count", 1) > 1:
                return self._step_world_ticks(msg)
            outputs = self.node.step(msg["t"], self._inputs(msg["inputs"]), frozenset(msg["new"]))
            return self._world_state({"op": "done", "published": self._publish(outputs, msg["t"])}, judged=True)
        if op == "stop":
            return {"op": "stopped", "stopped": self._stop_robot(msg)}
        if op == "sync":
            return {"op": "ready", "unmatched": self._wait_matching()}
        if op == "stats":
            return {"op": "stats", "wires": {k: s.summary() for k, s in self.stats.items()}}
        return {"op": "error", "error": f"unknown command '{op}'"}

    def _step_world_ticks(self, msg: dict) -> dict:
        """Quiet ticks in a row (the coordinator knows no other node is due): step until the count
        is done or the episode ends, on the same inputs, exactly as tick-by-tick commands would."""
        inputs, new, published = self._inputs(msg["inputs"]), frozenset(msg["new"]), {}
        reply = {}
        for offset in range(msg["count"]):
            t = (msg["tick"] + offset) / msg["hz"]  # the same float the in-process scheduler computes
            for port, (seq, truthy) in self._publish(self.node.step(t, inputs, new), t).items():
                published[port] = [seq, truthy, offset]
            new = frozenset()
            reply = self._world_state({"op": "done", "published": published, "ticks": offset + 1}, judged=True)
            if reply.get("status") is not None:
                break
        return reply

    def _stop_robot(self, msg: dict) -> bool:
        """A world steps once with zero on its velocity inputs, so the robot holds still."""
        velocity = [p for p, spec in self.node.inputs.items() if spec.type in VELOCITY_TYPES]
        if not isinstance(self.node, WorldNode) or not velocity or self.episode < 0:
            return False
        inputs = self._inputs(msg.get("inputs", []))
        for port in velocity:
            spec = self.node.inputs[port]
            inputs[port] = np.zeros(spec.shape, dtype=spec.dtype)
        self.node.step(msg.get("t", 0.0), inputs, frozenset(velocity))
        return True

    def _wait_matching(self, timeout_s: float = 10.0) -> list[str]:
        """Zenoh drops what is put before a subscription has propagated: wait until consumers are known."""
        deadline = time.monotonic() + timeout_s
        pending = [p for p in self.consumed]
        while pending and time.monotonic() < deadline:
            pending = [p for p in pending if not self.publishers[p].matching_status.matching]
            time.sleep(0.005)
        return pending

    def _reply(self, reply: dict) -> None:
        reply["node"] = self.name
        self.ack.put(wire.encode_control(reply))

    def serve(self) -> None:
        threading.Thread(target=self._beat, daemon=True).start()
        hello = {"op": "hello", "lock": self.lock, "pid": os.getpid(), "host": socket.gethostname()}
        while True:  # until the coordinator answers: the first puts may be lost while routes form
            self._reply(dict(hello))
            try:
                item = self.inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            if item[0] == _CONTROL and wire.decode_control(item[1])["op"] == "welcome":
                break
        while True:
            item = self.deferred.pop(0) if self.deferred else self.inbox.get()
            try:
                if item[0] == _DATA:
                    self._on_data(*item[1:])
                    continue
                msg = wire.decode_control(item[1])
                if msg["op"] == "quit":
                    return
                if msg["op"] == "welcome":
                    continue
                try:
                    reply = self._handle(msg)
                except EpisodeFailure as error:
                    reply = {"op": "done", "failure": error.reason}
            except AgentpkgError as error:
                reply = {"op": "error", "error": str(error)}
            except Exception as error:  # a bug in a node: the coordinator names the node and stops the run
                traceback.print_exc()
                reply = {"op": "error", "error": f"{type(error).__name__}: {error}"}
            self._reply(reply)

    def _beat(self) -> None:
        while self._alive:
            if self.parent_pid is not None and os.getppid() != self.parent_pid:
                os._exit(3)  # the coordinator is gone: never linger as an orphan
            self._heartbeat.put(b"")
            time.sleep(HEARTBEAT_S)

    def close(self) -> None:
        self._alive = False
        self.node.close()


def die_with_parent() -> None:
    """Linux: the kernel sends SIGTERM when the parent dies, even by SIGKILL (polling covers the rest)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except OSError:
            pass


def run_node(stack_path: str, name: str, listen: list[str], connect: list[str], parent_pid: int | None = None,
             gui: bool = False) -> None:
    """What `runtime node` and the coordinator's children run."""
    from runtime import session as stack_session
    from runtime.transport.zenoh_session import open_session

    if parent_pid is not None:
        die_with_parent()
        if os.getppid() != parent_pid:
            return
    loaded = stack_session.load(stack_path, gui=gui and name == WORLD)
    if name != WORLD and name not in loaded.built.nodes:
        from manifests.errors import StackError, did_you_mean
        known = [WORLD, *loaded.built.nodes]
        raise StackError(f"{stack_path}: no node named '{name}'{did_you_mean(name, known)}",
                         hint=f"Nodes: {', '.join(known)}.")
    zsession = open_session(listen, connect)
    process = NodeProcess(loaded.built, name, zsession, loaded.lock, parent_pid)
    try:
        process.serve()
    finally:
        process.close()
        zsession.close()


if __name__ == "__main__":  # the coordinator's children: `python -m runtime.transport.node_process node ...`
    from runtime.cli.app import main

    main()

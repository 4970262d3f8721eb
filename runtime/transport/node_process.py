"""One node of a stack in its own process: the same node class, behind a bus's subscriptions.

The process subscribes (`runtime.transport.bus`: Zenoh or ROS 2) to the sources of its wired
inputs, to its control key and to the replies of the nodes that feed it, and answers the
coordinator's binary commands (`control`): `reset` (publish the reset outputs), `step` (wait until
every input has reached the sequence number the coordinator names, or what its source's reply
says it published: a source stepping earlier in the same round, or one whose last step had not
answered when the step was sent; a step sent ahead of the world's answer first checks that the
world did what the coordinator took it to do, and else skips; step, then put the data and the
reply in the order that lets the next hop start soonest), `stop` (a world sends zero velocity to
the robot), `stats`, `quit`. Everything that arrives goes through one queue, so the main thread
blocks in one place. A heartbeat thread shows the process is alive; a child also exits when its
parent is gone.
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
from types import SimpleNamespace

import numpy as np

from agentpkg.manifests.errors import AgentpkgError, InterfaceMismatch
from agentpkg.manifests.stack import WORLD
from agentpkg.runtime.graph import BuiltStack
from agentpkg.runtime.nodes.agent_node import AgentNode
from agentpkg.runtime.nodes.base import Episode, EpisodeFailure, WorldNode
from agentpkg.runtime.scheduler import PortCheck, TickPlan, check_value
from agentpkg.runtime.tasks import task_of
from agentpkg.runtime.transport import control, wire
from agentpkg.runtime.transport.bus import Bus, open_bus

HEARTBEAT_S = 0.1
KEEP = 8  # messages and DONEs kept per source: a source runs at most a round or two ahead of a step that reads it
_DATA, _CONTROL, _ANNOUNCE = 0, 1, 2
_FRESH = object()  # a chained source's outputs have all arrived from this step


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


class _Quit(Exception):
    """`quit` arrived while the node waited for its inputs."""


class NodeProcess:
    def __init__(self, built: BuiltStack, name: str, bus: Bus, lock: dict,
                 parent_pid: int | None = None, every_message: bool = True):
        stack = built.stack
        # A batch of quiet world ticks publishes each output once a tick; lockstep reads only the
        # last (a consumer waits for a sequence number, and no node steps inside the batch), so
        # only that one is put unless the run records every message (`runtime run --record`).
        self.every_message = every_message
        self.task = task_of(stack)  # reads the trials its resets carry
        self.stack_name = wire.check_key_name(stack.name, "stack name")
        self.name = wire.check_key_name(name, "node name")
        self.node = built.node(name)
        plan = TickPlan(stack)  # this node's slot in it: which of its inputs are new at a step
        self.slot = plan.world_slot if name == WORLD else next(slot for slot in plan.slots if slot.name == name)
        self.codec = control.Codec(control.Tables(built))
        self.bus = bus
        self.lock = lock
        self.parent_pid = parent_pid
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.deferred: list = []
        self.episode = -1
        self.seq: dict[str, int] = {}
        self.checks = {port: PortCheck(spec) for port, spec in self.node.outputs.items()}
        self.encoders = {port: wire.PortEncoder(spec) for port, spec in self.node.outputs.items()}
        # every consumer's subscription must be matched before the first put (one each, where the bus counts)
        readers = {port: len({w.dst[0] for w in stack.wires if w.src == (name, port)}) for port in self.node.outputs}
        self.publishers = {port: bus.publisher(wire.data_key(self.stack_name, name, port), subscribers=max(1, n))
                           for port, n in readers.items()}
        self.consumed = {w.src[1] for w in stack.wires if w.src[0] == name}
        self.is_world = isinstance(self.node, WorldNode)
        # A step's data and reply leave once it is done, in the order that lets the next hop start
        # soonest (`put_order`): the ports read by the next node towards the world's next step first
        self.put_order, self.done_after = put_order(stack, name, self.consumed)
        self.deferred_puts: dict[str, list[bytes]] = {}
        # its replies go to the coordinator and, as announcements, to the nodes it feeds
        downstream = {w.dst[0] for w in stack.wires if w.src[0] == name and w.dst[0] != name}
        self.ack = bus.publisher(wire.control_key(self.stack_name, "_ack", name), subscribers=1 + len(downstream))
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
        # the last few messages of each source by seq: a step reads the one it was sent for, even
        # when the source has already published the next (the world stepping a round ahead)
        self.kept: dict[tuple[str, str], dict[int, wire.Message]] = {}
        self.arrived_for: dict[tuple[str, str], int] = {}  # source -> seq it was last waited for
        # a source node tells in its DONE what it published (node -> round -> DONE, the last few):
        # within a round, and the world for the round sent ahead of its answer
        self.announced: dict[str, dict[int, dict]] = {}
        self.upstream_error: dict[str, dict] = {}
        self.last_done: dict | None = None  # a world's own last DONE: a step sent ahead of it checks it
        upstream = sorted({src for src, _ in self.sources if src != name})
        self.hears_world = WORLD in upstream
        put = self.inbox.put
        self.subscriptions = {
            "the coordinator's control": bus.subscribe(wire.control_key(self.stack_name, "_ctl", name),
                                                       lambda data: put((_CONTROL, data))),
            **{f"the input from {'.'.join(src)}": bus.subscribe(
                wire.data_key(self.stack_name, *src), lambda data, i=i: put((_DATA, i, data, time.time_ns())))
               for i, src in enumerate(self.sources)},
            **{f"the replies of {src}": bus.subscribe(wire.control_key(self.stack_name, "_ack", src),
                                                      lambda data: put((_ANNOUNCE, data)))
               for src in upstream}}
        bus.token(wire.control_key(self.stack_name, "_alive", name))
        self._heartbeat = bus.publisher(wire.control_key(self.stack_name, "_hb", name), lossy=True)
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
        kept = self.kept.setdefault(source, {})
        kept[message.seq] = message
        kept.pop(message.seq - KEEP, None)

    def _on_announce(self, data: bytes) -> None:
        try:
            message = self.codec.decode(data)
        except ValueError:
            return  # the coordinator reads the same frame and stops the run naming its sender
        if message["op"] == "done":
            said = self.announced.setdefault(message["node"], {})
            said[message["round"]] = message
            if len(said) > KEEP:
                del said[next(iter(said))]
        elif message["op"] == "error":
            self.upstream_error[message["node"]] = message

    def _take(self, deadline: float | None):
        """The next item of the inbox, handling data and announcements; a control frame is returned."""
        timeout = None if deadline is None else max(0.0, deadline - time.perf_counter())
        item = self.inbox.get(timeout=timeout)
        if item[0] == _DATA:
            self._on_data(*item[1:])
        elif item[0] == _ANNOUNCE:
            self._on_announce(item[1])
        else:
            if self._is(item, control.QUIT):
                raise _Quit
            self.deferred.append(item)  # a control message mid-step is handled after the step
        return item

    def _is(self, item, op: int) -> bool:
        """A valid control frame for this node with this op (anything else is dealt with in order)."""
        if item[0] != _CONTROL or item[1][5:6] != bytes([op]):
            return False
        try:
            return self.codec.decode(item[1])["node"] == self.name
        except ValueError:
            return False

    def _message(self, source, seq: int) -> wire.Message | None:
        """This episode's message `seq` of `source`, else its latest one (a realtime step goes on
        with what has arrived)."""
        message = self.kept.get(source, {}).get(seq)
        if message is None or message.episode != self.episode:
            message = self.latest.get(source)
        return message if message is not None and message.episode == self.episode else None

    def _has(self, source, seq: int) -> bool:
        message = self._message(source, seq)
        return message is not None and message.seq >= seq

    def _resolve(self, msg: dict, deadline: float | None) -> tuple[list, frozenset[str]] | None:
        """(present inputs as (port, source, seq), new ports), once every chained source has said
        what it published in this round, every PENDING one what it published in its unanswered
        round, and the world that it did what this step was sent ahead of it for (`after`); None
        when a chained source failed, or the world did otherwise (this node then skips). Which
        inputs are new is `TickPlan.take_new` on this node's slot, as in process."""
        if msg["after"] is not None and self._world_said(msg, deadline) is None:
            return None
        chained: dict[str, list[str]] = {}
        for index, flags, _, _ in msg["inputs"]:
            if flags & control.CHAINED:
                chained.setdefault(self.codec.t.wires[index][2], []).append(self.codec.t.wires[index][3])
        settled = {src: self._settled(src, ports, msg, deadline) for src, ports in chained.items()}
        seqs: dict[tuple[str, str], int] = {}
        for index, flags, seq, pending in msg["inputs"]:
            src_node, src_port = source = self.codec.t.wires[index][2:]
            if source in seqs:
                continue
            if flags & control.CHAINED:
                said = settled[src_node]
                if said is _FRESH:
                    seqs[source] = self.latest[source].seq
                    continue
                if said is None or said["op"] == "error" or said["kind"] in (control.FAILED, control.SKIPPED):
                    if deadline is None:
                        return None
                elif src_port in said["published"]:
                    seqs[source] = said["published"][src_port][0]
                    continue
            if flags & control.PENDING:
                earlier = self._settled(src_node, [], msg, deadline, pending)
                if earlier is not None and earlier["op"] == "done" and src_port in earlier["published"]:
                    seq = earlier["published"][src_port][0]
            seqs[source] = seq
        view = SimpleNamespace(seq={source: seq for source, seq in seqs.items() if seq})
        present, new = TickPlan.take_new(view, self.slot)
        return [(port, source, view.seq[source]) for port, source in present], new

    def _world_said(self, msg: dict, deadline: float | None) -> dict | None:
        """The world's DONE for the step this one was sent ahead of, if that step went as the
        coordinator assumed (its ticks all run, the episode still running, `completing` as it was);
        None otherwise: the coordinator plans that tick again."""
        round_, ticks, completing = msg["after"]
        if isinstance(self.node, WorldNode):
            said = self.last_done
        elif self.hears_world:
            said = self._settled(WORLD, [], msg, deadline, round_)
        else:
            raise InterfaceMismatch(f"{self.name} was sent a step ahead of the world's answer, but hears nothing of the world")
        if said is None or said is _FRESH or said["op"] != "done" or said["episode"] != msg["episode"]:
            return None
        if said["round"] != round_ or said["kind"] != control.RUNNING or said["ticks"] != ticks:
            return None
        return said if said["completing"] == completing else None

    def _settled(self, src: str, ports: list[str], msg: dict, deadline: float | None, round_: int | None = None):
        """What a source published in its step of round `round_` (this one, unless given): its DONE,
        or, in this round, _FRESH as soon as every port this node reads from it has a message from
        this very step (episode and t), which saves waiting for the DONE (a wake-up of this process
        per hop); None past a realtime budget."""
        round_ = msg["round"] if round_ is None else round_
        while True:
            if src in self.upstream_error:
                return self.upstream_error[src]
            said = self.announced.get(src, {}).get(round_)
            if said is not None and said["episode"] == msg["episode"]:
                return said
            if ports and all((m := self.latest.get((src, port))) is not None and m.episode == msg["episode"]
                             and m.t == msg["t"] for port in ports):
                return _FRESH
            try:
                self._take(deadline)
            except queue.Empty:
                return None  # realtime only: go on with what is known

    def _wait_inputs(self, present: list, budget_deadline: float | None) -> None:
        missing = [(source, seq) for _, source, seq in present if not self._has(source, seq)]
        while missing:
            try:
                self._take(budget_deadline)
            except queue.Empty:
                break  # realtime: step on what has arrived; the rest is counted late
            missing = [m for m in missing if not self._has(*m)]
        for _, source, seq in present:  # what arrives later for these is counted late, not used as fresh
            self.arrived_for[source] = max(self.arrived_for.get(source, 0), seq)

    def _inputs(self, present: list) -> dict[str, np.ndarray]:
        inputs = {}
        for dst_port, source, seq in present:
            message = self._message(source, seq)
            if message is not None:
                inputs[dst_port] = message.value
        return inputs

    # ---- publishing -------------------------------------------------------------------------
    def _publish(self, outputs: dict, t: float, offset: int = 0, into: dict | None = None) -> dict:
        arrays = {port: check_value(self.name, port, value, self.checks[port]) for port, value in outputs.items()}
        published = {} if into is None else into
        for port, array in arrays.items():
            seq = self.seq[port] = self.seq.get(port, 0) + 1
            if port in self.consumed:
                self.deferred_puts.setdefault(port, []).append(self.encoders[port].encode(array, self.episode, seq, t))
            published[port] = (seq, bool(array.reshape(-1)[0]), offset)
        return published

    def _done(self, msg: dict, published: dict, judged: bool, ticks: int = 1) -> bytes:
        kind, reason, completing = control.RUNNING, None, False
        if isinstance(self.node, WorldNode):
            completing = bool(self.node.completing())
            verdict = self.node.status() if judged else None
            if verdict is not None:
                kind = control.SUCCEEDED if verdict[0] else control.JUDGED_FAILED
                reason = verdict[1]
        return self.codec.done(self.name, self.episode, msg.get("tick", 0), published, kind, completing, ticks, reason,
                               msg.get("round", 0))

    # ---- commands ---------------------------------------------------------------------------
    def _handle(self, msg: dict) -> bytes:
        op = msg["op"]
        if op == "reset":
            self.episode, self.seq, self.arrived_for, self.announced = msg["index"], {}, {}, {}
            self.last_done, self.slot.seen = None, {}
            try:
                trial = self.task.trial_from_dict(msg["trial"])
            except (KeyError, TypeError, ValueError) as error:
                raise InterfaceMismatch(f"{self.name} refused a reset: its trial is not valid ({error})") from None
            outputs = self.node.reset(Episode(index=msg["index"], trial=trial, seed=msg["seed"]))
            # a reset's reply is no step's DONE: no node waiting on a round may take it for one
            return self._done({"tick": control.RESET_TICK}, self._publish(outputs, 0.0), judged=False)
        if op == "step":
            return self._step(msg)
        if op == "stop":
            return self.codec.stopped(self.name, self._stop_robot(msg))
        if op == "stats":
            return self.codec.stats_reply(self.name, {k: s.summary() for k, s in self.stats.items()})
        return self.codec.error(self.name, f"unexpected command '{op}'")

    def _step(self, msg: dict) -> bytes:
        reply = self._step_once(msg)
        if self.is_world:  # what a step sent ahead of its answer checks
            self.last_done = self.codec.decode(reply)
        return reply

    def _step_once(self, msg: dict) -> bytes:
        deadline = None if msg["budget_us"] is None else time.perf_counter() + msg["budget_us"] / 1e6
        resolved = self._resolve(msg, deadline)
        if resolved is None:  # an upstream node of this round ended the episode: do not step
            return self.codec.done(self.name, self.episode, msg["tick"], {}, control.SKIPPED, round_=msg["round"])
        present, new = resolved
        self._wait_inputs(present, deadline)
        inputs = self._inputs(present)
        try:
            if msg["count"] == 1:
                published = self._publish(self.node.step(msg["t"], inputs, new), msg["t"])
                if self.is_world:  # its step is the run's clock
                    self.bus.advance_clock(msg["t"])
                return self._done(msg, published, judged=True)
            return self._step_world_ticks(msg, inputs, new)
        except EpisodeFailure as error:
            return self.codec.done(self.name, self.episode, msg["tick"], {}, control.FAILED, reason=error.reason,
                                   round_=msg["round"])

    def _step_world_ticks(self, msg: dict, inputs: dict, new: frozenset) -> bytes:
        """Quiet ticks in a row (the coordinator knows no other node is due): step until the count
        is done or the episode ends, on the same inputs, exactly as tick-by-tick commands would."""
        published: dict = {}
        holding = self.node.completing()
        for offset in range(msg["count"]):
            t = (msg["tick"] + offset) / msg["hz"]  # the same float the in-process scheduler computes
            self._publish(self.node.step(t, inputs, new), t, offset, into=published)
            new = frozenset()
            if self.node.status() is not None or self.node.completing() != holding:
                break  # over, or a decision held back while the world settles may be due now
        self.bus.advance_clock(t)
        return self._done(msg, published, judged=True, ticks=offset + 1)

    def _stop_robot(self, msg: dict) -> bool:
        """A world's safe stop (`WorldNode.safe_stop`) on its latest inputs; False for other nodes,
        or before any episode began (no robot yet)."""
        if not isinstance(self.node, WorldNode) or self.episode < 0:
            return False
        latest = {self.codec.t.wires[i][1]: self.latest.get(tuple(self.codec.t.wires[i][2:])) for i, *_ in msg["inputs"]}
        return self.node.safe_stop(msg.get("t", 0.0), {port: message.value for port, message in latest.items()
                                                       if message is not None and message.episode == self.episode})

    def _prepare(self, timeout_s: float = 10.0) -> list[str]:
        """Loads what the first step would (an agent's ONNX session), then waits until the consumers
        of every output are known (Zenoh drops what is put before a subscription has propagated) and
        every input's publisher is known to its subscription (DDS discovers each end on its own, and
        a message the reader gets before it knows the writer waits seconds for a retransmission)."""
        if isinstance(self.node, AgentNode):
            self.node.policy  # noqa: B018 - built here, so a broken model fails the start, not a step
        deadline = time.monotonic() + timeout_s
        pending = [p for p in self.consumed]
        listening = [what for what, sub in self.subscriptions.items() if what != "the coordinator's control"]
        pending.append("its replies")  # to the coordinator and to the nodes it feeds
        publishers = {**self.publishers, "its replies": self.ack}
        while (pending or listening) and time.monotonic() < deadline:
            pending = [p for p in pending if not publishers[p].matched()]
            listening = [what for what in listening if not self.subscriptions[what].matched()]
            if pending or listening:
                time.sleep(0.002)
        return pending + listening

    def _send(self, frame: bytes) -> None:
        self.ack.put(frame)

    def _greet(self) -> None:
        """Hello until welcomed (the first puts may be lost while routes form), then `ready`."""
        hello = self.codec.hello(self.name, self.lock, os.getpid(), socket.gethostname())
        deadline = time.monotonic() + 2.0
        while not self.ack.matched() and time.monotonic() < deadline:
            time.sleep(0.002)  # the coordinator's subscription has not reached this process yet
        while True:
            self._send(hello)
            try:
                item = self.inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            if self._is(item, control.WELCOME):
                break
            if item[0] != _CONTROL:
                self.deferred.append(item)
        try:
            unmatched = self._prepare()
        except Exception as error:  # a model that does not load: said to the coordinator, which names it
            self._send(self.codec.error(self.name, f"could not get ready: {type(error).__name__}: "
                                                   f"{' '.join(str(error).split())[:500]}"))
            raise
        self._send(self.codec.ready(self.name, unmatched))

    def serve(self) -> None:
        threading.Thread(target=self._beat, daemon=True).start()
        try:
            self._greet()
            while True:
                item = self.deferred.pop(0) if self.deferred else self.inbox.get()
                self._serve_one(item)
        except _Quit:
            return

    def _serve_one(self, item) -> None:
        try:
            if item[0] == _DATA:
                self._on_data(*item[1:])
                return
            if item[0] == _ANNOUNCE:
                self._on_announce(item[1])
                return
            try:
                msg = self.codec.decode(item[1])
            except ValueError as error:
                raise InterfaceMismatch(f"{self.name} refused a control message: {error}") from None
            if msg["node"] != self.name:
                raise InterfaceMismatch(f"{self.name} refused a control message addressed to '{msg['node']}'")
            if msg["op"] == "quit":
                raise _Quit
            if msg["op"] == "welcome":
                return
            reply = self._handle(msg)
        except _Quit:
            raise
        except AgentpkgError as error:
            reply = self.codec.error(self.name, str(error))
        except Exception as error:  # a bug in a node: the coordinator names the node and stops the run
            traceback.print_exc()
            reply = self.codec.error(self.name, f"{type(error).__name__}: {error}")
        puts, first = self.deferred_puts, 0 if self.every_message else -1
        for port in self.put_order[:self.done_after]:
            for data in puts.get(port, ())[first:]:
                self.publishers[port].put(data)
        self._send(reply)
        for port in self.put_order[self.done_after:]:
            for data in puts.get(port, ())[first:]:
                self.publishers[port].put(data)
        puts.clear()

    def _beat(self) -> None:
        while self._alive:
            if self.parent_pid is not None and os.getppid() != self.parent_pid:
                os._exit(3)  # the coordinator is gone: never linger as an orphan
            self._heartbeat.put(b"")
            time.sleep(HEARTBEAT_S)

    def close(self) -> None:
        self._alive = False
        self.node.close()


def put_order(stack, name: str, consumed: set[str]) -> tuple[list[str], int]:
    """`name`'s wired output ports in the order to put them after a step, and how many go before its
    DONE. First the ports read by a node that gates the world's next step (a source of the world's
    inputs, or of theirs, ...), the most frequent stepper first (the world, which steps last in
    every round, after them), then in stack order; then the rest. The DONE goes right after the
    ports of the first such node, which needs it too (what was published, or the world's outcome):
    the world's DONE follows what the middle level reads, ahead of the low level's inputs."""
    gates, grew = {WORLD}, True
    while grew:
        before = len(gates)
        gates |= {w.src[0] for w in stack.wires if w.dst[0] in gates}
        grew = len(gates) > before
    position = {node: i for i, node in enumerate([*stack.nodes, WORLD])}
    rate = {node: spec.rate_hz or 0.0 for node, spec in stack.nodes.items() if not spec.trigger}

    def urgency(node: str) -> tuple:
        return 0 if node in gates else 1, -rate.get(node, 0.0), position[node]

    def first(port: str) -> tuple:
        return min(urgency(w.dst[0]) for w in stack.wires if w.src == (name, port))

    ports = sorted(consumed, key=lambda port: (first(port), port))
    lead = first(ports[0]) if ports else (1,)
    return ports, 0 if lead[0] else sum(1 for port in ports if first(port)[2] == lead[2])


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
    from agentpkg.runtime import session as stack_session
    from agentpkg.runtime.transport.bus import ZenohBus, is_ros2
    from agentpkg.runtime.transport.zenoh_session import open_session

    if parent_pid is not None:
        die_with_parent()
        if os.getppid() != parent_pid:
            return
    loaded = stack_session.load(stack_path, gui=gui and name == WORLD)
    if name != WORLD and name not in loaded.built.nodes:
        from agentpkg.manifests.errors import StackError, did_you_mean
        known = [WORLD, *loaded.built.nodes]
        raise StackError(f"{stack_path}: no node named '{name}'{did_you_mean(name, known)}",
                         hint=f"Nodes: {', '.join(known)}.")
    bus = open_bus(connect[0], listen=False, name=f"{loaded.built.stack.name}/{name}") if connect and is_ros2(connect[0]) else \
        ZenohBus(open_session(listen, connect))
    process = NodeProcess(loaded.built, name, bus, loaded.lock, parent_pid)
    try:
        process.serve()
    finally:
        process.close()
        bus.close()


if __name__ == "__main__":  # the coordinator's children: `python -m runtime.transport.node_process node ...`
    from agentpkg.runtime.cli.app import main

    main()

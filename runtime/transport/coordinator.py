"""Runs a stack with every node in its own OS process, in lockstep with the in-process semantics.

The `Coordinator` is the Zenoh transport's `Transport` (`runtime.transport.base`): it holds the
conversation with the nodes and composes the parts that do the rest, one concern each:

- `supervisor.Supervisor`: the local node processes, forked at once by one launcher, stopped at the end;
- `control_link.ControlLink`: the Zenoh session (the run's router), control frames out, replies in;
- `watchdog.Watchdog`: a dead or silent node turned into a failure within about a second;
- `node_logs.NodeLogs`: the node processes' log folder, kept only when a node failed;
- `rounds.Rounds`: the episodes, tick by tick with the same `runtime.scheduler.TickPlan` as the
  in-process run, the nodes due at a tick and the world stepped in one round.

What is its own: every node's hello (its lock must be ours) and ready, a round's frames sent and
its replies gathered, a failure turned into `RuntimeFailure` naming the node after the world was
asked to hold the robot still (`WorldNode.safe_stop`, in the world's process), and the end: every
node asked to quit, then made to. The world owns the clock (one tick per world step), so a run is
deterministic and gives the same episodes as the in-process run.
"""
from __future__ import annotations

import atexit
import contextlib
import queue
import signal
import socket
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

from agentpkg.manifests.errors import ConfigError, RuntimeFailure
from agentpkg.manifests.stack import WORLD
from agentpkg.runtime.lock import lock_summary
from agentpkg.runtime.scheduler import EpisodeResult, TickPlan
from agentpkg.runtime.session import LoadedStack
from agentpkg.runtime.transport import control, wire
from agentpkg.runtime.transport.bus import ROS2_ENDPOINT
from agentpkg.runtime.transport.clock import clock_for
from agentpkg.runtime.transport.control_link import ControlLink
from agentpkg.runtime.transport.launcher import Launcher, NodeHandle
from agentpkg.runtime.transport.node_logs import NodeLogs
from agentpkg.runtime.transport.ros2_bus import topic_of
from agentpkg.runtime.transport.rounds import Rounds
from agentpkg.runtime.transport.supervisor import Supervisor, since_process_start
from agentpkg.runtime.transport.watchdog import Watchdog
from agentpkg.runtime.transport.zenoh_session import free_loopback_endpoint

if TYPE_CHECKING:
    from agentpkg.runtime.nodes.base import Episode
    from agentpkg.runtime.transport.base import Clock

START_TIMEOUT_S = 120.0
STOP_CONFIRM_S = 1.0  # how long a failure waits for the world to confirm that the robot holds still
LOCAL_HOSTS = {"localhost", "127.0.0.1", "::1", "local", socket.gethostname()}


class Coordinator:
    def __init__(self, loaded: LoadedStack, realtime: bool = False, listen: str | None = None,
                 external: tuple[str, ...] = (), gui: bool = False, step_timeout_s: float = 60.0,
                 say: Callable[[str], None] = lambda text: None,
                 status: Callable[[str, str, str], None] = lambda name, state, detail: None,
                 clock: Clock | None = None, recorder=None, bus: str = "zenoh"):
        stack = loaded.stack
        self.loaded, self.say, self.status = loaded, say, status
        self.recorder = recorder  # runtime.recording.Recorder, fed by a WireTap once the bus is open
        self.stack_name = wire.check_key_name(stack.name, "stack name")
        self.names = [WORLD, *stack.nodes]
        for name in self.names:
            wire.check_key_name(name, "node name")
        for name in external:
            if name not in self.names:
                raise ConfigError(f"--external {name}: the stack has no such node", hint=f"Nodes: {', '.join(self.names)}.")
        self.remote = {n for n in self.names if n in external or
                       (n != WORLD and stack.nodes[n].host and stack.nodes[n].host not in LOCAL_HOSTS)}
        self.kind = bus  # "zenoh" or "ros2" (runtime.transport.bus): how the processes talk
        if bus == ROS2_ENDPOINT:  # DDS discovery: every process of the domain finds the others, none listens
            for name in [stack.name, *self.names]:
                topic_of(name)
        elif self.remote and not listen:
            raise ConfigError(f"node{'s' if len(self.remote) > 1 else ''} {', '.join(sorted(self.remote))} run elsewhere, "
                              "but this run listens on loopback only",
                              hint="Give --listen tcp/0.0.0.0:7447 (or this host's address) and start them with "
                                   "`runtime node NAME stack.toml --connect tcp/THIS_HOST:7447`.")
        self.endpoint = ROS2_ENDPOINT if bus == ROS2_ENDPOINT else listen or free_loopback_endpoint()
        self.codec = control.Codec(control.Tables(loaded.built))
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()  # replies, launcher and watchdog findings, in order
        self.logs = NodeLogs(self.stack_name)
        self.supervisor = Supervisor(loaded.path, gui, status)
        self.link = ControlLink(self.stack_name, self.names, self.codec, self.inbox)
        self.watchdog = Watchdog(self._fail, self.supervisor.ended, self.link.gone, self.link.beats, self.logs.tail,
                                 step_timeout_s)
        self.rounds = Rounds(TickPlan(stack), self.codec, self.names, stack.wires, loaded.built.world.tick_hz,
                             clock if clock is not None else clock_for(realtime), self._post, self._receive)
        self.tap = None  # runtime.recording.feeds.WireTap, when recording
        self.failed: str | None = None
        self.starting = True  # a failure now is a failure to start
        self.ready_s: dict = {}

    # ---- what the parts hold, by the names a run's callers know -------------------------------
    @property
    def children(self) -> dict[str, NodeHandle]:
        return self.supervisor.children

    @property
    def launcher(self) -> Launcher | None:
        return self.supervisor.launcher

    @property
    def logdir(self) -> Path | None:
        return self.logs.folder

    # ---- the Transport protocol -----------------------------------------------------------------
    def run_episode(self, episode: Episode, on_tick: Callable[[int], None] | None = None) -> EpisodeResult:
        return self.rounds.run_episode(episode, on_tick)

    def report(self) -> dict:
        """The run's processes and each wire's messages, late messages and latencies (every node's stats)."""
        wires = {}
        for reply in self._gather([(name, self.codec.simple("stats", name)) for name in self.names]).values():
            wires.update(reply["wires"])
        return {"kind": self.kind, "endpoint": self.endpoint, "processes": len(self.children),
                "remote_nodes": sorted(self.remote), "ready_s": self.ready_s, "wires": wires}

    # ---- starting -------------------------------------------------------------------------------
    def start(self) -> None:
        """Every local node starts at once (one fork server, `launcher`); then hello, then ready."""
        began = time.perf_counter()
        local = [name for name in self.names if name not in self.remote]
        logdir = self.logs.open(local)
        # `runtime run` prestarted the launcher while it loaded and checked the stack
        expanded = self.loaded.stack.model_dump(mode="json", by_alias=True, exclude={"package", "expose"}) \
            if self.loaded.expanded is not None else None  # composites: as expanded here
        self.supervisor.start(self.endpoint, logdir, self.loaded.agents, local,
                              on_failed=lambda text: self.inbox.put({"op": "launcher", "error": text}), spec=expanded,
                              every_message=self.recorder is not None)  # else a world batch puts its last messages
        self.link.open(self.endpoint)
        if self.recorder is not None:
            self._record()
        for name in sorted(self.remote):
            self.status(name, "waiting", "started by hand")
            how = (f"runtime ros2 node {name} --stack {self.loaded.path}" if self.kind == ROS2_ENDPOINT else
                   f"runtime node {name} {self.loaded.path} --connect {self.endpoint}")
            self.say(f"waiting for node '{name}': start it with `{how}`")
        self.watchdog.start()
        self._greet()
        if self.tap is not None:
            self.tap.wait_connected()
        self.starting = False
        self.ready_s = {"start": round(time.perf_counter() - began, 3), "since_process_start": since_process_start(),
                        "cpu_s": round(time.process_time(), 2),  # this process's CPU: wall time under load is noisy
                        "launcher_cpu_s": self.supervisor.launcher_cpu_s()}

    def _greet(self) -> None:
        """Hello from every node (its lock must be ours): welcome; then `ready` once its model is
        loaded and its consumers are known. All nodes do this at the same time."""
        waiting, greeted, deadline = set(self.names), set(), time.monotonic() + START_TIMEOUT_S
        while waiting:
            reply = self._next(deadline, "to start")
            name = reply.get("node")
            if name not in waiting:
                continue
            if reply["op"] == "hello":
                ours = lock_summary(self.loaded.agents)  # the agents every node runs (composites expanded)
                if reply["lock"] != ours:
                    raise RuntimeFailure(f"node '{name}' on {reply['host']} resolved other agents than this run: "
                                         f"{reply['lock']} vs {ours}",
                                         hint="Lock the stack (`runtime lock`) and install the same versions on every host.")
                if name not in greeted:
                    greeted.add(name)
                    self.status(name, "loading", "loading its model, waiting for its consumers")
                self.link.send(name, self.codec.simple("welcome", name))  # again for a repeated hello: one was lost
            elif reply["op"] == "ready":
                if reply["unmatched"]:
                    raise RuntimeFailure(f"node '{name}': not connected after 10 s: {', '.join(reply['unmatched'])} "
                                         "(an output: no route to its consumers; an input: its publisher unknown)")
                waiting.discard(name)
                self.status(name, "ready", "")

    # ---- recording (runtime run --record) ------------------------------------------------------
    def _record(self) -> None:
        """The recording's tap on every wired output's data key, subscribed before the first reset
        (where the first data go out); it settles each episode with a round every node answers."""
        from agentpkg.runtime.recording.feeds import WireTap

        self.tap = WireTap(self.recorder, self.stack_name, self.link.bus, self.codec,
                           lambda: self._gather([(name, self.codec.simple("stats", name)) for name in self.names]))

    # ---- talking to nodes -----------------------------------------------------------------------
    def _fail(self, name: str, reason: str) -> None:
        """The watchdog's findings: the first one ends the run (the rest are its echoes)."""
        if self.failed is None:
            self.failed = name
            self.inbox.put({"op": "dead", "node": name, "reason": reason})

    def _next(self, deadline: float | None, what: str) -> dict:
        try:
            reply = self.inbox.get(timeout=None if deadline is None else max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            raise RuntimeFailure(f"stack '{self.stack_name}': not every node came up {what} "
                                 f"within {START_TIMEOUT_S:g} s", hint=self.logs.keep()) from None
        op = reply.get("op")
        if op in ("dead", "error", "launcher"):
            hint = self.logs.keep()
            if op == "launcher":
                raise RuntimeFailure(f"stack '{self.stack_name}': the node processes could not start: {reply['error']}",
                                     hint=hint)
            name, reason = reply["node"], reply.get("reason") or reply.get("error")
            self.failed = self.failed or name
            self.status(name, "failed", reason)
            verb = "failed to start" if self.starting else "failed"
            raise RuntimeFailure(f"node '{name}' {verb}: {reason}. {self._stop_robot(name)}", hint=hint)
        return reply

    def _gather(self, sends: list[tuple[str, bytes]]) -> dict[str, dict]:
        """Puts every frame at once, then waits for each node's reply (a round)."""
        wanted, began = {name for name, _ in sends}, time.monotonic()
        self.watchdog.waiting = (sends[0][0], began)  # the step timeout counts from the round's start
        for name, frame in sends:
            self.link.send(name, frame)
        replies = {}
        while len(replies) < len(wanted):
            reply = self._next(None, "")
            name = reply.get("node")
            if name in wanted and reply["op"] not in ("hello", "ready"):
                replies[name] = reply
                self.watchdog.waiting = next(((n, began) for n in wanted if n not in replies), None)
        self.watchdog.waiting = None
        return replies

    def _post(self, sends: list[tuple[str, bytes]]) -> None:
        for name, frame in sends:
            self.link.send(name, frame)

    def _receive(self, waiting: tuple[str, float] | None) -> dict:
        """The next reply (a repeated hello or ready left out); `waiting`, the node awaited longest and
        since when (monotonic), is what the watchdog's step timeout measures."""
        self.watchdog.waiting = waiting
        try:
            while True:
                reply = self._next(None, "")
                if reply["op"] not in ("hello", "ready"):
                    return reply
        finally:
            self.watchdog.waiting = None

    def _stop_robot(self, failed: str) -> str:
        """The world's safe stop (zero joint velocity, nothing opened), unless the world is what failed."""
        if self.starting or failed == WORLD or WORLD in self.link.gone:
            return ("The other nodes are stopped." if self.starting
                    else "The world process is gone; the simulated robot stopped with it.")
        self.link.send(WORLD, self.codec.step(WORLD, self.rounds.episode, 0, 0.0, self.rounds.world_inputs,
                                              op=control.STOP))
        deadline = time.monotonic() + STOP_CONFIRM_S
        while time.monotonic() < deadline:
            try:
                reply = self.inbox.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                break
            if reply.get("node") == WORLD and reply.get("op") == "stopped":
                return ("The robot was sent zero joint velocity." if reply["stopped"]
                        else "The world has no velocity input to zero.")
        return f"The world did not confirm a stop within {STOP_CONFIRM_S:g} s."

    # ---- the end --------------------------------------------------------------------------------
    def close(self) -> None:
        """Asks every node to quit, then makes sure (`Supervisor.stop`); the logs go unless kept."""
        self.watchdog.stop()
        if self.failed is not None:
            self.supervisor.kill(self.failed)  # a hung node would not answer `quit`: do not wait for it
        if self.link.is_open:
            for name in self.names:
                self.link.send(name, self.codec.simple("quit", name))
        self.supervisor.stop()
        self.link.close()
        self.logs.close()


@contextlib.contextmanager
def zenoh_coordinator(loaded: LoadedStack, **options) -> Iterator[Coordinator]:
    """A started coordinator; on leaving (an error, Ctrl-C, SIGTERM or exit) no child is left behind."""
    coordinator = Coordinator(loaded, **options)

    def terminate(signum, frame):
        raise KeyboardInterrupt  # unwinds through the `finally` below, like Ctrl-C

    previous = signal.signal(signal.SIGTERM, terminate) if threading.current_thread() is threading.main_thread() else None
    atexit.register(coordinator.close)
    try:
        coordinator.start()
        yield coordinator
    finally:
        coordinator.close()
        atexit.unregister(coordinator.close)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)

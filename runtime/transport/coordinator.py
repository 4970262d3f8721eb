"""Runs a stack with every node in its own OS process, in lockstep with the in-process semantics.

The coordinator is the run's Zenoh router. Its launcher forks a process per node, all at once;
each says hello and then ready. It drives the episodes with `runtime.scheduler.TickPlan`, the same
due/trigger logic as the in-process `Scheduler`, in rounds: the nodes due at a tick and the world
get their steps together (with the sequence numbers their inputs must reach, or CHAINED for a
source in the same round), and reply with the sequence numbers they published.
The world owns the clock (one tick per world step), so a run is deterministic and gives the same
episodes as the in-process run. A watchdog turns a dead or silent node into `RuntimeFailure`
within about a second; the robot is then sent zero velocity and every child is stopped.

Node processes log to a temporary folder (`agentpkg-<stack>-*`). It is removed when the run ends,
however it ends, unless a node failed: then it is kept and its path is said, so the logs can be read.
"""
from __future__ import annotations

import atexit
import contextlib
import os
import queue
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

import zenoh

from manifests.errors import ConfigError, RuntimeFailure
from manifests.stack import WORLD
from runtime.scheduler import TickPlan
from runtime.session import LoadedStack
from runtime.transport import control, wire
from runtime.transport.rounds import Rounds, cpu_seconds, since_process_start
from runtime.transport import launcher
from runtime.transport.launcher import Launcher, NodeHandle
from runtime.transport.zenoh_session import free_loopback_endpoint, open_session

HEARTBEAT_TIMEOUT_S = 1.0
START_TIMEOUT_S = 120.0
LOCAL_HOSTS = {"localhost", "127.0.0.1", "::1", "local", socket.gethostname()}


class Coordinator(Rounds):
    def __init__(self, loaded: LoadedStack, realtime: bool = False, listen: str | None = None,
                 external: tuple[str, ...] = (), gui: bool = False, step_timeout_s: float = 60.0,
                 say: Callable[[str], None] = lambda text: None,
                 status: Callable[[str, str, str], None] = lambda name, state, detail: None):
        stack = loaded.stack
        self.loaded, self.realtime, self.gui, self.say, self.status = loaded, realtime, gui, say, status
        self.stack_name = wire.check_key_name(stack.name, "stack name")
        self.names = [WORLD, *stack.nodes]
        for name in self.names:
            wire.check_key_name(name, "node name")
        for name in external:
            if name not in self.names:
                raise ConfigError(f"--external {name}: the stack has no such node", hint=f"Nodes: {', '.join(self.names)}.")
        self.remote = {n for n in self.names if n in external or
                       (n != WORLD and stack.nodes[n].host and stack.nodes[n].host not in LOCAL_HOSTS)}
        if self.remote and not listen:
            raise ConfigError(f"node{'s' if len(self.remote) > 1 else ''} {', '.join(sorted(self.remote))} run elsewhere, "
                              "but this run listens on loopback only",
                              hint="Give --listen tcp/0.0.0.0:7447 (or this host's address) and start them with "
                                   "`runtime node NAME stack.toml --connect tcp/THIS_HOST:7447`.")
        self.endpoint = listen or free_loopback_endpoint()
        self.plan = TickPlan(stack)
        self.codec = control.Codec(control.Tables(loaded.built))
        self.wire_index = {(w.dst[0], w.dst[1], w.src): i for i, w in enumerate(stack.wires)}
        self.step_timeout_s = step_timeout_s
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.children: dict[str, NodeHandle] = {}
        self.launcher: Launcher | None = None
        self.logs: dict[str, Path] = {}
        self.beats: dict[str, float] = {}
        self.gone: dict[str, str] = {}
        self.failed: str | None = None
        self.starting = True  # a failure now is a failure to start
        self.waiting: tuple[str, float] | None = None
        self.world_inputs: list = []
        self.episode = 0
        self.session: zenoh.Session | None = None
        self.logdir: Path | None = None
        self.keep_logs = False  # set when a node failed: its log explains why
        self._watching = False
        self.ready_s: dict = {}

    # ---- starting -------------------------------------------------------------------------------
    def start(self) -> None:
        """Every local node starts at once (one fork server, `launcher`); then hello, then ready."""
        began = time.perf_counter()
        self.logdir = Path(tempfile.mkdtemp(prefix=f"agentpkg-{self.stack_name}-"))
        local = [name for name in self.names if name not in self.remote]
        for name in local:
            self.logs[name] = self.logdir / f"{name}.log"
        if local:  # `runtime run` prestarted it while it loaded and checked the stack
            self.launcher = launcher.take(self.loaded.path, self.gui)
            self.launcher.go(self.endpoint, self.logdir, self.loaded.agents, local, on_started=self._on_started,
                             on_failed=lambda text: self.inbox.put({"op": "launcher", "error": text}))
        self.session = open_session(listen=[self.endpoint])
        root = f"{wire.ROOT}/{self.stack_name}"
        self._subs = [
            self.session.declare_subscriber(f"{root}/_ack/*", self._on_ack),
            self.session.declare_subscriber(f"{root}/_hb/*", lambda s: self.beats.__setitem__(str(s.key_expr).rsplit("/", 1)[1], time.monotonic())),
            self.session.liveliness().declare_subscriber(f"{root}/_alive/*", self._on_liveliness),
        ]
        self.token = self.session.liveliness().declare_token(wire.control_key(self.stack_name, "_alive", wire.COORDINATOR))
        self.ctl = {n: self.session.declare_publisher(wire.control_key(self.stack_name, "_ctl", n),
                                                      congestion_control=zenoh.CongestionControl.BLOCK) for n in self.names}
        for name in sorted(self.remote):
            self.status(name, "waiting", "started by hand")
            self.say(f"waiting for node '{name}': start it with `runtime node {name} {self.loaded.path} "
                     f"--connect {self.endpoint}`")
        self._watching = True
        threading.Thread(target=self._watch, daemon=True).start()
        self._greet()
        self.starting = False
        self.ready_s = {"start": round(time.perf_counter() - began, 3), "since_process_start": since_process_start(),
                        "cpu_s": round(time.process_time(), 2),  # this process's CPU: wall time under load is noisy
                        "launcher_cpu_s": cpu_seconds(self.launcher.process.pid) if self.launcher else None}

    def _on_started(self, handle: NodeHandle) -> None:
        self.children[handle.name] = handle
        self.status(handle.name, "starting", f"pid {handle.pid}")

    def _on_ack(self, sample: zenoh.Sample) -> None:
        sender = str(sample.key_expr).rsplit("/", 1)[1]
        try:
            reply = self.codec.decode(sample.payload.to_bytes())
        except ValueError as error:
            reply = {"op": "error", "node": sender, "error": f"sent an invalid control message: {error}"}
        if reply["node"] != sender:
            reply = {"op": "error", "node": sender, "error": f"sent a control message in the name of '{reply['node']}'"}
        self.inbox.put(reply)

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
                if reply["lock"] != self.loaded.lock:
                    raise RuntimeFailure(f"node '{name}' on {reply['host']} resolved other agents than this run: "
                                         f"{reply['lock']} vs {self.loaded.lock}",
                                         hint="Lock the stack (`runtime lock`) and install the same versions on every host.")
                if name not in greeted:
                    greeted.add(name)
                    self.status(name, "loading", "loading its model, waiting for its consumers")
                self.ctl[name].put(self.codec.simple("welcome", name))  # again for a repeated hello: one was lost
            elif reply["op"] == "ready":
                if reply["unmatched"]:
                    raise RuntimeFailure(f"node '{name}': no route to the consumers of {', '.join(reply['unmatched'])} "
                                         "after 10 s")
                waiting.discard(name)
                self.status(name, "ready", "")

    # ---- liveness -------------------------------------------------------------------------------
    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[1]
        if sample.kind == zenoh.SampleKind.DELETE and name in self.names:
            self.gone[name] = "its Zenoh session closed (liveliness token withdrawn)"

    def _fail(self, name: str, reason: str) -> None:
        if self.failed is None:
            self.failed = name
            self.inbox.put({"op": "dead", "node": name, "reason": reason})

    def _watch(self) -> None:
        while self._watching:
            now = time.monotonic()
            for name, proc in list(self.children.items()):
                code = proc.poll()
                if code is not None:
                    how = f"killed by signal {-code}" if code < 0 else f"exit status {code}"
                    self._fail(name, f"its process {proc.pid} ended ({how}){self._log_tail(name)}")
            for name, reason in list(self.gone.items()):
                self._fail(name, reason)
            for name, last in list(self.beats.items()):
                if now - last > HEARTBEAT_TIMEOUT_S:
                    self._fail(name, f"no heartbeat for {now - last:.1f} s (hung, stopped or unreachable)")
            if self.waiting and now - self.waiting[1] > self.step_timeout_s:
                self._fail(self.waiting[0], f"did not answer within {self.step_timeout_s:g} s")
            time.sleep(0.05)

    def _log_tail(self, name: str) -> str:
        try:
            lines = self.logs[name].read_text(errors="replace").strip().splitlines()[-3:]
        except (KeyError, OSError):
            return ""
        return (": " + " | ".join(lines)) if lines else ""

    # ---- talking to nodes -----------------------------------------------------------------------
    def _next(self, deadline: float | None, what: str) -> dict:
        try:
            reply = self.inbox.get(timeout=None if deadline is None else max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            self.keep_logs = True
            raise RuntimeFailure(f"stack '{self.stack_name}': not every node came up {what} "
                                 f"within {START_TIMEOUT_S:g} s", hint=f"Node logs: {self.logdir}") from None
        op = reply.get("op")
        if op in ("dead", "error", "launcher"):
            self.keep_logs = True
            if op == "launcher":
                raise RuntimeFailure(f"stack '{self.stack_name}': the node processes could not start: {reply['error']}",
                                     hint=f"Node logs: {self.logdir}")
            name, reason = reply["node"], reply.get("reason") or reply.get("error")
            self.failed = self.failed or name
            self.status(name, "failed", reason)
            verb = "failed to start" if self.starting else "failed"
            raise RuntimeFailure(f"node '{name}' {verb}: {reason}. {self._stop_robot(name)}",
                                 hint=f"Node logs: {self.logdir}")
        return reply

    def _call(self, name: str, frame: bytes) -> dict:
        return self._gather([(name, frame)])[name]

    def _gather(self, sends: list[tuple[str, bytes]]) -> dict[str, dict]:
        """Puts every frame at once, then waits for each node's reply (a round)."""
        wanted = {name for name, _ in sends}
        self.waiting = (sends[0][0], time.monotonic())
        for name, frame in sends:
            self.ctl[name].put(frame)
        replies = {}
        while len(replies) < len(wanted):
            reply = self._next(None, "")
            name = reply.get("node")
            if name in wanted and reply["op"] not in ("hello", "ready"):
                replies[name] = reply
                self.waiting = next(((n, self.waiting[1]) for n in wanted if n not in replies), None)
        self.waiting = None
        return replies

    def _stop_robot(self, failed: str) -> str:
        """Zero velocity to the robot through the world, unless the world itself is what failed."""
        if self.starting or failed == WORLD or WORLD in self.gone:
            return ("The other nodes are stopped." if self.starting
                    else "The world process is gone; the simulated robot stopped with it.")
        self.ctl[WORLD].put(self.codec.step(WORLD, self.episode, 0, 0.0, self.world_inputs, op=control.STOP))
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            try:
                reply = self.inbox.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                break
            if reply.get("node") == WORLD and reply.get("op") == "stopped":
                return ("The robot was sent zero joint velocity." if reply["stopped"]
                        else "The world has no velocity input to zero.")
        return "The world did not confirm a stop within 1 s."

    # ---- the end --------------------------------------------------------------------------------
    def transport_report(self) -> dict:
        wires = {}
        for reply in self._gather([(name, self.codec.simple("stats", name)) for name in self.names]).values():
            wires.update(reply["wires"])
        return {"kind": "zenoh", "endpoint": self.endpoint, "processes": len(self.children),
                "remote_nodes": sorted(self.remote), "ready_s": self.ready_s, "wires": wires}

    def close(self) -> None:
        """Asks every node to quit, then makes sure: SIGTERM, SIGKILL to the process group."""
        self._watching = False
        failed = self.children.get(self.failed or "")
        if failed is not None and failed.poll() is None:
            failed.kill()  # a hung node would not answer `quit`: do not wait for it
        if self.session is not None and not self.session.is_closed():
            for name in self.names:
                self.ctl[name].put(self.codec.simple("quit", name))
        deadline = time.monotonic() + 2.0
        for proc in self.children.values():
            proc.wait(timeout=max(0.05, deadline - time.monotonic()))
        started = self.launcher
        if started is not None:
            for sig in (signal.SIGTERM, signal.SIGKILL):  # the launcher's group holds every node process
                alive = [p for p in self.children.values() if p.poll() is None]
                if not alive and started.process.poll() is not None:
                    break
                try:
                    os.killpg(started.group, sig)
                except ProcessLookupError:
                    pass
                try:
                    started.process.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    pass
            with contextlib.suppress(subprocess.TimeoutExpired):
                started.process.wait(timeout=2.0)
        if self.session is not None and not self.session.is_closed():
            self.session.close()
        self._clean_logs()

    def _clean_logs(self) -> None:
        """Removes the log folder once the children are gone, unless a node failed."""
        logdir, self.logdir = self.logdir, None  # close() runs twice (finally, atexit): once is enough
        # when kept, the RuntimeFailure that set keep_logs names the folder in its hint
        if logdir is not None and not self.keep_logs:
            shutil.rmtree(logdir, ignore_errors=True)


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

"""Starting a stack's node processes in parallel: one fork server builds the stack once, then forks.

Every node process needs the same imports (numpy, onnxruntime, pybullet, the runtime) and the same
built stack; paying for them once per process cost most of the 20-24 s the five-node stack took to
start on a 2-core machine. So `runtime run` starts one launcher (`python -m
agentpkg.runtime.transport.launcher`) as it begins; it imports everything the stack's nodes need while the
command loads and checks the stack, then (told by `go`) builds the stack once with the agents the
command resolved and checked, and forks a child per node. Each child opens its own bus (a Zenoh session or a ROS 2 node, `runtime.transport.bus`)
(the launcher never opens one, so no Zenoh or DDS threads are lost in a fork) and serves its
node. The launcher reports on stdout, one line each:

    started NAME PID        a node's process exists
    exited NAME PID CODE    it ended (CODE < 0: killed by signal -CODE)
    failed TEXT             the launcher itself could not load the stack (it exits 2)

Children die with the launcher (PR_SET_PDEATHSIG), and the launcher with the coordinator; all of
them share the launcher's process group, so one `killpg` stops the lot.
"""
from __future__ import annotations

import atexit
import collections
import contextlib
import dataclasses
import json
import os
import select
import signal
import subprocess
import sys
import threading
import traceback
from pathlib import Path
from typing import Callable

GO_TIMEOUT_S = 60.0


class NodeHandle:
    """A node's process as the coordinator sees it (a grandchild: the launcher reaps it)."""

    def __init__(self, name: str, pid: int):
        self.name, self.pid = name, pid
        self.returncode: int | None = None
        self.ended = threading.Event()

    def poll(self) -> int | None:
        return self.returncode

    def kill(self) -> None:
        try:
            os.kill(self.pid, 9)
        except ProcessLookupError:
            pass

    def wait(self, timeout: float) -> int | None:
        self.ended.wait(timeout)
        return self.returncode


class Launcher:
    """The coordinator's side: starts the fork server (it imports and loads the stack at once), then
    `go` tells it where to connect and which nodes to fork, and its report lines become callbacks."""

    def __init__(self, stack_path: Path, gui: bool):
        self.stack_path, self.gui = Path(stack_path).resolve(), gui
        command = [sys.executable, "-m", "agentpkg.runtime.transport.launcher", str(self.stack_path), str(os.getpid()),
                   "1" if gui else "0"]
        self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, process_group=0)
        self.errors: collections.deque[str] = collections.deque(maxlen=20)
        self.handles: dict[str, NodeHandle] = {}
        threading.Thread(target=self._drain, daemon=True).start()

    def go(self, endpoint: str, logdir: Path, agents: dict, names: list[str],
           on_started: Callable[[NodeHandle], None], on_failed: Callable[[str], None],
           spec: dict | None = None, every_message: bool = True) -> None:
        """Fork `names`, built with `agents` (node -> ResolvedAgent, as this process resolved them);
        `spec`: the stack as this process expanded it (runtime/composite), when it nests composites."""
        self.callbacks = on_started, on_failed
        threading.Thread(target=self._read, daemon=True).start()
        resolved = json.dumps({name: {**dataclasses.asdict(agent), "path": str(agent.path)}
                               for name, agent in agents.items()})  # JSON escapes tabs and newlines
        try:
            expanded = json.dumps(spec) if spec is not None else "{}"
            fields = [endpoint, str(logdir), "every" if every_message else "latest", resolved, expanded, *names]
            self.process.stdin.write(("\t".join(fields) + "\n").encode())
            self.process.stdin.flush()
        except (BrokenPipeError, ValueError):
            pass  # it has ended: its report (or its exit) says why

    def _drain(self) -> None:
        for raw in self.process.stderr:
            self.errors.append(raw.decode(errors="replace").rstrip())

    def _read(self) -> None:
        on_started, on_failed = self.callbacks
        reported = False
        for raw in self.process.stdout:
            kind, _, rest = raw.decode(errors="replace").strip().partition(" ")
            if kind == "started":
                name, pid = rest.split()
                self.handles[name] = handle = NodeHandle(name, int(pid))
                on_started(handle)
            elif kind == "exited":
                name, _, code = rest.split()
                handle = self.handles[name]
                handle.returncode = int(code)
                handle.ended.set()
            elif kind == "failed":
                reported = True
                on_failed(rest)
        code = self.process.wait()
        if not reported and not self.handles:
            tail = " | ".join(list(self.errors)[-3:])
            on_failed(f"the node launcher ended (exit status {code}){': ' + tail if tail else ''}")

    @property
    def group(self) -> int:
        return self.process.pid

    def stop(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.group, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=2.0)


_early: Launcher | None = None


def prestart(stack_path: Path, gui: bool) -> None:
    """Starts the launcher now, so its imports and load overlap this process's own load and checks
    (it forks nothing before `go`, and leaves by itself if no `go` comes within GO_TIMEOUT_S)."""
    global _early
    discard()
    _early = Launcher(stack_path, gui)
    atexit.register(discard)


def take(stack_path: Path, gui: bool) -> Launcher:
    """The prestarted launcher when it is for this stack and still running, else a new one."""
    global _early
    early, _early = _early, None
    if early is not None and early.stack_path == Path(stack_path).resolve() and early.gui == gui \
            and early.process.poll() is None:
        return early
    if early is not None:
        early.stop()
    return Launcher(stack_path, gui)


def discard() -> None:
    global _early
    early, _early = _early, None
    if early is not None:
        early.stop()


# ---- the fork server (its own process) ------------------------------------------------------
class _Loaded:
    """What a node process needs of a loaded stack: the built nodes and the lock."""

    def __init__(self, built, lock: dict):
        self.built, self.lock = built, lock


def _built(spec, agents: dict, gui: bool) -> _Loaded:
    """The stack built with exactly the agents the coordinator resolved and checked: no second
    registry lookup (it could resolve a version published in between)."""
    from agentpkg.runtime.graph import build_stack
    from agentpkg.runtime.lock import lock_summary
    from agentpkg.runtime.nodes.agent_node import ResolvedAgent

    resolved = {name: ResolvedAgent(**{**fields, "path": Path(fields["path"])}) for name, fields in agents.items()}
    return _Loaded(build_stack(spec, resolved, gui=gui), lock_summary(resolved))


def _report(line: str) -> None:
    os.write(1, (line + "\n").encode())


def _child(loaded, name: str, endpoint: str, logdir: str, parent: int, every_message: bool) -> int:
    """A forked node process: its log, its own Zenoh session, its node served until `quit`."""
    from agentpkg.manifests.errors import AgentpkgError
    from agentpkg.runtime.transport.bus import open_bus
    from agentpkg.runtime.transport.node_process import NodeProcess, die_with_parent

    die_with_parent()
    log = os.open(os.path.join(logdir, f"{name}.log"), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    for fd in (1, 2):
        os.dup2(log, fd)
    os.close(log)
    try:
        bus = open_bus(endpoint, listen=False, name=f"{loaded.built.stack.name}/{name}")
        process = NodeProcess(loaded.built, name, bus, loaded.lock, parent_pid=parent, every_message=every_message)
        try:
            process.serve()
        finally:
            process.close()
            bus.close()
        return 0
    except AgentpkgError as error:
        print(f"error: {error}", flush=True)
        return 1
    except BaseException:  # a bug in a node: its log has the traceback, the coordinator its last lines
        traceback.print_exc()
        sys.stderr.flush()
        return 1


def main(argv: list[str]) -> int:
    from agentpkg.runtime.transport.node_process import die_with_parent

    stack, parent, gui = argv
    die_with_parent()
    if os.getppid() != int(parent):
        return 0
    try:
        from agentpkg.manifests.stack import load_stack
        from agentpkg.runtime.graph import build_stack

        spec = load_stack(Path(stack))[0]
        build_stack(spec, {}, problems=[])  # imports every node's module now, while the coordinator checks
    except Exception as error:  # noqa: BLE001 - said to the coordinator, which names it
        _report(f"failed could not load {stack}: {' '.join(str(error).split())}")
        return 2
    # the coordinator says where to connect, which agents it resolved and checked, and what to fork
    if not select.select([0], [], [], GO_TIMEOUT_S)[0]:
        return 0
    line = sys.stdin.readline().rstrip("\n")
    if not line:
        return 0
    endpoint, logdir, messages, agents_json, expanded, *names = line.split("\t")
    try:
        if expanded != "{}":  # the coordinator's expansion of the stack's composites, not the file as written
            from agentpkg.manifests.stack import StackFile

            spec = StackFile.model_validate(json.loads(expanded))
        loaded = _built(spec, json.loads(agents_json), gui == "1")
    except Exception as error:  # noqa: BLE001
        _report(f"failed could not build {stack}: {' '.join(str(error).split())}")
        return 2
    sys.stdout.flush()
    sys.stderr.flush()
    children: dict[int, str] = {}
    me = os.getpid()
    for name in names:
        pid = os.fork()
        if pid == 0:
            code = 1
            atexit._clear()  # the launcher's exit handlers are not the child's
            try:
                code = _child(loaded, name, endpoint, logdir, me, messages == "every")
            finally:
                atexit._run_exitfuncs()  # the child's own (a world's temporary robot files)
                os._exit(code)  # never unwind into the launcher's loop
        children[pid] = name
        _report(f"started {name} {pid}")
    while children:
        try:
            pid, status = os.wait()
        except ChildProcessError:
            break
        name = children.pop(pid, None)
        if name is not None:
            code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
            _report(f"exited {name} {pid} {code}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

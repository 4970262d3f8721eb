"""Supervision of a Zenoh run's local node processes: started together, watched, none left behind.

One launcher (`runtime.transport.launcher`, prestarted by `runtime run` while it loads the stack)
forks every local node at once. `Supervisor` keeps a `NodeHandle` per node (its pid and, once the
launcher reports it, its exit status), says which processes have ended (`ended`, read by the
watchdog), and `stop` makes sure of the end: the processes that did not quit when asked get
SIGTERM, then SIGKILL, through the launcher's process group, which holds every node process.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Callable

from agentpkg.runtime.transport import launcher
from agentpkg.runtime.transport.launcher import Launcher, NodeHandle

STOP_GRACE_S = 2.0  # how long the nodes asked to quit get before the signals


class Supervisor:
    def __init__(self, stack_path: Path, gui: bool,
                 status: Callable[[str, str, str], None] = lambda name, state, detail: None):
        self.stack_path, self.gui, self.status = stack_path, gui, status
        self.children: dict[str, NodeHandle] = {}
        self.launcher: Launcher | None = None

    def start(self, endpoint: str, logdir: Path, agents: dict, names: list[str],
              on_failed: Callable[[str], None], spec: dict | None = None, every_message: bool = True) -> None:
        """Forks `names` (built with `agents`, as this process resolved them), all at once; each
        connects to `endpoint` and logs in `logdir`. `on_failed(text)` if the launcher cannot."""
        if not names:
            return
        self.launcher = launcher.take(self.stack_path, self.gui)
        self.launcher.go(endpoint, logdir, agents, names, on_started=self._on_started, on_failed=on_failed, spec=spec,
                         every_message=every_message)

    def _on_started(self, handle: NodeHandle) -> None:
        self.children[handle.name] = handle
        self.status(handle.name, "starting", f"pid {handle.pid}")

    def ended(self) -> list[tuple[str, str]]:
        """(node, how it ended) for every node process that is gone."""
        gone = []
        for name, proc in list(self.children.items()):
            code = proc.poll()
            if code is not None:
                how = f"killed by signal {-code}" if code < 0 else f"exit status {code}"
                gone.append((name, f"its process {proc.pid} ended ({how})"))
        return gone

    def kill(self, name: str) -> None:
        """SIGKILL to one node's process (a hung node would not answer `quit`)."""
        handle = self.children.get(name)
        if handle is not None and handle.poll() is None:
            handle.kill()

    def stop(self) -> None:
        """After the nodes were asked to quit: waits for them, then signals the launcher's group."""
        deadline = time.monotonic() + STOP_GRACE_S
        for proc in self.children.values():
            proc.wait(timeout=max(0.05, deadline - time.monotonic()))
        started = self.launcher
        if started is None:
            return
        for sig in (signal.SIGTERM, signal.SIGKILL):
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

    def launcher_cpu_s(self) -> float | None:
        return cpu_seconds(self.launcher.process.pid) if self.launcher else None


def since_process_start() -> float | None:
    """Seconds since this process began (Linux, 10 ms resolution): the start-up a user waits for."""
    try:
        started = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
        return round(float(Path("/proc/uptime").read_text().split()[0]) - started, 2)
    except (OSError, ValueError, IndexError):
        return None


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of a process so far (Linux)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return round((int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK"), 2)
    except (OSError, ValueError, IndexError):
        return None

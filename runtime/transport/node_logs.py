"""Log retention for a Zenoh run: one folder of node logs, removed at the end unless a node failed.

The node processes started on this host log to `NAME.log` in a temporary folder,
`agentpkg-<stack>-*` under the system temp directory. `close` removes it when the run ends,
however it ends (done, Ctrl-C, SIGTERM, an error), unless `keep` was called because a node
failed: then it stays, and the error that ended the run names it (`keep` gives that hint).
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path


class NodeLogs:
    def __init__(self, stack_name: str):
        self.stack_name = stack_name
        self.folder: Path | None = None
        self.paths: dict[str, Path] = {}
        self.kept = False

    def open(self, names: list[str]) -> Path:
        """A new folder, with the log path of each of `names` (the node processes write them)."""
        self.folder = Path(tempfile.mkdtemp(prefix=f"agentpkg-{self.stack_name}-"))
        self.paths = {name: self.folder / f"{name}.log" for name in names}
        return self.folder

    def tail(self, name: str, lines: int = 3) -> str:
        """": line | line | line", the end of a node's log, to append to a failure; "" when there is none."""
        try:
            last = self.paths[name].read_text(errors="replace").strip().splitlines()[-lines:]
        except (KeyError, OSError):
            return ""
        return (": " + " | ".join(last)) if last else ""

    def keep(self) -> str:
        """Keeps the folder past the run (a node failed: its log says why); the hint that names it."""
        self.kept = True
        return f"Node logs: {self.folder}"

    def close(self) -> None:
        """Removes the folder, unless it is kept; once (a run closes on `finally` and again at exit)."""
        folder, self.folder = self.folder, None
        if folder is not None and not self.kept:
            shutil.rmtree(folder, ignore_errors=True)

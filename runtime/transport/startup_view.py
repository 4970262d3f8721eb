"""The start-up status of a Zenoh run: one live table row per node (starting, loading, ready, failed).

The coordinator calls `update(name, state, detail)` as each node's process appears, says hello
and is ready; the table is drawn on stderr (stdout may carry a JSON report) while the nodes start
and left on screen once they are all up, with each node's time since the command began.
"""
from __future__ import annotations

import contextlib
import threading
import time
from typing import Iterator

from rich.console import Console
from rich.live import Live
from rich.table import Table
from rich.text import Text

STYLES = {"starting": "yellow", "loading": "cyan", "ready": "green", "failed": "bold red", "waiting": "magenta"}
SHOWN = {"loading": "loading model"}


class StartupView:
    def __init__(self, console: Console | None, started: float):
        self.console, self.started = console, started
        self.rows: dict[str, tuple[str, str, float]] = {}
        self.lock = threading.Lock()
        self.live: Live | None = None

    def update(self, name: str, state: str, detail: str = "") -> None:
        with self.lock:
            self.rows[name] = (state, detail, time.perf_counter() - self.started)
            if self.live is not None:
                self.live.update(self.table())

    def table(self) -> Table:
        table = Table(title="starting the node processes", title_justify="left", show_edge=False)
        for column in ("node", "state", "at (s)", "detail"):
            table.add_column(column, justify="right" if column == "at (s)" else "left")
        for name, (state, detail, at) in self.rows.items():
            table.add_row(Text(name), Text(SHOWN.get(state, state), style=STYLES.get(state, "")), f"{at:.2f}",
                          Text(" ".join(detail.split())[:160]))
        return table


@contextlib.contextmanager
def startup_view(console: Console, enabled: bool = True, started: float | None = None) -> Iterator[StartupView]:
    """A live table on `console` while the block runs (nothing is drawn when not `enabled`)."""
    view = StartupView(console, started if started is not None else time.perf_counter())
    if not enabled:
        yield view
        return
    with Live(view.table(), console=console, refresh_per_second=10, transient=False) as live:
        view.live = live
        try:
            yield view
        finally:
            with view.lock:
                live.update(view.table())
                view.live = None

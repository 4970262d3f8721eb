"""The Zenoh run's watchdog: a node that died, left or froze becomes one failure within about a second.

A thread looks every 50 ms for a node process that ended (`Supervisor.ended`, with the end of its
log), a node whose Zenoh session closed (its liveliness token withdrawn), a heartbeat older than
`HEARTBEAT_TIMEOUT_S` (hung, stopped or unreachable), and a step the coordinator has waited for
longer than its step timeout (`waiting`: the node and since when, set by the coordinator). Each
finding goes to `report(node, reason)`; the coordinator keeps the first and ends the run with it.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

HEARTBEAT_TIMEOUT_S = 1.0
POLL_S = 0.05


class Watchdog:
    def __init__(self, report: Callable[[str, str], None], ended: Callable[[], list[tuple[str, str]]],
                 gone: dict[str, str], beats: dict[str, float], tail: Callable[[str], str], step_timeout_s: float):
        self.report, self.ended, self.gone, self.beats, self.tail = report, ended, gone, beats, tail
        self.step_timeout_s = step_timeout_s
        self.waiting: tuple[str, float] | None = None  # (node, monotonic time) of the reply awaited
        self._watching = False

    def start(self) -> None:
        self._watching = True
        threading.Thread(target=self._watch, daemon=True).start()

    def stop(self) -> None:
        self._watching = False

    def _watch(self) -> None:
        while self._watching:
            self.check(time.monotonic())
            time.sleep(POLL_S)

    def check(self, now: float) -> None:
        for name, how in self.ended():
            self.report(name, how + self.tail(name))
        for name, reason in list(self.gone.items()):
            self.report(name, reason)
        for name, last in list(self.beats.items()):
            if now - last > HEARTBEAT_TIMEOUT_S:
                self.report(name, f"no heartbeat for {now - last:.1f} s (hung, stopped or unreachable)")
        waiting = self.waiting
        if waiting and now - waiting[1] > self.step_timeout_s:
            self.report(waiting[0], f"did not answer within {self.step_timeout_s:g} s")

"""A pool of helper processes, each handed to one caller at a time.

Used by the verification sandbox (`manifests.package_io.sandbox`) and the registry's verifier processes
(`registry_server.verification`). Kept apart from both and free of heavy imports: the registry
imports it on every start, and loading an installed agent must not pull in the sandbox.
"""
from __future__ import annotations

import os
import subprocess
import threading
from typing import Callable, Generic, Protocol, TypeVar


class Helper(Protocol):
    """A helper process a `HelperPool` hands out: its process, and how it ends."""

    proc: subprocess.Popen

    def close(self, kill: bool = False) -> None: ...


H = TypeVar("H", bound=Helper)


class HelperPool(Generic[H]):
    """Idle helper processes, each handed to one caller at a time; `slots` caps how many exist.

    Shared by the sandbox's helpers and the registry's verifier processes
    (`registry_server.verification`): `take` gives an idle one or starts one with `make`,
    `give_back` keeps it for the next caller, `drop` kills it (it died, hung or answered garbage)."""

    def __init__(self, make: Callable[[], H], size: int):
        self._make = make
        self._lock = threading.Lock()
        self._idle: list[H] = []
        self._live: set[H] = set()  # idle and busy: for `pids` and for closing at exit
        self.slots = threading.BoundedSemaphore(size)
        self._pid = os.getpid()

    def take(self) -> H:
        with self._lock:
            if self._pid != os.getpid():  # a forked copy of the caller must not share the parent's pipes
                self._idle, self._live, self._pid = [], set(), os.getpid()
            if self._idle:
                return self._idle.pop()
        helper = self._make()
        with self._lock:
            self._live.add(helper)
        return helper

    def give_back(self, helper: H) -> None:
        with self._lock:
            self._idle.append(helper)

    def drop(self, helper: H) -> None:
        helper.close(kill=True)
        with self._lock:
            self._live.discard(helper)

    def pids(self) -> list[int]:
        with self._lock:
            return [h.proc.pid for h in self._live]

    def close(self) -> None:
        with self._lock:
            idle, self._idle = self._idle, []
            self._live.difference_update(idle)
        for helper in idle:
            helper.close()

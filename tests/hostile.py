"""Shared by the hostile-input tests (`tests/test_hostile_*.py`): prove a refusal is clean.

A hostile case must (1) be refused with one of the project's own errors and a message that says
what was wrong, (2) finish within a bound on time and memory, and (3) change nothing outside its
target. `refused` checks (1) and (2) for one call; `snapshot` / `assert_unchanged` check (3) for
a folder tree (the store, the cache, a registry folder, the test's whole tmp folder).

The time bound is a liveness bound (a hang or a 10^12-iteration loop must not pass), not a
performance threshold, and it counts CPU seconds (this process's threads and the children it
waited for), not the wall clock: a busy machine makes a block take longer, not use more CPU, so it
cannot fail a test that way. A block that hangs without using CPU is pytest's timeout.
Memory is measured with tracemalloc, which sees Python objects and numpy buffers (not native
allocations inside onnxruntime, which the verification sandbox bounds with rlimits instead).
"""
from __future__ import annotations

import hashlib
import os
import re
import resource
import signal
import stat
import subprocess
import time
import tracemalloc
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

from agentpkg.manifests.errors import AgentpkgError

DEFAULT_SECONDS = 60.0
DEFAULT_MEGABYTES = 256.0


HANG_SECONDS = 20.0
CHILD_MEGABYTES = 1536


@contextmanager
def no_hang(seconds: float = HANG_SECONDS) -> Iterator[None]:
    """Fails the test when the block is still running after `seconds`, instead of letting it loop for ever.

    `bounded` measures after the block ends, so a walk that never ends (a cycle followed for ever,
    memory growing without bound) would hang the suite: this interrupts it (SIGPROF, main thread,
    Python code) and fails. Like `bounded`'s, the bound is a liveness bound in CPU seconds of this
    process (ITIMER_PROF), so that a busy machine, which only stretches the wall clock, cannot trip it.
    """
    def _interrupt(_signum, _frame):
        raise AssertionError(f"still running after {seconds:g} s of CPU: a hang (an endless loop?)")

    previous = signal.signal(signal.SIGPROF, _interrupt)
    signal.setitimer(signal.ITIMER_PROF, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0)
        signal.signal(signal.SIGPROF, previous)


def run_capped(command: list[str], *, seconds: float = 120.0, megabytes: int = CHILD_MEGABYTES,
               **kwargs) -> subprocess.CompletedProcess:
    """A command as a subprocess under an address-space cap and a wall-clock bound: a command that
    loops for ever or grows without bound fails the test (a MemoryError or a timeout) instead of
    eating the machine."""
    def _cap():
        limit = megabytes * 2**20
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    try:
        return subprocess.run(command, capture_output=True, text=True, timeout=seconds, preexec_fn=_cap, **kwargs)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{' '.join(command[:6])}... still running after {seconds:g} s: a hang") from None


def _cpu_seconds() -> float:
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


@dataclass
class Usage:
    seconds: float = 0.0
    peak_megabytes: float = 0.0


@contextmanager
def bounded(seconds: float = DEFAULT_SECONDS, megabytes: float = DEFAULT_MEGABYTES) -> Iterator[Usage]:
    """Fails the test when the block uses more than `seconds` of CPU (this process and the children it
    waited for) or allocates over `megabytes` at peak."""
    usage = Usage()
    already = tracemalloc.is_tracing()
    if not already:
        tracemalloc.start()
    tracemalloc.reset_peak()
    base, _ = tracemalloc.get_traced_memory()
    start = _cpu_seconds()
    try:
        yield usage
    finally:
        usage.seconds = _cpu_seconds() - start
        _, peak = tracemalloc.get_traced_memory()
        usage.peak_megabytes = (peak - base) / 2**20
        if not already:
            tracemalloc.stop()
    assert usage.seconds <= seconds, f"used {usage.seconds:.1f} s of CPU, over the bound of {seconds:g} s"
    assert usage.peak_megabytes <= megabytes, \
        f"allocated {usage.peak_megabytes:.0f} MB at peak, over the bound of {megabytes:g} MB"


def refused(call: Callable[[], object], error_type: type[AgentpkgError] = AgentpkgError, match: str | None = None,
            *, seconds: float = DEFAULT_SECONDS, megabytes: float = DEFAULT_MEGABYTES) -> AgentpkgError:
    """Runs `call`, which must raise `error_type` (a project error, never anything else) within the bounds.

    `match` is a regular expression searched in the full message (message, problems and hint).
    Returns the error for further checks.
    """
    with bounded(seconds, megabytes):
        try:
            call()
        except AgentpkgError as error:
            caught = error
        else:
            raise AssertionError("the hostile input was accepted")
    assert isinstance(caught, error_type), f"raised {type(caught).__name__}, expected {error_type.__name__}: {caught}"
    if match is not None:
        assert re.search(match, str(caught)), f"message does not match {match!r}: {caught}"
    return caught


def snapshot(root: str | os.PathLike) -> dict[str, str]:
    """Every entry under `root` (relative path -> kind, mode and content digest); {} if it is absent."""
    root = Path(root)
    found: dict[str, str] = {}
    if not os.path.lexists(root):
        return found
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for name in dirnames + filenames:
            path = Path(dirpath) / name
            info = path.lstat()
            relative = str(path.relative_to(root))
            if stat.S_ISLNK(info.st_mode):
                found[relative] = f"link -> {os.readlink(path)}"
            elif stat.S_ISDIR(info.st_mode):
                found[relative] = f"dir {stat.S_IMODE(info.st_mode):o}"
            else:
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
                found[relative] = f"file {stat.S_IMODE(info.st_mode):o} {digest}"
    return found


def assert_unchanged(before: dict[str, str], root: str | os.PathLike, ignore: Callable[[str], bool] | None = None) -> None:
    """Fails listing every entry under `root` added, removed or changed since `before`."""
    after = snapshot(root)
    keys = set(before) | set(after)
    if ignore is not None:
        keys = {k for k in keys if not ignore(k)}
    changed = sorted(k for k in keys if before.get(k) != after.get(k))
    assert not changed, "changed under " + str(root) + ":\n" + "\n".join(
        f"  {k}: {before.get(k, 'absent')} -> {after.get(k, 'absent')}" for k in changed)

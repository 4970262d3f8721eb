"""Writing a file whole or not at all: a temp file in the same folder, fsync, then `os.replace`."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable


def _umask() -> int:
    """The process umask, read without changing it where the OS allows (os.umask(0) then back is
    a window in which other threads create world-writable files)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    current = os.umask(0o077)  # no /proc: the briefest, most private window
    os.umask(current)
    return current


def new_file_mode() -> int:
    """The mode `open` gives a new file: 0o666 less the process umask (a temp file has 0o600)."""
    return 0o666 & ~_umask()


def write_atomic(path: Path, data: bytes, mode: int | None = None) -> None:
    """Writes `data` to `path` whole or not at all: temp file beside it, fsync, rename.

    `mode` defaults to 0o666 less the umask, as `open` would give; secrets pass 0o600, which the
    temp file has from its creation, so the secret is never readable by others.
    """
    write_atomic_stream(path, lambda handle: handle.write(data), mode)


def write_atomic_stream(path: Path, write: Callable[[BinaryIO], object], mode: int | None = None) -> None:
    """`write_atomic` for content streamed by `write(handle)` (an archive packed member by member)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, mode if mode is not None else new_file_mode())
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise

"""The content-addressed download cache: `settings.cache_dir/<sha256>`.

A download is written to a temp file in the cache folder while it is hashed, checked against the
digest (and size) the registry promised, and only then renamed to its digest. A cached file is
hashed again on every use, so a file changed on disk (or torn by a crash: the cache is not fsynced,
because the digest check already catches that and fsync was a fifth of an install) is dropped,
never installed.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
import time
from pathlib import Path
from typing import BinaryIO, Callable

from manifests.errors import IntegrityError

TMP_PREFIX = ".tmp-"


class _HashingSink:
    def __init__(self, handle: BinaryIO):
        self.handle = handle
        self.digest = hashlib.sha256()
        self.size = 0

    def write(self, data: bytes) -> int:
        self.digest.update(data)
        self.size += len(data)
        return self.handle.write(data)


def cached(cache_dir: Path, sha256: str) -> Path | None:
    """The cached archive for `sha256` when present and intact (a damaged one is removed)."""
    path = Path(cache_dir) / sha256
    if not path.is_file():
        return None
    if hashlib.sha256(path.read_bytes()).hexdigest() != sha256:
        path.unlink(missing_ok=True)
        return None
    return path


def fill(cache_dir: Path, sha256: str, size: int | None, write: Callable[[BinaryIO], object], what: str) -> Path:
    """Runs `write(sink)` into a temp file and keeps it as `<sha256>` only if the digest matches."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=cache_dir, prefix=TMP_PREFIX)
    try:
        with os.fdopen(fd, "wb") as handle:
            sink = _HashingSink(handle)
            write(sink)
        got = sink.digest.hexdigest()
        if size is not None and sink.size != size:
            raise IntegrityError(f"{what}: received {sink.size:,} bytes, the registry promised {size:,}")
        if got != sha256:
            raise IntegrityError(f"{what}: the downloaded archive's sha256 {got[:12]}... does not match the "
                                 f"registry's {sha256[:12]}...: it was changed or damaged on the way",
                                 hint="Nothing was installed. If this persists, the registry's copy is damaged: "
                                      "tell its admin.")
        target = cache_dir / sha256
        os.replace(tmp, target)
        return target
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def clean(cache_dir: Path, grace_s: float = 3600.0) -> list[str]:
    """Removes temp files left by killed downloads."""
    cache_dir = Path(cache_dir)
    if not cache_dir.is_dir():
        return []
    cutoff = time.time() - grace_s
    removed = []
    for path in cache_dir.iterdir():
        if path.name.startswith(TMP_PREFIX) and path.stat().st_mtime <= cutoff:
            path.unlink(missing_ok=True)
            removed.append(path.name)
    return removed

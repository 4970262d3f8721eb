"""The content-addressed download cache: `settings.cache_dir/<sha256>`.

A download is written to a temp file in the cache folder while it is hashed, checked against the
digest (and size) the registry promised, and only then renamed to its digest. A cached file is
hashed again on every use, so a file changed on disk (or torn by a crash: the cache is not fsynced,
because the digest check already catches that and fsync was a fifth of an install) is dropped,
never installed.

Beside each archive, `<sha256>.json` records what it is (name, version, size, yank state when it
was fetched, the signatures served with it: re-verified on every offline install), so an offline
exact pin can find it. A record is validated when read, and only
trusted together with an archive whose bytes hash to the record's digest.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from pathlib import Path
from typing import BinaryIO, Callable

from pydantic import ValidationError

from agentpkg.client.answers import parse_answer
from agentpkg.client.backend import Sink
from agentpkg.manifests.api_schema import SignedVersion
from agentpkg.manifests.errors import AgentpkgError, IntegrityError

TMP_PREFIX = ".tmp-"
RECORD_SUFFIX = ".json"
MAX_RECORD_BYTES = 64 * 1024


class _HashingSink:
    """Hashes what passes; refuses (before writing) anything past the `limit` bytes promised."""

    def __init__(self, handle: BinaryIO, limit: int, what: str):
        self.handle = handle
        self.limit = limit
        self.what = what
        self.digest = hashlib.sha256()
        self.size = 0

    def write(self, data: bytes) -> int:
        if self.size + len(data) > self.limit:
            raise IntegrityError(f"{self.what}: the registry sent more than the {self.limit:,} bytes it promised; "
                                 "stopped")
        self.digest.update(data)
        self.size += len(data)
        return self.handle.write(data)


def cached(cache_dir: Path, sha256: str) -> Path | None:
    """The cached archive for `sha256` when present and intact (a damaged one is removed)."""
    path = Path(cache_dir) / sha256
    if not path.is_file():
        return None
    digest = hashlib.sha256()
    with open(path, "rb") as handle:  # in chunks: an archive may be far larger than the memory it deserves
        while chunk := handle.read(1024 * 1024):
            digest.update(chunk)
    if digest.hexdigest() != sha256:
        path.unlink(missing_ok=True)
        return None
    return path


def fill(cache_dir: Path, sha256: str, size: int, write: Callable[[Sink], object], what: str) -> Path:
    """Runs `write(sink)` into a temp file and keeps it as `<sha256>` only if size and digest match."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=cache_dir, prefix=TMP_PREFIX)
    try:
        with os.fdopen(fd, "wb") as handle:
            sink = _HashingSink(handle, size, what)
            write(sink)
        got = sink.digest.hexdigest()
        if sink.size != size:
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


def record(cache_dir: Path, found: SignedVersion) -> None:
    """Notes what the archive `<found.sha256>` is, for offline installs."""
    data = found.model_dump(include={"name", "version", "sha256", "size", "yanked", "yank_reason", "signatures",
                                     "kind"})  # the kind: an offline install reads the right manifest
    path = Path(cache_dir) / f"{found.sha256}{RECORD_SUFFIX}"
    text = json.dumps(data, indent=2, sort_keys=True).encode()
    try:
        if path.read_bytes() == text:
            return
    except OSError:
        pass
    # temp file and rename, but no fsync (a third of a 1 MB install): a record torn by a crash fails
    # validation when read and is skipped, like the archives this folder does not fsync either
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=TMP_PREFIX)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def forget(cache_dir: Path, sha256: str) -> None:
    """Drops an archive and its record (an archive that turned out unusable)."""
    for path in (Path(cache_dir) / sha256, Path(cache_dir) / f"{sha256}{RECORD_SUFFIX}"):
        path.unlink(missing_ok=True)


def records(cache_dir: Path, name: str) -> list[SignedVersion]:
    """Every valid record of `name` whose archive is present; bad records are skipped, never trusted.

    The archive itself is re-hashed only when it is used (`cached`).
    """
    cache_dir = Path(cache_dir)
    if not cache_dir.is_dir():
        return []
    found = []
    for path in cache_dir.glob(f"*{RECORD_SUFFIX}"):
        entry = _read_record(path)
        if entry is not None and entry.name == name and (cache_dir / entry.sha256).is_file():
            found.append(entry)
    return found


def _read_record(path: Path) -> SignedVersion | None:
    try:
        if path.is_symlink() or path.stat().st_size > MAX_RECORD_BYTES:
            return None
        entry = parse_answer(SignedVersion, json.loads(path.read_text(encoding="utf-8")), "a cache record",
                             str(path))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError, ValidationError, AgentpkgError):
        return None
    # the record must describe the archive it sits beside
    return entry if path.name == f"{entry.sha256}{RECORD_SUFFIX}" else None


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

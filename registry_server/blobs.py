"""The content-addressed archive store: `blobs/<sha256>`, never half-written.

A blob is written to a hidden `.tmp` file in the same folder, fsynced and renamed to its digest, so a reader
sees either nothing or the whole file. Blobs are never modified; a blob with no version row
(a publish killed between the rename and the commit) is an orphan that `collect` removes.

An upload streams into such a temp file (`receive`: an `Incoming`, hashed and counted as each
chunk arrives, refused past the size limit), is verified from it, and is then moved into place
(`adopt`): nothing of it is ever held whole in memory.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

from agentpkg.manifests.errors import AgentpkgError, IntegrityError, NotFound
from agentpkg.manifests.package_io.files import write_atomic

SHA_RE = re.compile(r"^[0-9a-f]{64}$")
TMP_PREFIX = ".tmp-"
CHUNK = 1024 * 1024


class BlobStore:
    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir(mode=0o700, parents=True, exist_ok=True)

    def path(self, sha256: str) -> Path:
        if not SHA_RE.match(sha256):
            raise NotFound(f"'{sha256}' is not a sha256 digest")
        return self.folder / sha256

    def exists(self, sha256: str) -> bool:
        return self.path(sha256).is_file()

    def put(self, data: bytes, sha: str) -> str:
        """Stores `data` under its sha256 `sha`, which the caller has computed (a no-op when present)."""
        target = self.path(sha)
        if target.is_file() and target.stat().st_size == len(data):
            return sha
        write_atomic(target, data, mode=0o600)  # `.<sha>.*.tmp` beside it (0600 from the start), fsync, rename
        return sha

    def receive(self, limit: int, too_large: Callable[[int, int], AgentpkgError]) -> "Incoming":
        """A temp file in the blob folder for an upload of at most `limit` bytes."""
        return Incoming(self.folder, limit, too_large)

    def adopt(self, incoming: "Incoming") -> str:
        """Moves a complete upload into place as `blobs/<its sha256>` (a no-op when present)."""
        incoming.close()
        target = self.path(incoming.sha256)
        if target.is_file() and target.stat().st_size == incoming.size:
            incoming.discard()
            return incoming.sha256
        with open(incoming.path, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(incoming.path, target)
        return incoming.sha256

    def discard(self, sha256: str) -> None:
        self.path(sha256).unlink(missing_ok=True)

    def size(self, sha256: str) -> int:
        path = self.path(sha256)
        if not path.is_file():
            raise NotFound(f"archive {sha256[:12]}... is missing from the blob store",
                           hint="The registry's blob folder lost a file; republish is impossible "
                                "(versions are immutable), restore it from a backup.")
        return path.stat().st_size

    def chunks(self, sha256: str) -> Iterator[bytes]:
        with open(self.path(sha256), "rb") as handle:
            while chunk := handle.read(CHUNK):
                yield chunk

    def read_verified(self, sha256: str) -> bytes:
        data = self.path(sha256).read_bytes()
        if hashlib.sha256(data).hexdigest() != sha256:
            raise IntegrityError(f"blob {sha256[:12]}... on disk does not match its digest: it was changed")
        return data

    def names(self) -> list[str]:
        return [p.name for p in self.folder.iterdir() if SHA_RE.match(p.name)]

    def collect(self, referenced: set[str], grace_s: float) -> list[str]:
        """Removes orphaned blobs and stale temp files older than `grace_s`; returns their names."""
        removed = []
        cutoff = time.time() - grace_s
        for path in self.folder.iterdir():
            orphan = SHA_RE.match(path.name) and path.name not in referenced
            if (orphan or _is_temp(path.name)) and path.stat().st_mtime <= cutoff:
                path.unlink(missing_ok=True)
                removed.append(path.name)
        return sorted(removed)


def _is_temp(name: str) -> bool:
    """Temp files of `write_atomic` (`.<name>.*.tmp`) and of older writers (`.tmp-*`)."""
    return name.startswith(TMP_PREFIX) or (name.startswith(".") and name.endswith(".tmp"))


class Incoming:
    """An upload being written to `.upload-*.tmp` (0600) in the blob folder, hashed and counted as it comes.

    `write` refuses a chunk that would take it past `limit` with `too_large(size, limit)`, before
    writing it. gc collects one left by a killed server like any other stale temp file.
    """

    def __init__(self, folder: Path, limit: int, too_large: Callable[[int, int], AgentpkgError]):
        fd, name = tempfile.mkstemp(dir=folder, prefix=".upload-", suffix=".tmp")
        os.fchmod(fd, 0o600)
        self.path = Path(name)
        self.handle = os.fdopen(fd, "wb")
        self.limit, self.too_large = limit, too_large
        self.digest = hashlib.sha256()
        self.size = 0

    def write(self, chunk: bytes) -> None:
        if self.size + len(chunk) > self.limit:
            raise self.too_large(self.size + len(chunk), self.limit)
        self.digest.update(chunk)
        self.handle.write(chunk)
        self.size += len(chunk)

    @property
    def sha256(self) -> str:
        return self.digest.hexdigest()

    def close(self) -> None:
        self.handle.close()

    def discard(self) -> None:
        """Removes the temp file (after `adopt` there is none)."""
        self.handle.close()
        self.path.unlink(missing_ok=True)

    def __enter__(self) -> "Incoming":
        return self

    def __exit__(self, *_exc) -> None:
        self.discard()

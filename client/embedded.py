"""The embedded registry (the default): `RegistryService` on a local folder, called in-process.

`AGENTPKG_REGISTRY` (or `$AGENTPKG_HOME/registry`) is the folder; it has the same layout that
`agentpkg serve --data` serves. The folder is the local user's own, so calls act with the `LOCAL`
principal and need no token. Its answers are checked like a served registry's (`client.answers`):
the folder may be shared or copied from elsewhere. Method names and return values match `client.remote.RemoteBackend`.
"""
from __future__ import annotations

import sqlite3
from contextlib import contextmanager
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, Iterator

from registry_server.config import RegistryConfig

if TYPE_CHECKING:  # client.remote loads httpx, which an embedded registry never uses
    from client.remote import Progress, Served
    from registry_server.service import RegistryService


class EmbeddedBackend:
    """The service is opened on first use (SQLAlchemy, migrations): `search` on a database at the head
    revision reads it with sqlite3 instead (`registry_server.reading`), so the command starts fast."""

    def __init__(self, folder: str | Path, config: RegistryConfig | None = None):
        self.url = str(folder)
        self.config = config or RegistryConfig.for_folder(folder)
        self._reader = None

    @cached_property
    def service(self) -> RegistryService:
        from registry_server.service import RegistryService  # SQLAlchemy: only where the service is needed

        return RegistryService(self.config)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
        if "service" in self.__dict__:
            self.service.close()

    def health(self) -> dict:
        return self.service.health()

    def limits(self) -> dict:
        return self.service.limits()

    def publish(self, archive: bytes | Path, signature: dict | None = None) -> dict:
        """Archive bytes, or an archive file copied into the registry in chunks (never read whole)."""
        if isinstance(archive, (bytes, bytearray)):
            return self.service.publish(bytes(archive), signature=signature)
        return self.service.publish_file(Path(archive), signature=signature)

    def add_signature(self, name: str, version: str, signature: dict) -> dict:
        return self.service.add_signature(name, version, signature["key_id"], signature["signature"])

    def register_key(self, public_key: str, description: str = "") -> dict:
        return self.service.register_key(public_key, description)

    def list_keys(self) -> list[dict]:
        return self.service.list_keys()

    def revoke_key(self, key_id: str) -> dict:
        return self.service.revoke_key(key_id)

    def resolve(self, requirement: str) -> dict:
        return self.service.resolve(requirement)

    @contextmanager
    def resolve_archive(self, requirement: str) -> Iterator[Served]:
        """Like `RemoteBackend.resolve_archive`: the resolution, this folder's limit, and a copy of its blob."""
        from client.remote import Served  # the answer type both backends give; loads httpx, only to install

        found = self.service.resolve(requirement)

        def copy(sink: BinaryIO, size: int, progress: Progress | None = None) -> int:
            return self._copy(found["sha256"], sink, size, progress)
        yield Served(found, str(self.service.config.max_upload_bytes), copy)

    def agent(self, name: str, newest: int | None = None) -> dict:
        return self.service.agent(name, newest)

    def version(self, name: str, version: str) -> dict:
        return self.service.version(name, version)

    def search(self, **filters) -> list[dict]:
        from registry_server import reading
        from registry_server.search import SearchQuery, search

        if self._reader is None and "service" not in self.__dict__:
            self._reader = reading.open_reader(self.config)
        if self._reader is not None:
            try:
                return search(reading.runner(self._reader), SearchQuery(**filters))
            except sqlite3.DatabaseError:  # a damaged file: the service answers as it always did
                self._reader.close()
                self._reader = None
        # no database yet, or one to migrate (or refuse): the service decides
        return self.service.search(**filters)

    def yank(self, name: str, version: str, reason: str | None, undo: bool = False) -> dict:
        return self.service.yank(name, version, reason, undo=undo)

    def whoami(self) -> dict:
        return {"token_id": None, "scopes": ["admin"]}

    def create_token(self, scopes: list[str], description: str = "") -> dict:
        return self.service.create_token(scopes, description)

    def list_tokens(self) -> list[dict]:
        return self.service.list_tokens()

    def revoke_token(self, token_id: int) -> dict:
        return self.service.revoke_token(token_id)

    def gc(self, grace_s: float | None = None) -> dict:
        return self.service.gc(grace_s=grace_s)

    def registry_key(self) -> dict:
        from registry_server import certify

        return certify.registry_key(self.service).public()

    def certify(self, name: str, version: str) -> dict:
        """Queues a certification and runs it now, in the worker process it always runs in: no server
        runs an embedded registry's queue, so `agentpkg certify` does."""
        from registry_server import certify

        job = certify.request(self.service, name, version)
        return certify.run_job(self.service, job["id"])

    def certificate(self, name: str, version: str) -> dict:
        from registry_server import certify

        return certify.certificate(self.service, name, version)

    def download(self, name: str, version: str, sink: BinaryIO, size: int, progress: Progress | None = None) -> int:
        """Copies the blob into `sink`; the sink (client.cache) stops it past `size` bytes."""
        return self._copy(self.service.archive(name, version)["sha256"], sink, size, progress)

    def _copy(self, sha256: str, sink: BinaryIO, size: int, progress: Progress | None) -> int:
        received = 0
        for chunk in self.service.blobs.chunks(sha256):
            sink.write(chunk)
            received += len(chunk)
            if progress:
                progress(received, size)
        return received

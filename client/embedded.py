"""The embedded registry (the default): `RegistryService` on a local folder, called in-process.

`AGENTPKG_REGISTRY` (or `$AGENTPKG_HOME/registry`) is the folder; it has the same layout that
`agentpkg serve --data` serves. The folder is the local user's own, so calls act with the `LOCAL`
principal and need no token. It is a `client.backend.RegistryBackend`, as
`client.remote.RemoteBackend` is: the service's answers are the wire's models, built with the
wire's validation, and the folder may be shared or copied from elsewhere, so an answer that fails
them is refused as a lying server's would be (`InvalidAnswer`, naming what was asked).
"""
from __future__ import annotations

import sqlite3
from contextlib import contextmanager
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator, TypeVar

from pydantic import ValidationError

from agentpkg.client.answers import refusal
from agentpkg.client.backend import Progress, Served, Sink
from agentpkg.manifests import api_schema as api
from agentpkg.registry_server.config import RegistryConfig

if TYPE_CHECKING:
    from agentpkg.registry_server.service import RegistryService

T = TypeVar("T")


class EmbeddedBackend:
    """The service is opened on first use (SQLAlchemy, migrations): `search` on a database at the head
    revision reads it with sqlite3 instead (`registry_server.reading`), so the command starts fast."""

    def __init__(self, folder: str | Path, config: RegistryConfig | None = None):
        self.url = str(folder)
        self.config = config or RegistryConfig.for_folder(folder)
        self._reader: sqlite3.Connection | None = None

    @cached_property
    def service(self) -> RegistryService:
        from agentpkg.registry_server.service import RegistryService  # SQLAlchemy: only where the service is needed

        return RegistryService(self.config)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
        if "service" in self.__dict__:
            self.service.close()

    def _answer(self, what: str, call: Callable[[], T]) -> T:
        """`call()`'s answer; one that fails the wire's rules (data from a folder from elsewhere) is refused."""
        try:
            return call()
        except ValidationError as error:
            raise refusal(error, what, self.url) from None

    def health(self) -> api.Health:
        return self._answer("/health", lambda: self.service.health())

    def limits(self) -> api.RegistryLimits:
        return self._answer("its package limit", lambda: self.service.limits())

    def publish(self, archive: bytes | Path, signature: dict | None = None) -> api.PublishResult:
        """Archive bytes, or an archive file copied into the registry in chunks (never read whole)."""
        if isinstance(archive, (bytes, bytearray)):
            data = bytes(archive)
            return self._answer("the publish", lambda: self.service.publish(data, signature=signature))
        return self._answer("the publish", lambda: self.service.publish_file(Path(archive), signature=signature))

    def add_signature(self, name: str, version: str, signature: dict) -> api.SignedVersion:
        return self._answer("the signature upload", lambda: self.service.add_signature(
            name, version, signature["key_id"], signature["signature"]))

    def register_key(self, public_key: str, description: str = "") -> api.KeyInfo:
        return self._answer("key register", lambda: self.service.register_key(public_key, description))

    def list_keys(self) -> list[api.KeyInfo]:
        return self._answer("key registered", lambda: self.service.list_keys())

    def revoke_key(self, key_id: str) -> api.KeyInfo:
        return self._answer("key unregister", lambda: self.service.revoke_key(key_id))

    def resolve(self, requirement: str, kind: str | None = None) -> api.SignedVersion:
        return self._answer(f"/resolve {requirement}", lambda: self.service.resolve(requirement, kind))

    @contextmanager
    def resolve_archive(self, requirement: str, kind: str | None = None) -> Iterator[Served]:
        """Like `RemoteBackend.resolve_archive`: the resolution, this folder's limit, and a copy of its blob."""
        found = self.resolve(requirement, kind)

        def copy(sink: Sink, size: int, progress: Progress | None = None) -> int:
            return self._copy(found.sha256, sink, size, progress)
        yield Served(found, self.limits(), copy)

    def agent(self, name: str, newest: int | None = None) -> api.AgentInfo:
        return self._answer(name, lambda: self.service.agent(name, newest))

    def version(self, name: str, version: str) -> api.VersionDetail:
        return self._answer(f"{name} {version}", lambda: self.service.version(name, version))

    def search(self, *, text: str | None = None, level: str | None = None, robot: str | None = None,
               goal: str | None = None, action: str | None = None, observation: str | None = None,
               kind: str | None = None, limit: int = 100) -> list[api.SearchHit]:
        from agentpkg.registry_server import reading
        from agentpkg.registry_server.search import SearchQuery, search

        query = SearchQuery(text=text, level=level, robot=robot, goal=goal, action=action, observation=observation,
                            kind=kind, limit=limit)
        if self._reader is None and "service" not in self.__dict__:
            self._reader = reading.open_reader(self.config)
        if self._reader is not None:
            reader = self._reader
            try:
                return self._answer("the search", lambda: search(reading.runner(reader), query))
            except sqlite3.DatabaseError:  # a damaged file: the service answers as it always did
                reader.close()
                self._reader = None
        # no database yet, or one to migrate (or refuse): the service decides
        return self._answer("the search", lambda: self.service.search(**vars(query)))

    def yank(self, name: str, version: str, reason: str | None, undo: bool = False) -> api.VersionSummary:
        return self._answer("the yank", lambda: self.service.yank(name, version, reason, undo=undo))

    def whoami(self) -> api.WhoAmI:
        return api.WhoAmI(token_id=None, scopes=["admin"])  # the folder's own user

    def create_token(self, scopes: list[str], description: str = "") -> api.NewToken:
        return self._answer("token create", lambda: self.service.create_token(scopes, description))

    def list_tokens(self) -> list[api.TokenInfo]:
        return self._answer("token list", lambda: self.service.list_tokens())

    def revoke_token(self, token_id: int) -> api.TokenInfo:
        return self._answer("token revoke", lambda: self.service.revoke_token(token_id))

    def gc(self, grace_s: float | None = None) -> api.GcResult:
        return self._answer("gc", lambda: self.service.gc(grace_s=grace_s))

    def registry_key(self) -> api.RegistryKeyAnswer:
        from agentpkg.registry_server import certify

        return self._answer("/registry-key", lambda: certify.registry_key(self.service).public())

    def certify(self, name: str, version: str) -> api.CertifyJob:
        """Queues a certification and runs it now, in the worker process it always runs in: no server
        runs an embedded registry's queue, so `agentpkg certify` does."""
        from agentpkg.registry_server import certify

        job = self._answer("the certify request", lambda: certify.request(self.service, name, version))
        return self._answer("the certify request", lambda: certify.run_job(self.service, job.id))

    def certificate(self, name: str, version: str) -> api.Certificate:
        from agentpkg.registry_server import certify

        return self._answer(f"the certificate of {name} {version}", lambda: certify.certificate(self.service, name,
                                                                                               version))

    def download(self, name: str, version: str, sink: Sink, size: int, progress: Progress | None = None) -> int:
        """Copies the blob into `sink`; the sink (client.cache) stops it past `size` bytes."""
        return self._copy(self.service.archive(name, version)["sha256"], sink, size, progress)

    def _copy(self, sha256: str, sink: Sink, size: int, progress: Progress | None) -> int:
        received = 0
        for chunk in self.service.blobs.chunks(sha256):
            sink.write(chunk)
            received += len(chunk)
            if progress:
                progress(received, size)
        return received

"""`RegistryBackend`: the one interface of both ways to a registry, with typed answers.

`client.embedded.EmbeddedBackend` calls `RegistryService` on a local folder in-process;
`client.remote.RemoteBackend` talks to `agentpkg serve` over HTTP. Both give the wire's models
(`manifests.api_schema`), already checked: the remote one parses every JSON answer strictly
(`client.answers.parse_answer`), the embedded one gets them from the service, which builds them
with the same validation (a folder may come from anyone), and turns a failure into the same
`InvalidAnswer`. `client.registry.Registry` sits on top and compares the answers with what was
asked (the agent, the requirement, the size, the signatures); it never needs to know which
backend it has. `tests/test_registry_backends.py` holds both to this protocol and to the same
answers for the same registry.

`resolve(requirement, kind)`: with a kind, the registry finds only a package of that kind; without
one (None), the name whatever its kind, as registries before kinds were asked. `Registry` passes a
kind only for kinds other than agent, so an agent install asks what every registry understands,
and checks the kind of what comes back itself (`client.answers.check_kind`).
"""
from __future__ import annotations

from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol, runtime_checkable

from agentpkg.manifests import api_schema as api

Progress = Callable[[int, int], None]  # (bytes so far, bytes in all)


class Sink(Protocol):
    """Where an archive's body goes: a file, or `client.cache`'s sink that hashes and bounds it."""

    def write(self, data: bytes, /) -> object: ...


Copy = Callable[[Sink, int, "Progress | None"], int]


@dataclass
class Served:
    """One answer to install's request: the resolution (checked), the registry's package limit as
    announced (None: none announced), and `copy(sink, size, progress)` for the archive's body when it
    came in the same answer (None: the caller downloads it)."""

    answer: api.SignedVersion
    limit: api.RegistryLimits | None
    copy: Copy | None = None


@runtime_checkable
class RegistryBackend(Protocol):
    """A registry, embedded or served: every call the client makes, each answer a checked model."""

    url: str  # where it is: a folder or an http(s):// URL, named in messages

    def close(self) -> None: ...

    # the registry itself
    def health(self) -> api.Health: ...

    def limits(self) -> api.RegistryLimits | None:
        """The package limit; None for a registry older than `/limits`, which announces none."""
        ...

    def gc(self, grace_s: float | None = None) -> api.GcResult: ...

    # reading: search, an agent, a version, resolution and archives
    def search(self, *, text: str | None = None, level: str | None = None, robot: str | None = None,
               goal: str | None = None, action: str | None = None, observation: str | None = None,
               kind: str | None = None, limit: int = 100) -> list[api.SearchHit]: ...

    def agent(self, name: str, newest: int | None = None) -> api.AgentInfo: ...

    def version(self, name: str, version: str) -> api.VersionDetail: ...

    def resolve(self, requirement: str, kind: str | None = None) -> api.SignedVersion: ...

    def resolve_archive(self, requirement: str, kind: str | None = None) -> AbstractContextManager[Served]:
        """Install's one round trip: the resolution and, in the same answer, its archive's body."""
        ...

    def download(self, name: str, version: str, sink: Sink, size: int, progress: Progress | None = None) -> int:
        """Streams exactly `size` bytes of the version's archive into `sink` (or raises IntegrityError)."""
        ...

    # writing: versions, yanks, signatures
    def publish(self, archive: bytes | Path, signature: dict | None = None) -> api.PublishResult: ...

    def yank(self, name: str, version: str, reason: str | None, undo: bool = False) -> api.VersionSummary: ...

    def add_signature(self, name: str, version: str, signature: dict) -> api.SignedVersion: ...

    # tokens and publishers' keys
    def whoami(self) -> api.WhoAmI: ...

    def create_token(self, scopes: list[str], description: str = "") -> api.NewToken: ...

    def list_tokens(self) -> list[api.TokenInfo]: ...

    def revoke_token(self, token_id: int) -> api.TokenInfo: ...

    def register_key(self, public_key: str, description: str = "") -> api.KeyInfo: ...

    def list_keys(self) -> list[api.KeyInfo]: ...

    def revoke_key(self, key_id: str) -> api.KeyInfo: ...

    # behaviour certificates
    def registry_key(self) -> api.RegistryKeyAnswer: ...

    def certify(self, name: str, version: str) -> api.CertifyJob: ...

    def certificate(self, name: str, version: str) -> api.Certificate: ...

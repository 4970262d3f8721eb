"""The registry from the client's side: one `Registry` over an embedded folder or an HTTP server.

Library API (the runtime and the CLI call these; nothing else is needed):

    from client.registry import open_registry
    registry = open_registry()                     # from AGENTPKG_REGISTRY / _HOME / _TOKEN
    registry.publish("agents/low_reach_ur5e")      # a folder, an .agent file or archive bytes -> PublishResult
    registry.resolve("low_reach_ur5e@^1.2")        # -> ResolvedVersion(name, version, sha256, yanked, size)
    registry.install("low_reach_ur5e@^1.2")        # -> client.store.InstalledAgent(name, version, sha256, path)
    registry.search(level="low", robot="ur5e", goal="position3d", action="joint_velocities")  # -> [dict]
    registry.info("low_reach_ur5e@1.2.0")          # -> (AgentManifest, sha256, extra dict)
    registry.yank("low_reach_ur5e", "1.2.0", reason="...")  / registry.yank(..., undo=True)

`install` resolves the highest non-yanked match (an exact pin may be yanked), downloads into the
content-addressed cache with the digest checked (a damaged or short download is retried, then
refused), and extracts atomically into the store. A version already installed with the same
digest returns at once; if the registry cannot be reached, the best installed match is used.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from client import cache, store
from client.credentials import token_for
from client.package import load_package
from client.settings import Settings, get_settings
from manifests.archive import pack_files, read_archive
from manifests.errors import IntegrityError, RegistryUnavailable
from manifests.manifest import MANIFEST_FILE, AgentManifest, parse_manifest
from manifests.semver import Requirement
from manifests.verify import verify_files

DOWNLOAD_ATTEMPTS = 3
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class ResolvedVersion:
    name: str
    version: str
    sha256: str
    yanked: bool
    size: int = 0
    yank_reason: str | None = None

    @classmethod
    def from_dict(cls, data: dict) -> "ResolvedVersion":
        return cls(data["name"], data["version"], data["sha256"], data["yanked"], data["size"], data.get("yank_reason"))


@dataclass(frozen=True)
class PublishResult:
    name: str
    version: str
    sha256: str
    size: int
    created: bool  # False: these exact bytes were already published (a no-op)


class Registry:
    def __init__(self, backend, settings: Settings):
        self.backend = backend
        self.settings = settings

    @property
    def location(self) -> str:
        return self.backend.url

    def close(self) -> None:
        self.backend.close()

    def __enter__(self) -> "Registry":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def publish(self, source: str | Path | bytes) -> PublishResult:
        """Verifies locally (the registry verifies again), then uploads the archive."""
        if isinstance(source, (bytes, bytearray)):
            data = bytes(source)
            verify_files(read_archive(data, source="archive").files, "archive")
        else:
            package = load_package(source)
            verify_files(package.files, package.source)
            data = pack_files(package.files)
        found = self.backend.publish(data)
        return PublishResult(found["name"], found["version"], found["sha256"], found["size"], found["created"])

    def resolve(self, requirement: str | Requirement) -> ResolvedVersion:
        return ResolvedVersion.from_dict(self.backend.resolve(str(Requirement.parse(str(requirement)))))

    def install(self, requirement: str | Requirement, progress: Progress | None = None) -> store.InstalledAgent:
        wanted = Requirement.parse(str(requirement))
        try:
            resolved = self.resolve(wanted)
        except RegistryUnavailable:
            offline = store.best_installed(wanted, self.settings)
            if offline is None:
                raise
            return offline
        present = store.installed(resolved.name, resolved.version, self.settings)
        if present is not None and present.sha256 == resolved.sha256:
            return present
        archive = self._fetch(resolved, progress)
        contents = read_archive(archive.read_bytes(), source=f"{resolved.name}-{resolved.version}.agent")
        # the registry validated the manifest at publish; here only its identity must match
        # (plain TOML: the full pydantic validation was a tenth of an install)
        try:
            head = tomllib.loads(contents.files[MANIFEST_FILE].decode())
        except (KeyError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            head = {}
        if (head.get("name"), head.get("version")) != (resolved.name, resolved.version):
            raise IntegrityError(f"the archive for {resolved.name} {resolved.version} holds "
                                 f"{head.get('name')} {head.get('version')}; refused")
        return store.install_files(resolved.name, resolved.version, resolved.sha256, contents.files, self.settings)

    def _fetch(self, resolved: ResolvedVersion, progress: Progress | None) -> Path:
        hit = cache.cached(self.settings.cache_dir, resolved.sha256)
        if hit is not None:
            return hit
        what = f"{resolved.name} {resolved.version}"
        failures = []
        for _ in range(DOWNLOAD_ATTEMPTS):
            try:
                return cache.fill(self.settings.cache_dir, resolved.sha256, resolved.size or None,
                                  lambda sink: self.backend.download(resolved.name, resolved.version, sink, progress),
                                  what)
            except IntegrityError as error:
                failures.append(error.message)
        raise IntegrityError(f"{what}: refused to install after {DOWNLOAD_ATTEMPTS} failed downloads:",
                             problems=failures, hint="Nothing was installed. Try again later, or tell the "
                                                     "registry's admin if the registry's copy is damaged.")

    def search(self, text: str | None = None, *, level: str | None = None, robot: str | None = None,
               goal: str | None = None, action: str | None = None, observation: str | None = None,
               limit: int = 100) -> list[dict]:
        return self.backend.search(text=text, level=level, robot=robot, goal=goal, action=action,
                                   observation=observation, limit=limit)

    def info(self, ref: str) -> tuple[AgentManifest, str, dict]:
        """`NAME[@REQ]` -> (manifest, archive sha256, {yanked, published_at, versions, ...})."""
        resolved = self.resolve(ref)
        found = self.backend.version(resolved.name, resolved.version)
        versions = self.backend.agent(resolved.name)["versions"]
        shown = [v["version"] + (" (yanked)" if v["yanked"] else "") for v in versions]
        extra = {"published_at": found["published_at"], "yanked": found["yanked"], "versions": ", ".join(shown)}
        if found["yanked"]:
            extra["yank_reason"] = found["yank_reason"]
        return parse_manifest(found["manifest"], f"{resolved.name}@{resolved.version}"), found["sha256"], extra

    def yank(self, name: str, version: str, reason: str | None = None, undo: bool = False) -> dict:
        return self.backend.yank(name, version, reason, undo)


def open_registry(settings: Settings | None = None) -> Registry:
    """The registry `AGENTPKG_REGISTRY` names: an `http(s)://` URL, or a folder (embedded)."""
    settings = settings or get_settings()
    if settings.registry_is_remote:
        from client.remote import RemoteBackend

        return Registry(RemoteBackend(settings.registry, token_for(settings)), settings)
    from client.embedded import EmbeddedBackend

    return Registry(EmbeddedBackend(settings.registry), settings)


def info_for(ref: str) -> tuple[AgentManifest, str, dict]:
    """Used by `agentpkg info NAME[@VER]`."""
    with open_registry() as registry:
        return registry.info(ref)

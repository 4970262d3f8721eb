"""The registry from the client's side: one `Registry` over an embedded folder or an HTTP server.

Library API (the runtime and the CLI call these; nothing else is needed):

    from agentpkg.client.registry import open_registry
    registry = open_registry()                     # from AGENTPKG_REGISTRY / _HOME / _TOKEN / login's default
    registry = open_registry(registry="http://registry.lab:8000")   # what `--registry` passes
    registry.publish("agents/low_reach_ur5e")      # a folder, an .agent file or archive bytes -> PublishResult
    registry.publish("agents/low_reach_ur5e", sign=True)   # ... with a signature by the publisher's key
    registry.sign("agents/low_reach_ur5e")         # signs an already published version (same bytes)
    registry.resolve("low_reach_ur5e@^1.2")        # -> ResolvedVersion(name, version, sha256, yanked, size, kind, ...)
    registry.install("low_reach_ur5e@^1.2")        # -> client.store.InstalledAgent(name, version, sha256, path, signer)
    registry.install("low_reach_ur5e@^1.2", require_signed=True)   # refused unless a trusted key signed it
    registry.search(level="low", robot="ur5e", goal="position3d", action="joint_velocities")  # -> [dict]
    registry.info("low_reach_ur5e@1.2.0")          # -> (AgentManifest, sha256, extra dict)
    registry.yank("low_reach_ur5e", "1.2.0", reason="...")  / registry.yank(..., undo=True)

The registry is embedded or served behind one interface (`client.backend.RegistryBackend`), whose
answers are the wire's models (`manifests.api_schema`), already checked strictly. It is never
trusted: each answer is compared here with what was asked (name, version against the requirement,
exact pins, yank state for ranges, the package kind, size against the registry's announced package
limit and the client's ceiling `AGENTPKG_MAX_ARCHIVE_BYTES`).
`install` makes one request (`resolve_archive`: the highest non-yanked match, an exact pin may be
yanked and installs with a warning, and its archive in the same answer), streams the archive into
the content-addressed cache with size and digest checked as it arrives (a damaged or short
download is retried, then refused), and extracts that verified file member by member into the
store, atomically, checking every member against the archive's index and its manifest's name and
version (docs/registry.md, "Install and publish"). `publish` streams from disk as well.

Signatures (docs/signing.md): before anything is downloaded, every signature the registry serves
with the version is verified here, over (name, version, sha256), against the trust file
(`client.trust`); the registry's word that it verified them is never taken. With `require_signed`
(`--require-signed`, `AGENTPKG_REQUIRE_SIGNED=1`) a version no trusted key signed is refused;
without it a signature that does not verify (or a revoked key's) is warned about. The signatures
are kept in the cache record and the store marker, and re-verified on offline installs.

Offline (`--offline`, `AGENTPKG_OFFLINE=1`, or the registry unreachable): install resolves from
the store and the cache only, never picking a version that was yanked when it was fetched for a
range; an exact pin whose verified archive is in the cache installs from it. What happened is said
through `notify` (stderr by default), e.g. "registry unreachable: installed X 1.0.0 from the cache".
"""
from __future__ import annotations

import contextlib
import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import semantic_version

from agentpkg.client import cache, keys, store
from agentpkg.client.answers import InvalidAnswer, check_kind, check_resolved, package_limit
from agentpkg.client.backend import Progress, RegistryBackend
from agentpkg.client.credentials import token_for
from agentpkg.client.package import archive_digest, packed
from agentpkg.client.settings import Settings, get_settings
from agentpkg.client.trust import assess, enforce, load_trust
from agentpkg.manifests import signatures as sig
from agentpkg.manifests.api_schema import SignedVersion
from agentpkg.manifests.composite import CompositeManifest, parse_any_manifest
from agentpkg.manifests.errors import ConfigError, IntegrityError, NotFound, PayloadTooLarge, RegistryUnavailable
from agentpkg.manifests.kinds import DEFAULT_KIND, KINDS
from agentpkg.manifests.manifest import MANIFEST_FILE, AgentManifest
from agentpkg.manifests.package_io.archive import Limits, package_limits
from agentpkg.manifests.semver import Requirement
from agentpkg.manifests.toml_safe import load_toml

DOWNLOAD_ATTEMPTS = 3
INFO_VERSIONS = 20  # `info` lists an agent's newest versions, and how many there are
Notify = Callable[[str], None]
ResolvedVersion = SignedVersion  # what `resolve` returns: validated, compared with the requirement


def _to_stderr(text: str) -> None:
    print(text, file=sys.stderr)


@dataclass(frozen=True)
class PublishResult:
    name: str
    version: str
    sha256: str
    size: int
    created: bool  # False: these exact bytes were already published (a no-op)
    signer: str | None = None  # the key id that signed it (publish --sign)


class Registry:
    def __init__(self, backend: RegistryBackend | None, settings: Settings, notify: Notify | None = None):
        self.backend = backend  # None when offline: only `install` (from the store and cache) works
        self.settings = settings
        self.notify = notify or _to_stderr

    @property
    def location(self) -> str:
        return self.backend.url if self.backend is not None else self.settings.registry

    def close(self) -> None:
        if self.backend is not None:
            self.backend.close()

    def __enter__(self) -> "Registry":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def _online(self, what: str) -> RegistryBackend:
        if self.backend is None:
            raise ConfigError(f"{what} needs the registry, and agentpkg is offline (--offline / AGENTPKG_OFFLINE)",
                              hint="Only `install` works offline, from the store and the cache.")
        return self.backend

    def publish(self, source: str | Path | bytes, sign: bool = False) -> PublishResult:
        """Verifies locally (the registry verifies again), then uploads the archive; with `sign`, with a
        signature by the publisher's key (`client.keys`) that the registry stores in the same transaction.

        Streamed: a folder is packed in chunks into a temp file, an archive file is checked as a
        stream, and either is uploaded from disk; an archive over the registry's package limit is
        refused before anything is sent."""
        key = keys.load(self.settings) if sign else None  # a missing key fails before any work
        backend = self._online("publish")
        announced = backend.limits()
        # a registry older than /limits decides alone (it refuses what it does not take, 413)
        limit = self.settings.max_archive_bytes if announced is None else announced.max_package_bytes
        if not isinstance(source, (bytes, bytearray)) and Path(source).is_file():
            self._check_size(str(source), Path(source).stat().st_size, limit)  # before reading any of it
        with packed(source, package_limits(self.settings.max_archive_bytes)) as archive:
            manifest = archive.manifest
            self._check_size(f"{manifest.name} {manifest.version}", archive.size, limit)
            signature = None if key is None else keys.sign_package(key, manifest.name, manifest.version,
                                                                    archive.sha256)
            found = backend.publish(archive.upload, signature)
        if (found.name, found.version) != (manifest.name, manifest.version):
            raise InvalidAnswer(f"the registry at {self.location} answered the publish of {manifest.name} "
                                f"{manifest.version} with {found.name} {found.version}; it is not behaving as an "
                                "agentpkg registry", hint="Check --registry / AGENTPKG_REGISTRY.")
        if signature is not None:
            self._check_stored(found, signature["key_id"], "the publish")
        return PublishResult(found.name, found.version, found.sha256, found.size, found.created,
                             signature["key_id"] if signature else None)

    def _check_size(self, what: str, size: int, limit: int) -> None:
        if size > limit:
            raise PayloadTooLarge(f"{what}: the archive is {size:,} bytes, over the package limit of {limit:,} bytes "
                                  f"of the registry at {self.location}; nothing was uploaded",
                                  hint="Keep packages small (ONNX policies, a card, curves), or ask the registry "
                                       "admin to raise its limit (max_upload_bytes, `agentpkg serve --max-upload-mb`).")

    def sign(self, source: str | Path | bytes) -> PublishResult:
        """Signs a version already published with these exact bytes (after a key rotation, say): only
        the signature is uploaded; the registry refuses it unless its archive has this sha256."""
        key = keys.load(self.settings)
        manifest, sha256 = archive_digest(source, package_limits(self.settings.max_archive_bytes))
        signature = keys.sign_package(key, manifest.name, manifest.version, sha256)
        found = self._online("sign").add_signature(manifest.name, manifest.version, signature)
        if (found.name, found.version, found.sha256) != (manifest.name, manifest.version, sha256):
            raise InvalidAnswer(f"the registry at {self.location} answered the signature of {manifest.name} "
                                f"{manifest.version} with {found.name} {found.version} ({found.sha256[:12]}...); "
                                "refused")
        self._check_stored(found, signature["key_id"], "the signature upload")
        return PublishResult(found.name, found.version, found.sha256, found.size, False, signature["key_id"])

    def _check_stored(self, found, key_id: str, what: str) -> None:
        if not any(s.key_id == key_id for s in found.signatures):
            raise InvalidAnswer(f"the registry at {self.location} answered {what} of {found.name} {found.version} "
                                f"without the signature by key {key_id}; it did not store it",
                                hint="Check that the registry supports signatures (docs/signing.md).")

    def resolve(self, requirement: str | Requirement, kind: str | tuple[str, ...] = DEFAULT_KIND) -> ResolvedVersion:
        """The version `install` would pick, of the package `kind` (an agent unless told; a tuple: any of them)."""
        wanted = Requirement.parse(str(requirement))
        asked = _asked_kind(kind) if isinstance(kind, str) else None
        found = self._online("resolve").resolve(str(wanted), asked)
        check_resolved(found, wanted, self.settings.max_archive_bytes, self.location)
        return check_kind(found, kind, self.location)

    def install(self, requirement: str | Requirement, progress: Progress | None = None, *,
                require_signed: bool | None = None, kinds: tuple[str, ...] = (DEFAULT_KIND,)) -> store.InstalledAgent:
        """`require_signed`: refuse what no trusted key signed (default: AGENTPKG_REQUIRE_SIGNED).
        `kinds`: what may be installed (an agent; `client.dependencies` also takes composites, whose
        pinned packages it then installs)."""
        wanted = Requirement.parse(str(requirement))
        require = self.settings.require_signed if require_signed is None else require_signed
        if self.backend is None:
            return _of_kinds(self._install_local(wanted, "offline", require=require), kinds, "the store")
        asked = _asked_kind(kinds[0]) if len(kinds) == 1 else None
        with contextlib.ExitStack() as stack:
            try:  # one round trip: the resolution, with the archive's body still unread behind it
                served = stack.enter_context(self.backend.resolve_archive(str(wanted), asked))
            except RegistryUnavailable as error:
                return _of_kinds(self._install_local(wanted, "registry unreachable", error, require=require),
                                 kinds, "the store")
            found, limit = served.answer, package_limit(served.limit)
            check_resolved(found, wanted, self.settings.max_archive_bytes, self.location, limit)
            check_kind(found, kinds, self.location)
            signer = self._signer(found, require)  # before anything is downloaded or installed
            if found.yanked:  # only an exact pin gets here (check_resolved)
                self._warn_yanked(found.name, found.version, found.yank_reason)
            present = store.installed(found.name, found.version, self.settings)
            if present is not None and present.sha256 == found.sha256:  # the unread body is dropped
                if (self.settings.cache_dir / found.sha256).is_file():  # keep the offline record's yank state current
                    cache.record(self.settings.cache_dir, found)
                return dataclasses.replace(store.note_yank_state(present, found), signer=signer)
            path, fresh = self._fetch(found, progress, served.copy)
        limits = package_limits(min(limit, self.settings.max_archive_bytes))
        return dataclasses.replace(self._install_archive(found, path, fresh, limits), signer=signer)

    def _signer(self, found, require: bool) -> str:
        """The trusted key id that signed `found` (or "unsigned"), verified here; refused under `require`."""
        path = self.settings.trusted_keys_file
        verdict = assess(found.name, found.version, found.sha256, found.signatures, load_trust(path), path)
        enforce(verdict, require, self.notify)
        return verdict.signer_text

    def _warn_yanked(self, name: str, version: str, reason: str | None) -> None:
        self.notify(f"warning: {name} {version} is yanked: {reason or 'no reason given'} "
                    "(installed because it is pinned exactly)")

    def _install_archive(self, found: SignedVersion, path: Path, fresh: bool,
                         limits: Limits | None = None) -> store.InstalledAgent:
        """Installs a cached archive whose digest was checked (as it was downloaded, or just now), streaming
        it into the store without hashing it again; `fresh`: it was just downloaded (dropped if unusable)."""
        what = f"{found.name}-{found.version}.agent"
        limits = limits or package_limits(self.settings.max_archive_bytes)

        def check_identity(kept: dict[str, bytes]) -> None:
            # the registry validated the manifest at publish; here only its identity must match
            # (the safe loader without the pydantic model: the full validation was a tenth of an install)
            manifest_file = KINDS[found.kind].manifest_file if found.kind in KINDS else MANIFEST_FILE
            if manifest_file not in kept:
                raise IntegrityError(f"the archive for {found.name} {found.version} holds no {manifest_file}; refused")
            head = load_toml(kept[manifest_file], f"{what}/{manifest_file}", "manifest", IntegrityError)
            if (head.get("name"), head.get("version")) != (found.name, found.version):
                raise IntegrityError(f"the archive for {found.name} {found.version} holds "
                                     f"{head.get('name')} {head.get('version')}; refused")

        try:
            installed = store.install_archive(found, path, limits, check_identity, self.settings, source=what)
        except Exception:
            if fresh:  # an unusable download is not kept; an archive that was already there stays
                cache.forget(self.settings.cache_dir, found.sha256)
            raise
        cache.record(self.settings.cache_dir, found)  # only now: the archive is what the record says
        return installed

    def _install_local(self, wanted: Requirement, why: str, error: RegistryUnavailable | None = None, *,
                       require: bool = False) -> store.InstalledAgent:
        """Offline: the best match in the store or the cache (a range never takes a yanked version)."""
        installed = store.best_installed(wanted, self.settings)
        cached = {r.version: r for r in cache.records(self.settings.cache_dir, wanted.name)
                  if wanted.matches(r.version) and (wanted.exact is not None or not r.yanked)}
        best_cached = wanted.best(list(cached))
        take_cache = best_cached is not None and (
            installed is None or semantic_version.Version(best_cached) > semantic_version.Version(installed.version))
        if installed is not None and not take_cache:
            signer = self._signer(installed, require)  # the signatures recorded at install, verified again
            if installed.yanked:
                self._warn_yanked(installed.name, installed.version, installed.yank_reason)
            self.notify(f"{why}: using the installed {installed.name} {installed.version}")
            return dataclasses.replace(installed, signer=signer)
        if take_cache and best_cached is not None:  # take_cache implies the second: spelled out for mypy
            record = cached[best_cached]
            path = cache.cached(self.settings.cache_dir, record.sha256)
            if path is not None:
                signer = self._signer(record, require)  # the signatures the cache recorded, verified again
                if record.yanked:
                    self._warn_yanked(record.name, record.version, record.yank_reason)
                agent = self._install_archive(record, path, fresh=False)
                self.notify(f"{why}: installed {agent.name} {agent.version} from the cache")
                return dataclasses.replace(agent, signer=signer)
        if error is not None:
            raise RegistryUnavailable(error.message, hint=f"No installed or cached version of {wanted.name} matches "
                                                          f"'{wanted.spec_text}' to use instead. {error.hint or ''}")
        raise NotFound(f"offline: no installed or cached version of {wanted.name} matches '{wanted.spec_text}'"
                       + ("; ranges never pick yanked versions" if wanted.exact is None else ""),
                       hint="Install it once while the registry is reachable, or drop --offline / AGENTPKG_OFFLINE.")

    def _fetch(self, found: SignedVersion, progress: Progress | None, first=None) -> tuple[Path, bool]:
        """The archive in the cache, and whether it was downloaded now: streamed to a temp file while
        hashed, size-limited as it arrives. `first(sink, size, progress)` copies the body of install's
        one answer; the retries (and registries that sent no body) download the archive by version."""
        cache_dir = self.settings.cache_dir
        hit = cache.cached(cache_dir, found.sha256)
        if hit is not None:
            return hit, False
        what = f"{found.name} {found.version}"
        backend = self._online("install")
        failures = []
        for attempt in range(DOWNLOAD_ATTEMPTS):
            copy = first if attempt == 0 and first is not None else \
                lambda sink, size, shown: backend.download(found.name, found.version, sink, size, shown)
            try:
                path = cache.fill(cache_dir, found.sha256, found.size, lambda sink: copy(sink, found.size, progress),
                                  what)
                return path, True
            except IntegrityError as error:
                failures.append(error.message)
        raise IntegrityError(f"{what}: refused to install after {DOWNLOAD_ATTEMPTS} failed downloads:",
                             problems=failures, hint="Nothing was installed. Try again later, or tell the "
                                                     "registry's admin if the registry's copy is damaged.")

    def search(self, text: str | None = None, *, level: str | None = None, robot: str | None = None,
               goal: str | None = None, action: str | None = None, observation: str | None = None,
               kind: str | None = None, limit: int = 100) -> list[dict]:
        hits = self._online("search").search(text=text, level=level, robot=robot, goal=goal, action=action,
                                             observation=observation, kind=kind, limit=limit)
        return [hit.model_dump() for hit in hits]

    def info(self, ref: str) -> tuple[AgentManifest | CompositeManifest, str, dict]:
        """`NAME[@REQ]` -> (manifest, archive sha256, {yanked, published_at, versions, ...}), of any kind."""
        resolved = self.resolve(ref, tuple(KINDS))
        backend = self._online("info")
        found = backend.version(resolved.name, resolved.version)
        # the newest few only: an agent's versions list grows without bound, `info` should not
        agent = backend.agent(resolved.name, newest=INFO_VERSIONS)
        if (found.name, found.version, found.sha256) != (resolved.name, resolved.version, resolved.sha256) \
                or agent.name != resolved.name:
            raise InvalidAnswer(f"the registry at {self.location} describes {resolved.name} {resolved.version} "
                                "differently in two answers; refused")
        # oldest to newest, as before (a registry that ignores `newest` answers every version)
        listed = sorted(agent.versions, key=lambda v: semantic_version.Version(v.version))[-INFO_VERSIONS:]
        shown = [v.version + (" (yanked)" if v.yanked else "") for v in listed]
        more = (agent.count or 0) - len(shown)
        extra = {"registry": self.location, "published_at": found.published_at, "yanked": found.yanked,
                 "versions": ", ".join(shown) + (f" (the newest {len(shown)} of {agent.count:,})" if more > 0 else "")}
        path = self.settings.trusted_keys_file
        verdict = assess(found.name, found.version, found.sha256, found.signatures, load_trust(path), path)
        extra["signed_by"] = verdict.signer or "; ".join(verdict.findings)  # verified here, not by the registry
        if found.yanked:
            extra["yank_reason"] = found.yank_reason
        return parse_any_manifest(found.manifest, f"{resolved.name}@{resolved.version}"), found.sha256, extra

    def yank(self, name: str, version: str, reason: str | None = None, undo: bool = False) -> dict:
        found = self._online("yank").yank(name, version, reason, undo)
        if (found.name, found.version) != (name, version):
            raise InvalidAnswer(f"the registry at {self.location} answered the yank of {name} {version} with "
                                f"{found.name} {found.version}; refused")
        return found.model_dump()

    # admin: tokens and gc ------------------------------------------------------------------------
    def whoami(self) -> dict:
        return self._online("whoami").whoami().model_dump()

    def create_token(self, scopes: list[str], description: str = "") -> dict:
        return self._online("token create").create_token(scopes, description).model_dump()

    def list_tokens(self) -> list[dict]:
        return [t.model_dump(exclude_none=True) for t in self._online("token list").list_tokens()]

    def revoke_token(self, token_id: int) -> dict:
        return self._online("token revoke").revoke_token(token_id).model_dump()

    def gc(self, grace_s: float | None = None) -> dict:
        return self._online("gc").gc(grace_s).model_dump()

    # publishers' signing keys on the registry (docs/signing.md) ----------------------------------
    def register_key(self, public_key: str, description: str = "") -> dict:
        found = self._online("key register").register_key(public_key, description)
        if found.public_key != public_key or found.key_id != sig.key_id(public_key):
            raise InvalidAnswer(f"the registry at {self.location} answered the registration of key "
                                f"{sig.key_id(public_key)} with key {found.key_id}; refused")
        return found.model_dump()

    def list_keys(self) -> list[dict]:
        return [k.model_dump() for k in self._online("key registered").list_keys()]

    def revoke_key(self, key_id: str) -> dict:
        try:
            sig.check_key_id(key_id)
        except ValueError as error:
            raise ConfigError(str(error), hint="`agentpkg key registered` lists your keys' ids.") from None
        found = self._online("key unregister").revoke_key(key_id)
        if found.key_id != key_id:
            raise InvalidAnswer(f"the registry at {self.location} answered the revocation of key {key_id} "
                                f"with key {found.key_id}; refused")
        return found.model_dump()


def _of_kinds(installed: store.InstalledAgent, kinds: tuple[str, ...], where: str) -> store.InstalledAgent:
    check_kind(installed, kinds, where)
    return installed


def _asked_kind(kind: str) -> str | None:
    """The kind a resolution sends: none for an agent, as asked of every registry before kinds (which
    hold only agents), so an agent's install asks what it always asked; the answer's kind is checked."""
    return None if kind == DEFAULT_KIND else kind


def open_registry(settings: Settings | None = None, *, registry: str | None = None, offline: bool | None = None,
                  notify: Notify | None = None) -> Registry:
    """The registry to use: `registry` (`--registry`), else AGENTPKG_REGISTRY, else login's default,
    else `$AGENTPKG_HOME/registry`; an `http(s)://` URL or a folder (embedded). Offline (`offline`
    or AGENTPKG_OFFLINE): no registry is opened, `install` uses the store and the cache."""
    settings = settings or get_settings(registry)
    if offline is None:
        offline = settings.offline
    if offline:
        return Registry(None, settings, notify)
    if settings.registry_is_remote:
        from agentpkg.client.remote import RemoteBackend

        backend = RemoteBackend(settings.registry, token_for(settings), settings.read_timeout_s,
                                settings.download_deadline_s, settings.retry, notify or _to_stderr)
        return Registry(backend, settings, notify)
    from agentpkg.client.embedded import EmbeddedBackend

    return Registry(EmbeddedBackend(settings.registry), settings, notify)


def info_for(ref: str, registry: str | None = None) -> tuple[AgentManifest | CompositeManifest, str, dict]:
    """Used by `agentpkg info NAME[@VER]`."""
    with open_registry(registry=registry) as opened:
        return opened.info(ref)

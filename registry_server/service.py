"""`RegistryService`: every rule the registry keeps, in one layer that both ways in call.

The embedded client calls it in-process; the FastAPI app calls it per request. Methods return the
wire's own models (`manifests.api_schema`), which the routes send as they are, so the two ways in
give identical answers by construction, and an answer that breaks the wire's rules (a row of a
database from elsewhere) fails where it is built.

Rules kept here: uploads are size-limited and re-verified from scratch (`verification.check_upload`,
in a verifier process when served); published versions are immutable (identical bytes: no-op,
other bytes: `Conflict`); interfaces follow semver (`manifests.compat.breaking_changes` against
the neighbours on the same compatibility line);
yanked versions resolve only when pinned exactly; a name keeps its package kind, and resolution
asked for a kind finds only that kind; writes need a scope; the blob is durable before
its row is committed, and the `(name, version)` unique constraint settles concurrent publishes.
A signature comes with its version in the publish's one transaction, or later by its own call;
only one by the caller's registered, unrevoked key that verifies is stored (`registry_server.signing`).
"""
from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path

import semantic_version
from sqlalchemy import exc as sa_exc
from sqlalchemy import func, select

from agentpkg.manifests import api_schema as api
from agentpkg.manifests.compat import breaking_changes, compatibility_line
from agentpkg.manifests.composite import CompositeManifest, parse_any_manifest
from agentpkg.manifests.errors import (
    AgentpkgError,
    BreakingChange,
    Conflict,
    NotFound,
    PayloadTooLarge,
    Unauthorized,
    did_you_mean,
)
from agentpkg.manifests.manifest import AgentManifest
from agentpkg.manifests.package_io.archive_stream import CHUNK
from agentpkg.manifests.semver import Requirement, check_name, parse_version
from agentpkg.registry_server import certify, signing
from agentpkg.registry_server import versions as ordered
from agentpkg.registry_server.auth import LOCAL, TOKEN_MAX_LENGTH, Principal, check_scope, hash_token, new_token
from agentpkg.registry_server.blobs import BlobStore, Incoming
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.db import PortRow, TokenRow, VersionRow, open_database
from agentpkg.registry_server.search import SearchQuery, search, session_runner
from agentpkg.registry_server.verification import check_upload, manifest_of


def summary_fields(row: VersionRow) -> dict:
    """A version row's summary (`api.VersionSummary`'s fields), for the answers built around it."""
    return {
        "name": row.name, "version": row.version, "sha256": row.sha256, "size": row.size,
        "level": row.level, "robot": row.robot, "description": row.description,
        "published_at": _iso(row.published_at), "yanked": row.yanked, "yank_reason": row.yank_reason,
        "kind": row.kind,
    }


def summary(row: VersionRow) -> api.VersionSummary:
    return api.VersionSummary(**summary_fields(row))


def _iso(moment: datetime) -> str:
    if moment.tzinfo is None:  # SQLite drops the zone; we only ever store UTC
        moment = moment.replace(tzinfo=timezone.utc)
    return moment.isoformat(timespec="seconds")


class RegistryService:
    def __init__(self, config: RegistryConfig):
        self.config = config
        # private from the start: the database holds token hashes and who published what
        config.data_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        self.engine, self.sessions = open_database(config.url)
        self.blobs = BlobStore(config.blobs)

    def close(self) -> None:
        self.engine.dispose()

    # Reading -----------------------------------------------------------------------------------
    def health(self) -> api.Health:
        with self.sessions() as session:
            count = session.scalar(select(func.count(VersionRow.id)))
        return api.Health(status="ok", versions=count)

    def limits(self) -> api.RegistryLimits:
        """What this registry accepts: one package-size limit, which clients use for installs too."""
        return api.RegistryLimits(max_package_bytes=self.config.max_upload_bytes)

    def search(self, **filters) -> list[api.SearchHit]:
        with self.sessions() as session:
            return search(session_runner(session), SearchQuery(**filters))

    def agent(self, name: str, newest: int | None = None) -> api.AgentInfo:
        """`name`'s versions (summary columns, no manifests) in publish order, its latest release and
        `count`; with `newest`, only the newest that many, newest first (`info` at any depth)."""
        with self.sessions() as session:
            if newest is None:
                rows = self._summaries(session, name)
                latest, count = ordered.latest_release(rows), len(rows)  # from the version columns: nothing parsed
            else:
                rows, latest, count = ordered.newest(session, name, newest) or ([], None, 0)
                if not rows:
                    self._rows(session, name)  # raises NotFound with its did-you-mean
        return api.AgentInfo(name=name, latest=latest.version if latest else None, count=count,
                             versions=[summary(r) for r in rows])

    def version(self, name: str, version: str) -> api.VersionDetail:
        with self.sessions() as session:
            row = self._row(session, name, version)
            return api.VersionDetail(**summary_fields(row), manifest=row.manifest_toml,
                                     signatures=signing.signatures_of(session, row.id))

    def resolve(self, requirement: str, kind: str | None = None) -> api.SignedVersion:
        """The highest non-yanked version matching `requirement`; an exact pin may be yanked. With
        `kind`, a name of another kind is not found (saying what it is)."""
        wanted = Requirement.parse(requirement)
        with self.sessions() as session:
            if kind is not None:
                self._check_kind_of(session, wanted.name, kind)
            # in SQL, over the summary columns: the exact pin, else the newest match (registry_server.versions)
            exact = wanted.exact
            found = None if exact is None else session.execute(select(*ordered.SUMMARY_COLUMNS).where(
                VersionRow.name == wanted.name, VersionRow.version == exact)).first()
            found = found or ordered.best(session, wanted)
            if found is not None:
                return api.SignedVersion(**summary_fields(found), signatures=signing.signatures_of(session, found.id))
            rows = {r.version: r for r in self._summaries(session, wanted.name)}  # the error's facts
        yanked = sorted((v for v, r in rows.items() if r.yanked and wanted.matches(v)), key=semantic_version.Version)
        note = f"; matching but yanked: {', '.join(yanked)} (pin one exactly to use it)" if yanked else ""
        raise NotFound(f"no version of {wanted.name} matches '{wanted.spec_text}' "
                       f"(published: {', '.join(self._sorted(rows))}){note}")

    def archive(self, name: str, version: str) -> dict:
        """Where a version's archive lies: `{sha256, size, path}` (the path is for local reads)."""
        return self.blob(self.version(name, version).sha256)

    def blob(self, sha256: str) -> dict:
        """`{sha256, size, path}` of a stored archive (NotFound when the blob folder lost it)."""
        return {"sha256": sha256, "size": self.blobs.size(sha256), "path": str(self.blobs.path(sha256))}

    # Publishing --------------------------------------------------------------------------------
    def publish(self, data: bytes, principal: Principal = LOCAL, signature: dict | None = None) -> api.PublishResult:
        """Publishes archive bytes (see `publish_upload`, which this writes them into)."""
        limit = self.config.max_upload_bytes
        if len(data) > limit:
            raise too_large(len(data), limit)
        with self.blobs.receive(limit, too_large) as incoming:
            incoming.write(data)
            return self.publish_upload(incoming, principal, signature)

    def publish_file(self, path: Path, principal: Principal = LOCAL,
                     signature: dict | None = None) -> api.PublishResult:
        """Publishes the archive file at `path`, copied in chunks (never read whole)."""
        with self.blobs.receive(self.config.max_upload_bytes, too_large) as incoming, open(path, "rb") as handle:
            while chunk := handle.read(CHUNK):
                incoming.write(chunk)
            return self.publish_upload(incoming, principal, signature)

    def publish_upload(self, incoming: Incoming, principal: Principal = LOCAL,
                       signature: dict | None = None) -> api.PublishResult:
        """Verifies an upload from its temp file, here, and publishes it (`publish_checked`)."""
        self._check_size(incoming)
        incoming.close()
        text = check_upload(incoming.path, self.config.max_upload_bytes, principal)
        return self.publish_checked(incoming, text, principal, signature)

    def publish_checked(self, incoming: Incoming, manifest_text: str, principal: Principal = LOCAL,
                        signature: dict | None = None) -> api.PublishResult:
        """Publishes an upload that `verification.check_upload` passed (here or in a verifier process),
        given the manifest text it returned; if the version is new, the upload moves into the blob store.

        `signature` (`{key_id, signature}`): stored with the version in one transaction, and verified
        first, so a publish with a signature that does not verify publishes nothing. The upload's
        sha256 was taken as it arrived.
        """
        self._check_size(incoming)
        manifest = manifest_of(manifest_text)
        sha256 = incoming.sha256
        with self.sessions() as session:
            signed = None if signature is None else signing.new_signature(
                session, principal, manifest.name, manifest.version, sha256, **signature)
            existing = self._find(session, manifest.name, manifest.version)
            if existing is not None:
                return self._published_already(session, existing, sha256, signed)
            self._check_kind_kept(session, manifest)
            self._check_semver(session, manifest)
            if isinstance(manifest, CompositeManifest):
                self._check_dependencies(session, manifest)
        # the blob is durable before the row exists: a crash in between leaves an orphan for gc,
        # never a version without its archive
        self.blobs.adopt(incoming)
        row = self._new_row(manifest, sha256, incoming.size, principal)
        with self.sessions() as session:
            try:
                session.add(row)
                job = certify.publish_job(manifest, sha256)  # queued with the version: one transaction
                if job is not None:
                    session.add(job)
                if signed is not None:
                    session.flush()  # the row's id, for its signature, in the same transaction
                    signing.attach(session, row.id, signed)
                session.commit()
            except sa_exc.IntegrityError:  # a concurrent publish of the same version won
                session.rollback()
                winner = self._find(session, manifest.name, manifest.version)
                if winner is not None and winner.sha256 != sha256:
                    # these bytes name this version, which is now taken: no row can ever point at
                    # the blob just written, so it goes now rather than waiting for gc
                    self.blobs.discard(sha256)
                return self._published_already(session, winner, sha256, signed)
            return api.PublishResult(**summary_fields(row), created=True,
                                     signatures=signing.signatures_of(session, row.id))

    def _check_size(self, incoming: Incoming) -> None:
        if incoming.size > self.config.max_upload_bytes:
            raise too_large(incoming.size, self.config.max_upload_bytes)

    def _published_already(self, session, existing: VersionRow, sha256: str, signed) -> api.PublishResult:
        """The answer for a version that exists: a no-op for the same bytes (a signature that came
        with them is added), `Conflict` for others."""
        self._same_or_conflict(existing, sha256)
        if signed is not None:
            signing.attach(session, existing.id, signed)
            session.commit()
        return api.PublishResult(**summary_fields(existing), created=False,
                                 signatures=signing.signatures_of(session, existing.id))

    def _new_row(self, manifest: AgentManifest | CompositeManifest, sha256: str, size: int, principal: Principal) -> VersionRow:
        return VersionRow(
            name=manifest.name, version=manifest.version, kind=manifest.kind, sha256=sha256, size=size,
            level=manifest.level, robot=_robot_of(manifest), description=manifest.description,
            manifest_toml=manifest.to_toml(), published_by=principal.label,
            ports=[PortRow(name=p.name, role=p.role, type=p.type) for p in manifest.ports],
        )

    def _same_or_conflict(self, existing: VersionRow, sha256: str) -> None:
        if existing.sha256 == sha256:
            return
        raise Conflict(f"{existing.name} {existing.version} is already published with other content "
                       f"(sha256 {existing.sha256[:12]}..., this upload {sha256[:12]}...); published versions "
                       "are immutable",
                       hint=f"Bump the version in agent.toml (e.g. to {_next_patch(existing.version)}) and publish again.")

    def _check_kind_kept(self, session, manifest: AgentManifest | CompositeManifest) -> None:
        """A name is one kind of package for all its versions: resolution by name and kind relies on it."""
        kind = session.scalar(select(VersionRow.kind).where(VersionRow.name == manifest.name).limit(1))
        if kind is not None and kind != manifest.kind:
            raise Conflict(f"{manifest.name} is published as a package of kind '{kind}'; version {manifest.version} "
                           f"says kind '{manifest.kind}', and a name keeps its kind for all its versions",
                           hint=f"Publish the {manifest.kind} under a name of its own.")

    def _check_dependencies(self, session, manifest: CompositeManifest) -> None:
        """A composite is published only over what this registry holds: every pinned package, with the
        pinned bytes and kind, not yanked (its installs would otherwise fail, or warn, for everyone)."""
        problems = []
        for dependency in manifest.dependencies:
            what = f"nodes.{dependency.node}: {dependency.name} {dependency.version}"
            row = self._find(session, dependency.name, dependency.version)
            if row is None:
                problems.append(f"{what} is not published on this registry")
            elif row.sha256 != dependency.sha256:
                problems.append(f"{what} is published here with sha256 {row.sha256[:12]}..., the lock pins "
                                f"{dependency.sha256[:12]}...")
            elif row.kind != dependency.kind:
                problems.append(f"{what} is a package of kind '{row.kind}', the lock says '{dependency.kind}'")
            elif row.yanked:
                problems.append(f"{what} is yanked ({row.yank_reason or 'no reason given'})")
        if problems:
            raise NotFound(f"{manifest.name} {manifest.version} pins packages this registry cannot serve as pinned:",
                           problems=problems, hint="Publish the agents first (or lock the stack against this "
                                                   "registry: `runtime lock STACK.toml`), then publish the stack.")

    def _check_kind_of(self, session, name: str, kind: str) -> None:
        """NotFound when `name` is published as another kind than `kind` (resolution asked for one)."""
        found = session.scalar(select(VersionRow.kind).where(VersionRow.name == name).limit(1))
        if found is not None and found != kind:
            raise NotFound(f"{name} is a package of kind '{found}', not '{kind}'",
                           hint=f"`agentpkg search --kind {kind}` lists the packages of kind '{kind}'.")

    def _check_semver(self, session, manifest: AgentManifest | CompositeManifest) -> None:
        new = parse_version(manifest.version)
        line = compatibility_line(manifest.version)
        same_line = sorted((semantic_version.Version(r.version), r) for r in self._rows(session, manifest.name, missing_ok=True)
                           if not r.yanked and compatibility_line(r.version) == line)
        before = [r for v, r in same_line if v < new]
        after = [r for v, r in same_line if v > new]
        pairs = ([(parse_any_manifest(before[-1].manifest_toml, "stored manifest"), manifest)] if before else []) + \
                ([(manifest, parse_any_manifest(after[0].manifest_toml, "stored manifest"))] if after else [])
        for old, newer in pairs:
            changes = breaking_changes(old, newer)
            if changes:
                bump = f"{new.major + 1}.0.0" if new.major else f"0.{new.minor + 1}.0"
                raise BreakingChange(
                    f"{manifest.name} {newer.version} changes the interface of {old.version} incompatibly, "
                    "without a major-version bump:", problems=changes,
                    hint=f"Publish it as {bump} (a new major version), or keep the interfaces of {old.version}.")

    # Signing keys and signatures (registry_server.signing) -------------------------------------
    def add_signature(self, name: str, version: str, key_id: str, signature: str,
                      principal: Principal = LOCAL) -> api.SignedVersion:
        """Signs a published version (a second signer, or a new key after a rotation)."""
        principal.require("publish", name)
        with self.sessions() as session:
            row = self._row(session, name, version)
            signed = signing.new_signature(session, principal, name, version, row.sha256, key_id, signature)
            signing.attach(session, row.id, signed)
            try:
                session.commit()
            except sa_exc.IntegrityError:  # the same key signed it concurrently: that one stands
                session.rollback()
            return api.SignedVersion(**summary_fields(row), signatures=signing.signatures_of(session, row.id))

    def register_key(self, public_key: str, description: str = "", principal: Principal = LOCAL) -> api.KeyInfo:
        with self.sessions() as session:
            try:
                return signing.register_key(session, public_key, description, principal)
            except sa_exc.IntegrityError:  # registered concurrently: answer as a second registration
                session.rollback()
                return signing.register_key(session, public_key, description, principal)

    def list_keys(self, principal: Principal = LOCAL) -> list[api.KeyInfo]:
        with self.sessions() as session:
            return signing.list_keys(session, principal)

    def revoke_key(self, key_id: str, principal: Principal = LOCAL) -> api.KeyInfo:
        with self.sessions() as session:
            return signing.revoke_key(session, key_id, principal)

    # Yanking -----------------------------------------------------------------------------------
    def yank(self, name: str, version: str, reason: str | None, principal: Principal = LOCAL,
             undo: bool = False) -> api.VersionSummary:
        principal.require("yank", name)
        if not undo and not (reason or "").strip():
            raise AgentpkgError(f"yank {name} {version}: give a reason (--reason) so users know why")
        with self.sessions() as session:
            row = self._row(session, name, version)
            row.yanked, row.yank_reason = (False, None) if undo else (True, reason.strip())
            session.commit()
            return summary(row)

    # Tokens ------------------------------------------------------------------------------------
    def authenticate(self, token: str | None) -> Principal | None:
        if not token:
            return None
        row = None
        if len(token) <= TOKEN_MAX_LENGTH:
            with self.sessions() as session:
                row = session.scalar(select(TokenRow).where(TokenRow.hash == hash_token(token)))
        if row is None or row.revoked_at is not None:
            # nothing of the presented token is echoed: error messages end up in logs and CI output
            raise Unauthorized(f"the token is {'revoked' if row else 'not known to this registry'}",
                               hint="Ask a registry admin for a new token and run `agentpkg login URL` again.")
        return Principal(token_id=row.id, scopes=tuple(row.scopes.split()))

    def create_token(self, scopes: list[str], description: str = "", principal: Principal = LOCAL) -> api.NewToken:
        principal.require_admin("create tokens")
        if not scopes:
            raise AgentpkgError("a token needs at least one scope", hint="e.g. --scope publish:low_reach_*")
        token = new_token()
        row = TokenRow(hash=hash_token(token), scopes=" ".join(check_scope(s) for s in scopes), description=description)
        with self.sessions() as session:
            session.add(row)
            session.commit()
            return api.NewToken(**_token_fields(row), token=token)

    def list_tokens(self, principal: Principal = LOCAL) -> list[api.TokenInfo]:
        principal.require_admin("list tokens")
        with self.sessions() as session:
            return [api.TokenInfo(**_token_fields(r)) for r in session.scalars(select(TokenRow).order_by(TokenRow.id))]

    def revoke_token(self, token_id: int, principal: Principal = LOCAL) -> api.TokenInfo:
        principal.require_admin("revoke tokens")
        with self.sessions() as session:
            # ids are 32-bit integers in PostgreSQL (64 in SQLite): one beyond that names no token
            row = session.get(TokenRow, token_id) if 0 < token_id < 2**31 else None
            if row is None:
                raise NotFound(f"no token with id {token_id}", hint="`agentpkg token list` shows them.")
            row.revoked_at = row.revoked_at or datetime.now(timezone.utc)
            session.commit()
            return api.TokenInfo(**_token_fields(row))

    def bootstrap_admin(self) -> Path | None:
        """On a registry with no tokens: creates an admin token, writes it 0600, returns the file."""
        with self.sessions() as session:
            if session.scalar(select(func.count(TokenRow.id))):
                return None
        created = self.create_token(["admin"], "first admin token (agentpkg serve)")
        path = self.config.admin_token_file
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as handle:
            handle.write(created.token + "\n")
        return path

    # Maintenance -------------------------------------------------------------------------------
    def gc(self, principal: Principal = LOCAL, grace_s: float | None = None) -> api.GcResult:
        """Removes orphaned blobs (no version row) and stale temp files."""
        principal.require_admin("collect garbage")
        with self.sessions() as session:
            referenced = set(session.scalars(select(VersionRow.sha256)))
        grace = self.config.gc_grace_s if grace_s is None else grace_s
        return api.GcResult(removed=self.blobs.collect(referenced, grace))

    # Lookups -----------------------------------------------------------------------------------
    def _rows(self, session, name: str, missing_ok: bool = False) -> list[VersionRow]:
        check_name(name, "agent name")
        rows = list(session.scalars(select(VersionRow).where(VersionRow.name == name)))
        if not rows and not missing_ok:
            names = session.scalars(select(VersionRow.name).distinct())
            raise NotFound(f"no agent named '{name}' in the registry{did_you_mean(name, names)}",
                           hint="`agentpkg search` lists the agents there are.")
        return rows

    def _summaries(self, session, name: str) -> list:
        """`name`'s versions as rows of the summary and order columns, in publish order; NotFound if none."""
        check_name(name, "agent name")
        rows = session.execute(select(*ordered.SUMMARY_COLUMNS).where(VersionRow.name == name)
                               .order_by(VersionRow.id)).all()
        return rows or self._rows(session, name)  # none: `_rows` raises NotFound with its did-you-mean

    def _find(self, session, name: str, version: str) -> VersionRow | None:
        return session.scalar(select(VersionRow).where(VersionRow.name == name, VersionRow.version == version))

    def _row(self, session, name: str, version: str) -> VersionRow:
        row = self._find(session, name, version)
        if row is None:
            versions = [r.version for r in self._rows(session, name)]
            raise NotFound(f"{name} has no version {version}{did_you_mean(version, versions)} "
                           f"(published: {', '.join(self._sorted(versions))})")
        return row

    @staticmethod
    def _sorted(versions) -> list[str]:
        return sorted(versions, key=semantic_version.Version)


def _token_fields(row: TokenRow) -> dict:
    return {"id": row.id, "scopes": row.scopes.split(), "description": row.description,
            "created_at": _iso(row.created_at), "revoked": row.revoked_at is not None}


def _next_patch(version: str) -> str:
    parsed = semantic_version.Version(version)
    return str(parsed.next_patch())


def too_large(size: int, limit: int) -> PayloadTooLarge:
    return PayloadTooLarge(f"the upload is {size:,} bytes, over this registry's limit of {limit:,} bytes",
                           hint="Keep packages small (ONNX policies, a card, curves), or ask the registry "
                                "admin to raise the limit (`agentpkg serve --max-upload-mb`).")


def _robot_of(manifest) -> str | None:
    """The robot a version is bound to, for the `robot` column: an agent's embodiment, a composite's robot."""
    if isinstance(manifest, CompositeManifest):
        return manifest.robot
    return manifest.embodiment.robot if manifest.embodiment else None


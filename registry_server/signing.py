"""Publishers' public keys and the signatures of versions: the registry's side of package signing.

A publisher registers an ed25519 public key with their token (`POST /keys`); the key then belongs
to that token (the local user for an embedded registry). A signature is accepted for a version only
when it is by a key the calling token registered and nobody revoked, and only when it verifies over
`manifests.signatures.package_payload(name, version, sha256)` of that version's archive: a
signature that does not verify is refused (422), never stored. Revoking a key (its owner, or an
admin) refuses new signatures by it; the signatures it made stay served, because whether they are
trusted is each client's decision (its trust file), not the registry's.

Bounds: at most `MAX_KEYS_PER_TOKEN` keys registered per token (revoked ones count: they stay on
record), at most `MAX_SIGNATURES` signatures per version.
"""
from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import func, select

from agentpkg.manifests import api_schema as api
from agentpkg.manifests import signatures as sig
from agentpkg.manifests.errors import AgentpkgError, Conflict, Forbidden, IntegrityError, NotFound
from agentpkg.registry_server.auth import Principal
from agentpkg.registry_server.db import PublisherKeyRow, SignatureRow

MAX_KEYS_PER_TOKEN = 32
MAX_SIGNATURES = 16
DESCRIPTION_MAX = 500


def _iso(moment: datetime) -> str:
    if moment.tzinfo is None:  # SQLite drops the zone; we only ever store UTC
        moment = moment.replace(tzinfo=timezone.utc)
    return moment.isoformat(timespec="seconds")


def owner_label(token_id: int | None) -> str:
    return "local" if token_id is None else f"token {token_id}"


def key_info(row: PublisherKeyRow) -> api.KeyInfo:
    return api.KeyInfo(key_id=row.key_id, public_key=row.public_key, owner=owner_label(row.token_id),
                       description=row.description, created_at=_iso(row.created_at),
                       revoked=row.revoked_at is not None)


def signature_info(row: SignatureRow) -> api.SignatureInfo:
    return api.SignatureInfo(key_id=row.key_id, public_key=row.public_key, signature=row.signature,
                             signed_at=_iso(row.signed_at))


def _checked(check, value, what: str) -> str:
    try:
        return check(value, what)
    except ValueError as error:
        raise IntegrityError(str(error)) from None


def _owned_by(principal: Principal):
    return PublisherKeyRow.token_id.is_(None) if principal.token_id is None else \
        PublisherKeyRow.token_id == principal.token_id


def register_key(session, public_key: str, description: str, principal: Principal) -> api.KeyInfo:
    """Registers `public_key` for the calling token; registering it again is a no-op."""
    if not principal.is_admin and not any(s.startswith("publish:") for s in principal.scopes):
        raise Forbidden(f"{principal.label} may not register signing keys: that needs a publish scope "
                        f"(its scopes: {' '.join(principal.scopes) or 'none'})")
    _checked(sig.check_public_key, public_key, "public key")
    sig.parse_public_key(public_key)  # IntegrityError (422) for bytes that are no ed25519 key
    if len(description) > DESCRIPTION_MAX:
        raise AgentpkgError(f"a key description is at most {DESCRIPTION_MAX} characters")
    key_id = sig.key_id(public_key)
    existing = session.scalar(select(PublisherKeyRow).where(PublisherKeyRow.key_id == key_id))
    if existing is not None:
        if existing.token_id != principal.token_id:
            raise Conflict(f"key {key_id} is registered by another token on this registry",
                           hint="Generate a key of your own (`agentpkg key generate --force`) and register it.")
        if existing.revoked_at is not None:
            raise Conflict(f"key {key_id} was revoked on this registry; a revoked key stays revoked",
                           hint="Generate a new key (`agentpkg key generate --force`) and register that one.")
        return key_info(existing)
    count = session.scalar(select(func.count(PublisherKeyRow.id)).where(_owned_by(principal)))
    if count >= MAX_KEYS_PER_TOKEN:
        raise Conflict(f"{principal.label} has registered {count} keys, the most this registry keeps per token",
                       hint="Ask a registry admin for a new token.")
    row = PublisherKeyRow(key_id=key_id, public_key=public_key, token_id=principal.token_id,
                          description=description)
    session.add(row)
    session.commit()
    return key_info(row)


def list_keys(session, principal: Principal) -> list[api.KeyInfo]:
    """An admin sees every key; anyone else the keys of their own token."""
    query = select(PublisherKeyRow).order_by(PublisherKeyRow.id)
    if not principal.is_admin:
        query = query.where(_owned_by(principal))
    return [key_info(r) for r in session.scalars(query)]


def revoke_key(session, key_id: str, principal: Principal) -> api.KeyInfo:
    _checked(sig.check_key_id, key_id, "key id")
    row = session.scalar(select(PublisherKeyRow).where(PublisherKeyRow.key_id == key_id))
    if row is None or (not principal.is_admin and row.token_id != principal.token_id):
        raise NotFound(f"no key {key_id} registered by {principal.label}",
                       hint="`agentpkg key registered` lists the keys you can revoke.")
    row.revoked_at = row.revoked_at or datetime.now(timezone.utc)
    session.commit()
    return key_info(row)


def new_signature(session, principal: Principal, name: str, version: str, sha256: str, key_id: str,
                  signature: str) -> SignatureRow:
    """A verified, not yet stored signature row; refused unless the caller's live key made it."""
    _checked(sig.check_key_id, key_id, "signing key id")
    _checked(sig.check_signature, signature, "signature")
    key = session.scalar(select(PublisherKeyRow).where(PublisherKeyRow.key_id == key_id, _owned_by(principal)))
    if key is None:
        raise NotFound(f"{principal.label} has registered no key {key_id} on this registry",
                       hint="Register your public key first: `agentpkg key register`.")
    if key.revoked_at is not None:
        raise Forbidden(f"key {key_id} was revoked on this registry and signs nothing new",
                        hint="Generate a new key (`agentpkg key generate --force`), register it, and sign again.")
    if not sig.verify(key.public_key, sig.package_payload(name, version, sha256), signature):
        raise IntegrityError(f"the signature by key {key_id} does not verify for {name} {version} "
                             f"(archive sha256 {sha256[:12]}...); refused",
                             hint="Sign these exact bytes with the key you registered (`agentpkg publish --sign`).")
    return SignatureRow(key_id=key_id, public_key=key.public_key, signature=signature)


def attach(session, version_id: int, row: SignatureRow) -> None:
    """Adds a signature to a version (in the caller's transaction); one by the same key is kept."""
    present = list(session.scalars(select(SignatureRow).where(SignatureRow.version_id == version_id)))
    if any(p.key_id == row.key_id for p in present):
        return
    if len(present) >= MAX_SIGNATURES:
        raise Conflict(f"this version has {len(present)} signatures, the most a version keeps")
    row.version_id = version_id
    session.add(row)


def signatures_of(session, version_id: int) -> list[api.SignatureInfo]:
    rows = session.scalars(select(SignatureRow).where(SignatureRow.version_id == version_id)
                           .order_by(SignatureRow.id).limit(MAX_SIGNATURES))
    return [signature_info(r) for r in rows]

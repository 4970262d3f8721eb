"""Ed25519 signatures over canonical payloads: the primitives package signatures and certificates share.

Pure: no files, no network. The client signs and verifies packages with it, the registry verifies
uploads and signs certificates with it. Everything that comes from outside (a public key, a
signature, a key id) is matched whole against a fixed pattern before any decoding, and `verify`
never raises: a malformed key or signature is simply a signature that does not verify.

Text forms (all ASCII, fixed length):

| thing | form | length |
|---|---|---|
| public key | `ed25519:` + standard base64 of the 32 raw bytes | 52 |
| key id | first 16 hex digits of sha256(raw public key) | 16 |
| signature | standard base64 of the 64 raw bytes (no prefix: its key says the algorithm) | 88 |
| private key | PEM, PKCS#8, unencrypted (`-----BEGIN PRIVATE KEY-----`), read up to 4 KiB | ~119 |

A signature is over `canonical_payload(kind, fields)`: compact JSON with sorted keys of
`{"format": "agentpkg-signature/1", "kind": kind, "fields": fields}`. The `kind` ("package",
"certificate", ...) is inside what is signed, so a package signature can never be replayed as a
certificate signature, and the format tag lets a later version change the layout without a
signature of one being read as the other.
"""
from __future__ import annotations

import base64
import binascii
import hashlib
import json
import re
from typing import Annotated, Any

from cryptography.exceptions import InvalidSignature, UnsupportedAlgorithm
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from pydantic import AfterValidator

from agentpkg.manifests.errors import ConfigError, IntegrityError
from agentpkg.manifests.identifiers import show

PAYLOAD_FORMAT = "agentpkg-signature/1"
PACKAGE_KIND = "package"
CERTIFICATE_KIND = "certificate"

KEY_PREFIX = "ed25519:"
PUBLIC_KEY_RE = re.compile(r"ed25519:[A-Za-z0-9+/]{42}[AEIMQUYcgkosw048]=\Z")
SIGNATURE_RE = re.compile(r"[A-Za-z0-9+/]{85}[AQgw]==\Z")
KEY_ID_RE = re.compile(r"[0-9a-f]{16}\Z")
KIND_RE = re.compile(r"[a-z][a-z0-9_.-]{0,63}\Z")
PUBLIC_KEY_LEN = 52
SIGNATURE_LEN = 88
KEY_ID_LEN = 16
PRIVATE_KEY_MAX = 4096  # bytes of a private key file; a PKCS#8 ed25519 PEM is 119


# ---- text forms -------------------------------------------------------------------------------

def check_public_key(value: str, what: str = "public key") -> str:
    """A public key's text form, matched whole (ValueError otherwise, for pydantic fields)."""
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a string")
    if len(value) != PUBLIC_KEY_LEN or not PUBLIC_KEY_RE.match(value):
        raise ValueError(f"'{show(value)}' is not a valid {what}: expected 'ed25519:' and 44 base64 characters "
                         "(as `agentpkg key show` prints it)")
    return value


def check_signature(value: str, what: str = "signature") -> str:
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a string")
    if len(value) != SIGNATURE_LEN or not SIGNATURE_RE.match(value):
        raise ValueError(f"'{show(value)}' is not a valid {what}: expected 88 base64 characters")
    return value


def check_key_id(value: str, what: str = "key id") -> str:
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a string")
    if len(value) != KEY_ID_LEN or not KEY_ID_RE.match(value):
        raise ValueError(f"'{show(value)}' is not a valid {what}: expected 16 lowercase hex digits")
    return value


PublicKeyText = Annotated[str, AfterValidator(check_public_key)]
SignatureText = Annotated[str, AfterValidator(check_signature)]
KeyId = Annotated[str, AfterValidator(check_key_id)]


def _raw_public(key: Ed25519PublicKey) -> bytes:
    return key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def public_key_text(key: Ed25519PrivateKey | Ed25519PublicKey) -> str:
    """`ed25519:<base64>` of a key (of its public half for a private key)."""
    if isinstance(key, Ed25519PrivateKey):
        key = key.public_key()
    return KEY_PREFIX + base64.b64encode(_raw_public(key)).decode("ascii")


def parse_public_key(text: str) -> Ed25519PublicKey:
    """The key behind a public key text; IntegrityError for anything malformed."""
    try:
        check_public_key(text)
        raw = base64.b64decode(text[len(KEY_PREFIX):], validate=True)
        return Ed25519PublicKey.from_public_bytes(raw)
    except (ValueError, TypeError, binascii.Error, UnsupportedAlgorithm) as exc:
        raise IntegrityError(f"malformed public key '{show(text)}': {exc}",
                             hint="A public key reads 'ed25519:' and 44 base64 characters.") from None


def key_id(public_key: str | Ed25519PublicKey | Ed25519PrivateKey) -> str:
    """The short fingerprint of a key: the first 16 hex digits of sha256 of its 32 raw bytes."""
    if isinstance(public_key, str):
        public_key = parse_public_key(public_key)
    elif isinstance(public_key, Ed25519PrivateKey):
        public_key = public_key.public_key()
    return hashlib.sha256(_raw_public(public_key)).hexdigest()[:KEY_ID_LEN]


# ---- private keys -----------------------------------------------------------------------------

def generate_keypair() -> tuple[Ed25519PrivateKey, str]:
    """A fresh private key and its public key text."""
    key = Ed25519PrivateKey.generate()
    return key, public_key_text(key)


def private_key_to_pem(key: Ed25519PrivateKey) -> bytes:
    """PKCS#8 PEM, unencrypted: the file's 0600 mode is what protects it."""
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def load_private_key(data: bytes, where: str = "private key") -> Ed25519PrivateKey:
    """A private key from its PEM bytes; ConfigError (naming `where`) if it is not an ed25519 one."""
    if not isinstance(data, (bytes, bytearray)) or len(data) > PRIVATE_KEY_MAX:
        raise ConfigError(f"{where} is not an ed25519 private key (over {PRIVATE_KEY_MAX} bytes)",
                          hint="Generate one with `agentpkg key generate`.")
    try:
        key = serialization.load_pem_private_key(bytes(data), password=None)
    except (ValueError, TypeError, UnsupportedAlgorithm) as exc:
        raise ConfigError(f"{where} is not a readable unencrypted PEM private key: {str(exc)[:200]}",
                          hint="Generate one with `agentpkg key generate`.") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise ConfigError(f"{where} is a {type(key).__name__}, not an ed25519 key",
                          hint="Generate one with `agentpkg key generate`.")
    return key


# ---- payloads, signing, verifying -------------------------------------------------------------

def canonical_payload(kind: str, fields: dict[str, Any]) -> bytes:
    """The bytes a signature of `kind` covers: deterministic JSON (sorted keys, compact, ASCII)."""
    if not isinstance(kind, str) or not KIND_RE.match(kind):
        raise IntegrityError(f"'{show(kind)}' is not a valid signature kind")
    if not isinstance(fields, dict):
        raise IntegrityError("signature fields must be a table")
    try:
        text = json.dumps({"format": PAYLOAD_FORMAT, "kind": kind, "fields": fields}, sort_keys=True,
                          separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise IntegrityError(f"signature fields cannot be written canonically: {exc}") from None
    return text.encode("ascii")


def package_payload(name: str, version: str, sha256: str) -> bytes:
    """What a package signature covers: the name, the version and the archive's sha256."""
    return canonical_payload(PACKAGE_KIND, {"name": name, "version": version, "sha256": sha256})


def sign(private_key: Ed25519PrivateKey, payload: bytes) -> str:
    """A detached signature (base64) of `payload`."""
    return base64.b64encode(private_key.sign(payload)).decode("ascii")


def verify(public_key: str, payload: bytes, signature: str) -> bool:
    """Whether `signature` is `public_key`'s over `payload`. Never raises: malformed is False."""
    try:
        if not isinstance(payload, (bytes, bytearray)):
            return False
        check_signature(signature)
        key = parse_public_key(public_key)
        key.verify(base64.b64decode(signature, validate=True), bytes(payload))
        return True
    except (InvalidSignature, IntegrityError, ValueError, TypeError, binascii.Error):
        return False

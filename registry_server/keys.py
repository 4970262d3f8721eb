"""The registry's own signing key: the ed25519 key behind every behaviour certificate it issues.

Generated on first use (the first `agentpkg serve`, or the first certificate of an embedded
registry) into `DIR/registry-key`: PKCS#8 PEM, mode 0600 from its creation (a temp file renamed
with `os.link`, so two workers starting at once on one folder end up with the same key, never one
overwriting the other's). The public half is served at `GET /api/v1/registry-key`; clients pin it
on first use (docs/certificates.md). Rotating it means replacing the file and telling clients,
who then re-pin it: certificates signed with the old key stop verifying.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from agentpkg.manifests.api_schema import RegistryKeyAnswer
from agentpkg.manifests.signatures import (
    PRIVATE_KEY_MAX,
    generate_keypair,
    key_id,
    load_private_key,
    private_key_to_pem,
    public_key_text,
    sign,
)


@dataclass(frozen=True)
class RegistryKey:
    private: Ed25519PrivateKey
    public_key: str  # `ed25519:<base64>`
    key_id: str

    def sign(self, payload: bytes) -> str:
        return sign(self.private, payload)

    def public(self) -> RegistryKeyAnswer:
        return RegistryKeyAnswer(public_key=self.public_key, key_id=self.key_id)


def load_or_create(path: Path) -> RegistryKey:
    """The key in `path`, generated there (0600) if there is none yet."""
    path = Path(path)
    if not path.exists():
        _create(path)
    with open(path, "rb") as handle:
        data = handle.read(PRIVATE_KEY_MAX + 1)
    private = load_private_key(data, str(path))
    public = public_key_text(private)
    return RegistryKey(private=private, public_key=public, key_id=key_id(public))


def _create(path: Path) -> None:
    private, _public = generate_keypair()
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")  # 0600 already
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(private_key_to_pem(private))
            handle.flush()
            os.fsync(handle.fileno())
        try:
            os.link(tmp, path)  # never replaces: the first key written wins
        except FileExistsError:
            pass
    finally:
        Path(tmp).unlink(missing_ok=True)

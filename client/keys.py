"""The publisher's signing key: generated, stored 0600, loaded, and used to sign a package.

The key is an ed25519 private key in unencrypted PKCS#8 PEM at `settings.signing_key_file`
(`$AGENTPKG_HOME/keys/signing.key`, or `AGENTPKG_SIGNING_KEY`). Its file mode is what protects it:
it is written 0600 in a 0700 folder (`write_atomic`: the temp file has the mode from its creation),
and a key file that others can read or write is refused when loaded, as ssh refuses one.
`generate(force=True)` keeps the key it replaces as `keys/retired-<key id>.key` (0600), so a
rotation never destroys a key that signed published versions.
"""
from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from agentpkg.client.file_modes import SECRET, check_mode
from agentpkg.client.settings import Settings
from agentpkg.manifests import signatures as sig
from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.package_io.files import write_atomic


@dataclass(frozen=True)
class KeyInfo:
    path: Path
    public_key: str
    key_id: str
    retired: Path | None = None  # where the key it replaced went (generate --force)


def _read(path: Path) -> Ed25519PrivateKey:
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f"the signing key {path} is not a regular file")
        check_mode(path, "the signing key", SECRET, "and generate a new key if others may have copied it")
        with path.open("rb") as handle:
            data = handle.read(sig.PRIVATE_KEY_MAX + 1)
    except FileNotFoundError:
        raise ConfigError(f"no signing key at {path}",
                          hint="Create one with `agentpkg key generate` (or point AGENTPKG_SIGNING_KEY at yours).") \
            from None
    except OSError as error:
        raise ConfigError(f"cannot read the signing key {path}: {error.strerror or error}") from None
    return sig.load_private_key(data, f"the signing key {path}")


def load(settings: Settings) -> Ed25519PrivateKey:
    return _read(settings.signing_key_file)


def show(settings: Settings) -> KeyInfo:
    key = load(settings)
    return KeyInfo(settings.signing_key_file, sig.public_key_text(key), sig.key_id(key))


def generate(settings: Settings, force: bool = False) -> KeyInfo:
    """A new key at the settings' path; an existing one is replaced only with `force` (and kept retired)."""
    path = settings.signing_key_file
    retired = None
    if path.exists() or path.is_symlink():
        if not force:
            raise ConfigError(f"a signing key exists already at {path}; not overwritten",
                              hint="`agentpkg key show` prints it; `agentpkg key generate --force` replaces it "
                                   "(the old key is kept as keys/retired-<id>.key).")
        try:
            old_id = sig.key_id(_read(path))
        except ConfigError:
            old_id = "unreadable"
        retired = path.parent / f"retired-{old_id}.key"
        os.replace(path, retired)
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    key, public = sig.generate_keypair()
    write_atomic(path, sig.private_key_to_pem(key), mode=0o600)
    return KeyInfo(path, public, sig.key_id(public), retired)


def sign_package(key: Ed25519PrivateKey, name: str, version: str, sha256: str) -> dict:
    """`{key_id, signature}` of a package: what the registry stores beside the version."""
    return {"key_id": sig.key_id(key), "signature": sig.sign(key, sig.package_payload(name, version, sha256))}

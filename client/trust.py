"""The trust file (`$AGENTPKG_HOME/trusted-keys.toml`) and deciding whether a package is signed.

    # Keys agentpkg trusts to sign agents, per name prefix (`agentpkg key trust / untrust / revoke`).
    [[keys]]
    id = "5e058ad061afcebc"                      # optional; when given, must be the key's id
    public_key = "ed25519:ephqEeXzY67TaVSDtNWfy7r7koRmQtK+h9o8ebo6NWg="
    prefixes = ["low_reach_*"]                    # names, prefixes ending in `*`, or `*` alone
    note = "robotics team"                        # optional, shown in messages
    revoked = false                               # true: its signatures never count again

A package is *signed* when at least one of its signatures verifies, here, over
`package_payload(name, version, sha256)` with a key the trust file trusts for its name and has not
revoked. What the registry says about its signatures (that it verified them) is never taken: only
the public key in the signature and the trust file decide. `assess` classifies every signature
(does not verify; verifies but the key is unknown, trusted only for other names, or revoked) so a
refusal says exactly what was found and how to fix it.

Limits: at most `MAX_TRUSTED_KEYS` keys and `MAX_PREFIXES` prefixes per key; the file is read with
`manifests.toml_safe` (1 MiB, bounded nesting) and validated strictly (unknown fields refused); a
file that group or others can write is refused (client/file_modes.py), and it is written 0600.
"""
from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Callable, Iterable

import tomli_w
from pydantic import AfterValidator, Field, model_validator

from agentpkg.client.file_modes import TRUST_ANCHOR, check_mode
from agentpkg.manifests import signatures as sig
from agentpkg.manifests.base import StrictModel, validate_or_raise
from agentpkg.manifests.errors import ConfigError, IntegrityError
from agentpkg.manifests.identifiers import AGENT_NAME_MAX, ShortText, show
from agentpkg.manifests.package_io.files import write_atomic
from agentpkg.manifests.toml_safe import load_toml_file

MAX_TRUSTED_KEYS = 256
MAX_PREFIXES = 32
PREFIX_RE = re.compile(rf"(\*|[a-z][a-z0-9_]{{0,{AGENT_NAME_MAX - 1}}}\*?)\Z")
HEADER = ("# Keys agentpkg trusts to sign agents, per name prefix. Written by `agentpkg key trust`, `untrust`\n"
          "# and `revoke`; see docs/signing.md. A revoked key's signatures never count.\n")


def check_prefix(value: str) -> str:
    if not isinstance(value, str) or not PREFIX_RE.match(value):
        raise ValueError(f"'{show(value)}' is not a name prefix: use an agent name, a prefix ending in * "
                         "(low_reach_*), or * for every name")
    return value


Prefix = Annotated[str, AfterValidator(check_prefix)]


class TrustedKey(StrictModel):
    id: sig.KeyId | None = None
    public_key: sig.PublicKeyText
    prefixes: list[Prefix] = Field(min_length=1, max_length=MAX_PREFIXES)
    note: ShortText = ""
    revoked: bool = False

    @model_validator(mode="after")
    def _id_is_the_keys(self) -> "TrustedKey":
        try:
            actual = sig.key_id(self.public_key)
        except IntegrityError as error:
            raise ValueError(error.message) from None
        if self.id is not None and self.id != actual:
            raise ValueError(f"id {self.id} is not the id of public_key (it is {actual}); fix or remove the id")
        self.id = actual
        return self

    def trusts(self, name: str) -> bool:
        return not self.revoked and any(fnmatch.fnmatchcase(name, p) for p in self.prefixes)


class TrustFile(StrictModel):
    keys: list[TrustedKey] = Field(default_factory=list, max_length=MAX_TRUSTED_KEYS)

    @model_validator(mode="after")
    def _each_key_once(self) -> "TrustFile":
        seen = set()
        for key in self.keys:
            if key.id in seen:
                raise ValueError(f"key {key.id} is listed twice; keep one entry per key")
            seen.add(key.id)
        return self

    def find(self, key_id: str | None) -> TrustedKey | None:
        return next((k for k in self.keys if k.id == key_id), None)


# ---- reading and writing the file -------------------------------------------------------------

def load_trust(path: Path) -> TrustFile:
    """The trust file at `path`; an empty one when there is none (then nothing is trusted)."""
    path = Path(path)
    if not path.exists():
        return TrustFile()
    check_mode(path, "the trust file", TRUST_ANCHOR,
               "and check the keys in it (`agentpkg key list`): whoever could write it chose whose signatures count")
    data, _ = load_toml_file(path, "trust file", ConfigError)
    return validate_or_raise(TrustFile, data, str(path), "trust file", ConfigError)


def save_trust(path: Path, trust: TrustFile) -> None:
    data = {"keys": [k.model_dump(exclude_defaults=False) for k in trust.keys]}
    write_atomic(Path(path), (HEADER + tomli_w.dumps(data)).encode(), mode=0o600)


def _entry(trust: TrustFile, ref: str, path: Path) -> TrustedKey | None:
    """The entry a key id or public key names (None when absent); ConfigError for neither form."""
    if sig.KEY_ID_RE.match(ref):
        return trust.find(ref)
    try:
        return trust.find(sig.key_id(sig.check_public_key(ref)))
    except (ValueError, IntegrityError):
        raise ConfigError(f"'{show(ref)}' is neither a key id (16 hex digits) nor a public key "
                          "('ed25519:' and 44 base64 characters)",
                          hint=f"`agentpkg key list` shows the keys in {path}.") from None


def trust_key(path: Path, public_key: str, prefixes: list[str], note: str = "") -> TrustedKey:
    """Trusts `public_key` for `prefixes` (added to those it had); a revoked key stays revoked."""
    trust = load_trust(path)
    try:
        wanted = TrustedKey(public_key=public_key, prefixes=prefixes, note=note)
    except ValueError as error:  # pydantic's ValidationError is a ValueError
        problems = [e["msg"] for e in getattr(error, "errors", lambda: [])()] or [str(error)]
        raise ConfigError("cannot trust that key:", problems=problems,
                          hint="e.g. agentpkg key trust ed25519:... --prefix 'low_reach_*'") from None
    present = trust.find(wanted.id)
    if present is not None and present.revoked:
        raise ConfigError(f"key {wanted.id} is revoked in {path}; it is not trusted again by adding it",
                          hint="If the revocation was a mistake, `agentpkg key untrust` it first, then trust it.")
    if present is not None:
        merged = present.model_copy(update={"prefixes": list(dict.fromkeys(present.prefixes + wanted.prefixes)),
                                            "note": note or present.note})
        keys = [merged if k.id == wanted.id else k for k in trust.keys]
    else:
        merged, keys = wanted, trust.keys + [wanted]
    save_trust(path, validate_or_raise(TrustFile, {"keys": [k.model_dump() for k in keys]}, str(path),
                                       "trust file", ConfigError))
    return merged


def untrust_key(path: Path, ref: str) -> TrustedKey:
    """Removes a key from the trust file altogether."""
    trust = load_trust(path)
    present = _entry(trust, ref, path)
    if present is None:
        raise ConfigError(f"key {show(ref)} is not in {path}", hint="`agentpkg key list` shows the trusted keys.")
    save_trust(path, TrustFile(keys=[k for k in trust.keys if k.id != present.id]))
    return present


def revoke_key(path: Path, ref: str, note: str = "") -> TrustedKey:
    """Marks a key revoked: packages signed only by it are no longer signed. A key not yet in the
    file is added revoked (give its public key), so trusting it later needs an explicit untrust."""
    trust = load_trust(path)
    present = _entry(trust, ref, path)
    if present is None:
        if sig.KEY_ID_RE.match(ref):
            raise ConfigError(f"key {ref} is not in {path}; give its public key to record it as revoked")
        present = TrustedKey(public_key=ref, prefixes=["*"], note=note, revoked=True)
        keys = trust.keys + [present]
    else:
        present = present.model_copy(update={"revoked": True, "note": note or present.note})
        keys = [present if k.id == present.id else k for k in trust.keys]
    save_trust(path, TrustFile(keys=keys))
    return present


# ---- deciding -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Verdict:
    name: str
    version: str
    signer: str | None  # the key id of a verifying signature by a key trusted for the name
    findings: list[str] = field(default_factory=list)  # one line per signature that does not make it signed
    bad: list[str] = field(default_factory=list)  # those worth a warning: not verifying, or a revoked key
    hint: str | None = None

    @property
    def signed(self) -> bool:
        return self.signer is not None

    @property
    def signer_text(self) -> str:
        return self.signer or "unsigned"


def _suggested_prefix(name: str) -> str:
    head = name.split("_")
    return f"{'_'.join(head[:2])}_*" if len(head) > 2 else name


def assess(name: str, version: str, sha256: str, signatures: Iterable, trust: TrustFile,
           trust_path: Path | str = "the trust file") -> Verdict:
    """Verifies every signature locally and classifies it against the trust file."""
    payload = sig.package_payload(name, version, sha256)
    findings, bad, hints = [], [], []
    for found in signatures:
        kid = found.key_id
        entry = trust.find(kid)
        if entry is not None and entry.public_key != found.public_key:
            entry = None  # a key id is 64 bits of a digest: only the whole key is the trusted one
        if not sig.verify(found.public_key, payload, found.signature):
            line = f"key {kid}: its signature does not verify for {name} {version} (sha256 {sha256[:12]}...)"
            findings.append(line)
            bad.append(line)
        elif entry is not None and entry.revoked:
            line = f"key {kid}: verifies, but the key is revoked in {trust_path}"
            findings.append(line)
            bad.append(line)
            hints.append(f"Key {kid} is revoked: ask the publisher for a version signed by their new key.")
        elif entry is not None and entry.trusts(name):
            return Verdict(name, version, kid)
        elif entry is not None:
            findings.append(f"key {kid}: verifies, but {trust_path} trusts it only for {', '.join(entry.prefixes)}")
            hints.append(f"If key {kid} may sign {name}: `agentpkg key trust {found.public_key} --prefix "
                         f"'{_suggested_prefix(name)}'`.")
        else:
            findings.append(f"key {kid}: verifies, but the key is not in {trust_path}")
            hints.append(f"If you trust key {kid}, add it: `agentpkg key trust {found.public_key} --prefix "
                         f"'{_suggested_prefix(name)}'`.")
    if not findings:
        findings.append("it has no signatures")
        hints.append("Ask its publisher to sign it (`agentpkg publish --sign`, or `agentpkg key sign FOLDER` for "
                     "a published version), or install without --require-signed / AGENTPKG_REQUIRE_SIGNED.")
    return Verdict(name, version, None, findings, bad, " ".join(dict.fromkeys(hints)))


def enforce(verdict: Verdict, require: bool, notify: Callable[[str], None]) -> None:
    """Under `require`: refuses a package that is not signed. Otherwise warns about bad signatures."""
    if verdict.signed:
        return
    if require:
        raise IntegrityError(
            f"{verdict.name} {verdict.version} is not signed by a key trusted for '{verdict.name}'; refused "
            "(--require-signed / AGENTPKG_REQUIRE_SIGNED):", problems=verdict.findings,
            hint=(verdict.hint or "") + " Nothing was installed.")
    for line in verdict.bad:
        notify(f"warning: {verdict.name} {verdict.version}: {line}")

"""Package signatures: the primitives, the registry's checks, and install's own verification.

Each layer is tested for what it catches: the digest check catches an archive changed on the
registry's disk; the client's signature check catches a registry that serves other bytes *with a
matching digest* (the signature is over the old digest); the trust file decides which valid
signatures count (untrusted key, key trusted for another prefix, revoked key); and a registry that
serves malformed signatures or keys is refused cleanly (`tests.hostile`), changing nothing on disk.
Every case runs embedded and over HTTP where a registry is involved (`registry_env`).
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from sqlalchemy import update

from agentpkg.client import keys
from agentpkg.client.answers import InvalidAnswer
from agentpkg.client.package import load_package
from agentpkg.client.registry import open_registry
from agentpkg.client.settings import get_settings
from agentpkg.client.store import MARKER, installed_path
from agentpkg.client.trust import TrustFile, assess, load_trust, revoke_key, trust_key, untrust_key
from agentpkg.manifests import signatures as sig
from agentpkg.manifests.errors import ConfigError, Conflict, Forbidden, IntegrityError, NotFound
from agentpkg.manifests.package_io.archive import sha256_hex
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.db import VersionRow
from tests.factory import write_agent
from tests.hostile import assert_unchanged, refused, snapshot
from tests.test_malicious_registry import LyingRegistry, _archive, send_bytes

# ---- primitives ---------------------------------------------------------------------------------

def test_a_signature_verifies_only_for_its_payload_and_key():
    key, public = sig.generate_keypair()
    payload = sig.package_payload("reach_test", "1.0.0", "ab" * 32)
    signature = sig.sign(key, payload)
    assert len(public) == sig.PUBLIC_KEY_LEN and len(signature) == sig.SIGNATURE_LEN
    assert sig.verify(public, payload, signature)
    assert not sig.verify(public, sig.package_payload("reach_test", "1.0.1", "ab" * 32), signature)
    assert not sig.verify(public, sig.package_payload("reach_test", "1.0.0", "cd" * 32), signature)
    assert not sig.verify(sig.generate_keypair()[1], payload, signature)


def test_a_package_signature_is_never_a_certificate_signature():
    key, public = sig.generate_keypair()
    fields = {"name": "reach_test", "version": "1.0.0", "sha256": "ab" * 32}
    signature = sig.sign(key, sig.canonical_payload(sig.PACKAGE_KIND, fields))
    assert not sig.verify(public, sig.canonical_payload(sig.CERTIFICATE_KIND, fields), signature)
    # deterministic: key order does not change the bytes
    assert sig.canonical_payload("package", {"b": 1, "a": 2}) == sig.canonical_payload("package", {"a": 2, "b": 1})


@pytest.mark.parametrize("public_key, signature", [
    ("", "A" * 88), ("ed25519:" + "A" * 44, "A" * 88), ("rsa:" + "A" * 43 + "=", "A" * 88),
    ("ed25519:" + "A" * 43 + "=\n", "A" * 88), (None, None), (42, b"x"), ("ed25519:" + "é" * 43 + "=", "A" * 88),
    ("VALID", "A" * 87 + "="), ("VALID", "A" * 10_000_000), ("VALID", "A" * 86 + "=="), ("VALID", "!" * 88),
])
def test_verify_never_raises_on_hostile_keys_or_signatures(public_key, signature):
    if public_key == "VALID":
        public_key = sig.generate_keypair()[1]
    assert sig.verify(public_key, b"payload", signature) is False


def test_malformed_public_keys_and_private_keys_are_clean_errors():
    refused(lambda: sig.parse_public_key("ed25519:nope"), IntegrityError, "malformed public key 'ed25519:nope'")
    refused(lambda: sig.key_id("x" * 100), IntegrityError, r"malformed public key .*\(100 characters\)")
    refused(lambda: sig.load_private_key(b"not a key", "k.pem"), ConfigError, "k.pem is not a readable")
    refused(lambda: sig.load_private_key(b"x" * 5000, "k.pem"), ConfigError, "over 4096 bytes")
    refused(lambda: sig.canonical_payload("package", {"x": float("nan")}), IntegrityError, "cannot be written")
    key, public = sig.generate_keypair()
    assert sig.public_key_text(sig.load_private_key(sig.private_key_to_pem(key))) == public


# ---- helpers --------------------------------------------------------------------------------------

def _my_key(env, register: bool = True):
    settings = get_settings()
    made = keys.generate(settings, force=True)
    if register:
        with env.open() as registry:
            registry.register_key(made.public_key)
    return made


def _trust(public_key: str, *prefixes: str):
    return trust_key(get_settings().trusted_keys_file, public_key, list(prefixes or ["reach_*"]))


@pytest.fixture
def signed(registry_env):
    """reach_test 1.0.0 published and signed by a registered key the trust file trusts for reach_*."""
    made = _my_key(registry_env)
    _trust(made.public_key)
    with registry_env.open() as registry:
        result = registry.publish(registry_env.agent(), sign=True)
    assert result.signer == made.key_id
    registry_env.key = made
    return registry_env


# ---- the registry ---------------------------------------------------------------------------------

def test_a_signed_publish_stores_the_signature_with_the_version(signed):
    with signed.open() as registry:
        found = registry.resolve("reach_test@1.0.0")
        installed = registry.install("reach_test@1.0.0", require_signed=True)
    assert [s.key_id for s in found.signatures] == [signed.key.key_id]
    assert installed.signer == signed.key.key_id
    marker = json.loads((installed.path / MARKER).read_text())
    assert marker["signatures"][0]["key_id"] == signed.key.key_id


def test_a_signature_that_does_not_verify_is_refused_at_upload_and_nothing_is_published(registry_env):
    made = _my_key(registry_env)
    data = pack_files(load_package(registry_env.agent()).files)
    other = sig.sign(keys.load(get_settings()), sig.package_payload("reach_test", "1.0.0", "ab" * 32))
    with registry_env.open() as registry:
        refused(lambda: registry.backend.publish(data, {"key_id": made.key_id, "signature": other}), IntegrityError,
                f"the signature by key {made.key_id} does not verify for reach_test 1.0.0")
        refused(lambda: registry.resolve("reach_test"), NotFound, "no agent named 'reach_test'")


def test_a_signature_by_an_unregistered_key_is_refused(registry_env):
    _my_key(registry_env, register=False)
    with registry_env.open() as registry:
        refused(lambda: registry.publish(registry_env.agent(), sign=True), NotFound,
                "has registered no key .* on this registry(.|\n)*agentpkg key register")


def test_a_key_revoked_on_the_registry_signs_nothing_new_but_its_signatures_stay(signed):
    with signed.open() as registry:
        revoked = registry.revoke_key(signed.key.key_id)
        assert revoked["revoked"] is True
        refused(lambda: registry.publish(signed.agent(version="1.1.0"), sign=True), Forbidden,
                f"key {signed.key.key_id} was revoked on this registry and signs nothing new")
        refused(lambda: registry.resolve("reach_test@1.1.0"), NotFound, "no version")
        # what it signed before is still served, and still verifies (the trust file decides)
        assert registry.install("reach_test@1.0.0", require_signed=True).signer == signed.key.key_id
        refused(lambda: registry.register_key(signed.key.public_key), Conflict, "revoked on this registry")


def test_keys_belong_to_the_token_that_registered_them(http_env):
    publisher, other = http_env.token("publish:reach_*"), http_env.token("publish:reach_*")
    http_env.use_token(publisher)
    made = _my_key(http_env)
    http_env.use_token(other)
    with http_env.open() as registry:
        refused(lambda: registry.register_key(made.public_key), Conflict, "registered by another token")
        refused(lambda: registry.publish(http_env.agent(), sign=True), NotFound, "has registered no key")
        assert registry.list_keys() == []
        refused(lambda: registry.revoke_key(made.key_id), NotFound, f"no key {made.key_id}")
    http_env.use_token(http_env.admin_token)
    with http_env.open() as registry:
        assert [k["key_id"] for k in registry.list_keys()] == [made.key_id]  # an admin sees every key
    http_env.use_token(http_env.token("yank:reach_*"))
    with http_env.open() as registry:
        refused(lambda: registry.register_key(sig.generate_keypair()[1]), Forbidden, "needs a publish scope")


def test_signing_a_published_version_later_checks_the_registry_has_these_bytes(registry_env):
    folder = registry_env.agent()
    with registry_env.open() as registry:
        registry.publish(folder)
        made = _my_key(registry_env)
        assert registry.sign(folder).signer == made.key_id
        assert [s.key_id for s in registry.resolve("reach_test@1.0.0").signatures] == [made.key_id]
        # other bytes under the same name and version: the registry's digest differs, the signature fails
        refused(lambda: registry.sign(registry_env.agent(readme="other bytes")), IntegrityError, "does not verify")


# ---- install: which layer catches what ---------------------------------------------------------------

def test_an_archive_changed_on_the_registry_fails_the_digest_check(signed):
    row = signed.service.resolve("reach_test@1.0.0")
    blob = signed.service.blobs.path(row.sha256)
    blob.chmod(0o644)
    data = bytearray(blob.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte changed on the registry's disk
    blob.write_bytes(bytes(data))
    with signed.open() as registry:
        refused(lambda: registry.install("reach_test@1.0.0", require_signed=True), IntegrityError,
                "does not match the registry's")
    assert installed_path("reach_test", "1.0.0") is None


def _swap_archive(env, readme: str = "swapped") -> str:
    """The registry serves other bytes for reach_test 1.0.0, and claims their digest: only the signature
    (over the original digest) can tell."""
    data = pack_files(load_package(env.agent(readme=readme)).files)
    digest = sha256_hex(data)
    env.service.blobs.put(data, digest)
    with env.service.sessions() as session:
        session.execute(update(VersionRow).where(VersionRow.name == "reach_test")
                        .values(sha256=digest, size=len(data)))
        session.commit()
    return digest


def test_a_swapped_archive_with_a_matching_digest_fails_the_signature(signed):
    digest = _swap_archive(signed)
    before = snapshot(signed.tmp / "agentpkg_home")
    with signed.open() as registry:
        refused(lambda: registry.install("reach_test@1.0.0", require_signed=True), IntegrityError,
                rf"reach_test 1.0.0 is not signed by a key trusted for 'reach_test'(.|\n)*key {signed.key.key_id}: "
                rf"its signature does not verify for reach_test 1.0.0 \(sha256 {digest[:12]}")
    assert_unchanged(before, signed.tmp / "agentpkg_home")  # refused before anything was downloaded


def test_without_require_signed_a_bad_signature_is_a_warning(signed):
    _swap_archive(signed)
    notes: list[str] = []
    with open_registry(notify=notes.append) as registry:
        installed = registry.install("reach_test@1.0.0")
    assert installed.signer == "unsigned"
    assert any(n.startswith("warning: reach_test 1.0.0: key ") and "does not verify" in n for n in notes), notes


def test_an_unsigned_package_is_refused_under_require_signed(registry_env):
    with registry_env.open() as registry:
        registry.publish(registry_env.agent())
        refused(lambda: registry.install("reach_test", require_signed=True), IntegrityError,
                r"reach_test 1.0.0 is not signed(.|\n)*it has no signatures(.|\n)*agentpkg publish --sign")
        assert registry.install("reach_test").signer == "unsigned"  # not required: installs
    assert installed_path("reach_test", "1.0.0") is not None


def test_the_setting_requires_signatures_too(registry_env):
    with registry_env.open() as registry:
        registry.publish(registry_env.agent())
    registry_env.monkeypatch.setenv("AGENTPKG_REQUIRE_SIGNED", "1")
    with registry_env.open() as registry:
        refused(lambda: registry.install("reach_test"), IntegrityError, "AGENTPKG_REQUIRE_SIGNED")


@pytest.mark.parametrize("case", ["untrusted", "other prefix", "revoked"])
def test_a_valid_signature_by_a_key_the_trust_file_does_not_trust_is_refused(signed, case):
    path = get_settings().trusted_keys_file
    kid, public = signed.key.key_id, signed.key.public_key
    if case == "untrusted":
        untrust_key(path, kid)
        expected = rf"key {kid}: verifies, but the key is not in (.|\n)*agentpkg key trust {re.escape(public)} " \
                   r"--prefix 'reach_test'"
    elif case == "other prefix":
        untrust_key(path, kid)
        trust_key(path, public, ["low_reach_*", "high_stacking"])
        expected = rf"key {kid}: verifies, but .* trusts it only for low_reach_\*, high_stacking"
    else:
        revoke_key(path, kid)
        expected = rf"key {kid}: verifies, but the key is revoked in (.|\n)*signed by their new key"
    with signed.open() as registry:
        refused(lambda: registry.install("reach_test@1.0.0", require_signed=True), IntegrityError, expected)
    assert installed_path("reach_test", "1.0.0") is None


def test_rotation_old_versions_verify_with_the_old_key_while_it_is_trusted(signed):
    old = signed.key
    new = _my_key(signed)  # generate --force keeps the old key as retired-<id>.key
    assert (get_settings().signing_key_file.parent / f"retired-{old.key_id}.key").is_file()
    _trust(new.public_key)
    with signed.open() as registry:
        registry.publish(signed.agent(version="1.1.0"), sign=True)
        assert registry.install("reach_test@1.0.0", require_signed=True).signer == old.key_id
        assert registry.install("reach_test@1.1.0", require_signed=True).signer == new.key_id
        revoke_key(get_settings().trusted_keys_file, old.key_id)
        refused(lambda: registry.install("reach_test@1.0.0", require_signed=True), IntegrityError, "revoked")
        assert registry.install("reach_test@1.1.0", require_signed=True).signer == new.key_id


# ---- offline: the recorded signatures are verified again -----------------------------------------------

def test_offline_installs_recheck_the_signatures_they_recorded(signed):
    with signed.open() as registry:
        registry.install("reach_test@1.0.0", require_signed=True)
    signed.monkeypatch.setenv("AGENTPKG_OFFLINE", "1")
    with open_registry() as registry:
        assert registry.install("reach_test@1.0.0", require_signed=True).signer == signed.key.key_id
        revoke_key(get_settings().trusted_keys_file, signed.key.key_id)
        refused(lambda: registry.install("reach_test@1.0.0", require_signed=True), IntegrityError, "revoked")


def test_a_cache_record_whose_signature_was_changed_is_refused_offline(signed):
    with signed.open() as registry:
        found = registry.resolve("reach_test@1.0.0")
        installed = registry.install("reach_test@1.0.0")
    record = get_settings().cache_dir / f"{found.sha256}.json"
    data = json.loads(record.read_text())
    forged = sig.sign(sig.generate_keypair()[0], sig.package_payload("reach_test", "1.0.0", found.sha256))
    data["signatures"][0]["signature"] = forged
    record.write_text(json.dumps(data))
    for path in sorted(installed.path.rglob("*"), reverse=True):  # uninstall: only the cache is left
        path.unlink() if path.is_file() else path.rmdir()
    installed.path.rmdir()
    signed.monkeypatch.setenv("AGENTPKG_OFFLINE", "1")
    with open_registry() as registry:
        refused(lambda: registry.install("reach_test@1.0.0", require_signed=True), IntegrityError,
                "its signature does not verify")


# ---- the trust file ---------------------------------------------------------------------------------

@pytest.mark.parametrize("text, expected", [
    ('[[keys]]\npublic_key = "ed25519:nope"\nprefixes = ["*"]\n', "not a valid public key"),
    ('[[keys]]\npublic_key = "PK"\nprefixes = ["reach_*"]\nid = "0000000000000000"\n', "is not the id of public_key"),
    ('[[keys]]\npublic_key = "PK"\nprefixes = ["re*ach"]\n', "is not a name prefix"),
    ('[[keys]]\npublic_key = "PK"\nprefixes = []\n', "at least 1 item"),
    ('[[keys]]\npublic_key = "PK"\nprefixes = ["*"]\ntrusted = true\n', "unknown field 'trusted'"),
    ('[[keys]]\npublic_key = "PK"\nprefixes = ["*"]\n[[keys]]\npublic_key = "PK"\nprefixes = ["*"]\n',
     "is listed twice"),
    ('[[keys]]\npublic_key = "PK"\nprefixes = ["*"]\nnote = "\\u001b[2J"\n', "control or invisible character"),
    ("keys = [" * 100 + "]" * 100, "nests arrays or tables more than 32 deep"),
    ("[[keys]]\n" * 300, "at most 256 items|public_key"),
    ("not toml = = =", "not valid TOML"),
])
def test_a_hostile_trust_file_is_a_clean_error_naming_it(tmp_path, text, expected):
    path = tmp_path / "trusted-keys.toml"
    path.write_text(text.replace("PK", sig.generate_keypair()[1]))
    error = refused(lambda: load_trust(path), ConfigError, expected)
    assert str(path) in str(error)


def test_trusting_a_revoked_key_again_needs_an_explicit_untrust(tmp_path):
    path = tmp_path / "trusted-keys.toml"
    _key, public = sig.generate_keypair()
    revoke_key(path, public)  # not in the file yet: recorded as revoked
    refused(lambda: trust_key(path, public, ["*"]), ConfigError, "revoked .* not trusted again by adding it")
    untrust_key(path, public)
    assert trust_key(path, public, ["reach_*"]).trusts("reach_test")
    assert trust_key(path, public, ["low_*"]).prefixes == ["reach_*", "low_*"]  # added to what it had
    refused(lambda: revoke_key(path, "0123456789abcdef"), ConfigError, "give its public key")
    refused(lambda: untrust_key(path, "nonsense"), ConfigError, "neither a key id")


def test_assess_without_signatures_or_trust_is_unsigned():
    verdict = assess("reach_test", "1.0.0", "ab" * 32, [], TrustFile())
    assert verdict.signer_text == "unsigned" and verdict.findings == ["it has no signatures"]


# ---- a registry that lies about signatures -----------------------------------------------------------

def _served_signature(key, public, name="reach_test", version="1.1.0", sha256=None, **lies) -> dict:
    return {"key_id": sig.key_id(public), "public_key": public,
            "signature": sig.sign(key, sig.package_payload(name, version, sha256)), "signed_at": "now", **lies}


@pytest.fixture
def lying_signer(tmp_path, monkeypatch):
    with LyingRegistry() as server:
        monkeypatch.setenv("AGENTPKG_REGISTRY", server.url)
        server.new = _archive(tmp_path, "reach_test", "1.1.0")
        server.archive = send_bytes(server.new)
        server.key, server.public = sig.generate_keypair()
        trust_key(get_settings().trusted_keys_file, server.public, ["reach_*"])
        yield server


def _answer(server, signatures) -> None:
    server.answer(name="reach_test", version="1.1.0", sha256=sha256_hex(server.new), size=len(server.new),
                  yanked=False, signatures=signatures)


def test_an_honest_signature_from_a_fake_server_installs(lying_signer):
    _answer(lying_signer, [_served_signature(lying_signer.key, lying_signer.public,
                                             sha256=sha256_hex(lying_signer.new))])
    with open_registry() as registry:
        assert registry.install("reach_test@^1", require_signed=True).signer == sig.key_id(lying_signer.public)


def _lie(name: str):
    def build(s):
        good = _served_signature(s.key, s.public, sha256=sha256_hex(s.new))
        other_key, other_public = sig.generate_keypair()
        return {
            "malformed signature": [{**good, "signature": "A" * 87 + "\n"}],
            "huge signature": [{**good, "signature": "A" * 1_000_000}],
            "malformed public key": [{**good, "public_key": "ed25519:" + "A" * 40}],
            "key id not the key's": [{**good, "key_id": "0123456789abcdef"}],
            "signature as a number": [{**good, "signature": 12345}],
            "signatures not a list": {"key_id": good["key_id"]},
            "too many signatures": [good] * 17,
            "signature over another digest": [_served_signature(s.key, s.public, sha256="ab" * 32)],
            "signature for another version": [_served_signature(s.key, s.public, version="1.0.0",
                                                                sha256=sha256_hex(s.new))],
            "a stranger's valid signature": [_served_signature(other_key, other_public, sha256=sha256_hex(s.new))],
            "trusted key id with a stranger's key": [{**_served_signature(other_key, other_public,
                                                                          sha256=sha256_hex(s.new)),
                                                      "key_id": good["key_id"]}],
        }[name]
    return build


SIGNATURE_LIES = {
    "malformed signature": (InvalidAnswer, r"signatures\.0\.signature: .*not a valid signature"),
    "huge signature": (InvalidAnswer, r"\(1000000 characters\)' is not a valid signature: expected 88 base64"),
    "malformed public key": (InvalidAnswer, r"signatures\.0\.public_key: .*not a valid public key"),
    "key id not the key's": (InvalidAnswer, "key id 0123456789abcdef is not the id of its public key"),
    "signature as a number": (InvalidAnswer, r"signatures\.0\.signature: .*string"),
    "signatures not a list": (InvalidAnswer, r"signatures: .*list"),
    "too many signatures": (InvalidAnswer, r"signatures: .*at most 16 items"),
    "signature over another digest": (IntegrityError, "its signature does not verify"),
    "signature for another version": (IntegrityError, "its signature does not verify"),
    "a stranger's valid signature": (IntegrityError, "verifies, but the key is not in"),
    "trusted key id with a stranger's key": (InvalidAnswer, "is not the id of its public key"),
}


@pytest.mark.parametrize("case", list(SIGNATURE_LIES))
def test_a_registry_lying_about_signatures_is_refused_cleanly(lying_signer, tmp_path, case):
    error_type, expected = SIGNATURE_LIES[case]
    _answer(lying_signer, _lie(case)(lying_signer))
    before = snapshot(tmp_path)
    with open_registry() as registry:
        refused(lambda: registry.install("reach_test@^1", require_signed=True), error_type, expected)
    assert_unchanged(before, tmp_path)
    assert installed_path("reach_test", "1.1.0") is None


def test_the_key_file_is_private_and_never_overwritten_without_force(tmp_path):
    settings = get_settings()
    made = keys.generate(settings)
    assert made.path == Path(settings.home) / "keys" / "signing.key"
    assert made.path.stat().st_mode & 0o777 == 0o600 and made.path.parent.stat().st_mode & 0o777 == 0o700
    refused(lambda: keys.generate(settings), ConfigError, "exists already .* not overwritten(.|\n)*--force")
    assert keys.show(settings).key_id == made.key_id
    made.path.chmod(0o644)
    refused(lambda: keys.load(settings), ConfigError, "can be read or written by others .*mode 644(.|\n)*chmod 600")


def test_an_older_registry_database_gains_the_signing_tables_when_opened(tmp_path):
    from sqlalchemy import create_engine, inspect, text

    from agentpkg.registry_server.config import RegistryConfig
    from agentpkg.registry_server.service import RegistryService

    folder = tmp_path / "old_registry"
    service = RegistryService(RegistryConfig.for_folder(folder))
    service.publish(pack_files(load_package(write_agent(tmp_path / "a")).files))
    url = service.config.url
    service.close()
    engine = create_engine(url)
    with engine.begin() as connection:  # as a registry from before signatures left it
        connection.execute(text("DROP TABLE signatures"))
        connection.execute(text("DROP TABLE publisher_keys"))
        connection.execute(text("DROP TABLE alembic_version"))  # as a registry from before migrations
    engine.dispose()
    reopened = RegistryService(RegistryConfig.for_folder(folder))
    try:
        assert {"signatures", "publisher_keys"} <= set(inspect(reopened.engine).get_table_names())
        assert reopened.resolve("reach_test").signatures == []
    finally:
        reopened.close()


def test_a_key_whose_id_collides_with_a_trusted_one_is_not_trusted():
    """Only the whole public key is trusted, never its 64-bit id (a second preimage of 64 bits is work,
    not impossible): a signature whose key claims a trusted id is judged by its own key."""
    key, public = sig.generate_keypair()
    other_key, other_public = sig.generate_keypair()
    trust = TrustFile(keys=[{"public_key": public, "prefixes": ["*"]}])
    payload_sha = "ab" * 32
    forged = type("Served", (), {"key_id": sig.key_id(public), "public_key": other_public,
                                 "signature": sig.sign(other_key, sig.package_payload("x", "1.0.0", payload_sha))})
    verdict = assess("x", "1.0.0", payload_sha, [forged], trust)
    assert not verdict.signed and "not in" in verdict.findings[0]

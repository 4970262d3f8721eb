"""`agentpkg key ...`, `publish --sign`, `install --require-signed` and the runtime's signer, through the real CLI.

The journey a publisher and a user type (docs/signing.md): generate a key (0600), register it,
publish signed, trust the key for a prefix, install with `--require-signed`; rotate and revoke;
`runtime lock` records each agent's signer and `runtime check/run --require-signed` refuse unsigned
agents. Every refusal is checked for its message: what was found and the command that fixes it.
"""
from __future__ import annotations

import json
import re

from typer.testing import CliRunner

from agentpkg.client.settings import get_settings
from agentpkg.manifests.errors import AgentpkgError
from agentpkg.runtime.cli.app import _register as register_runtime
from agentpkg.runtime.cli.app import app as runtime_app
from agentpkg.runtime.lock import lock_path, read_lock
from tests.factory import high_manifest_dict, write_high_agent
from tests.test_runtime_checks import stack, write_stack

register_runtime()
RUNTIME = CliRunner()


def _error(result) -> str:
    """The user-facing error a command raised (message, problems and hint), as `run_app` prints it."""
    assert result.exit_code == 1 and isinstance(result.exception, AgentpkgError), result.output
    return str(result.exception)


def _key(env) -> dict:
    result = env.cli("key", "generate", "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_key_generate_writes_a_private_key_and_refuses_to_overwrite_it(registry_env):
    result = registry_env.cli("key", "generate")
    assert result.exit_code == 0, result.output
    path = get_settings().signing_key_file
    assert f"wrote {path} (mode 600)" in result.stdout and path.stat().st_mode & 0o777 == 0o600
    public = re.search(r"public key (ed25519:\S+)", result.stdout).group(1)
    again = registry_env.cli("key", "generate")
    assert "a signing key exists already" in _error(again) and "--force" in _error(again)
    shown = registry_env.cli("key", "show")
    assert public in shown.stdout
    forced = registry_env.cli("key", "generate", "--force")
    assert forced.exit_code == 0 and "the key it replaced is kept as" in forced.stdout
    assert public not in forced.stdout


def test_the_signing_journey_publish_trust_install(registry_env):
    made = _key(registry_env)
    assert registry_env.cli("key", "register").exit_code == 0
    folder = registry_env.agent()
    published = registry_env.cli("publish", "--sign", folder)
    assert published.exit_code == 0, published.output
    assert f"signed with key {made['key_id']}" in published.stdout
    refused = registry_env.cli("install", "reach_test", "--require-signed")
    assert f"key {made['key_id']}: verifies, but the key is not in" in _error(refused)
    assert f"agentpkg key trust {made['public_key']} --prefix 'reach_test'" in _error(refused)
    trusted = registry_env.cli("key", "trust", made["public_key"], "--prefix", "reach_*", "--note", "us")
    assert trusted.exit_code == 0 and f"trusted key {made['key_id']} for reach_*" in trusted.stdout
    installed = registry_env.cli("install", "reach_test", "--require-signed")
    assert installed.exit_code == 0, installed.output
    assert f"signed by {made['key_id']}" in installed.stdout
    listed = registry_env.cli("key", "list", "--json")
    assert json.loads(listed.stdout)[0] | {"note": "us"} == {"id": made["key_id"], "public_key": made["public_key"],
                                                             "prefixes": ["reach_*"], "note": "us", "revoked": False}
    info = registry_env.cli("info", "reach_test", "--json")
    assert json.loads(info.stdout)["signed_by"] == made["key_id"]


def test_unsigned_is_refused_under_the_setting_with_the_fix_named(registry_env):
    assert registry_env.cli("publish", registry_env.agent()).exit_code == 0
    registry_env.monkeypatch.setenv("AGENTPKG_REQUIRE_SIGNED", "1")
    result = registry_env.cli("install", "reach_test")
    assert "reach_test 1.0.0 is not signed by a key trusted for 'reach_test'" in _error(result)
    assert "it has no signatures" in _error(result) and "agentpkg publish --sign" in _error(result)


def test_publish_sign_without_a_key_says_how_to_make_one(registry_env):
    result = registry_env.cli("publish", "--sign", registry_env.agent())
    assert "no signing key at" in _error(result) and "agentpkg key generate" in _error(result)


def test_rotation_register_a_new_key_re_sign_and_revoke_the_old_one(registry_env):
    old = _key(registry_env)
    registry_env.cli("key", "register")
    folder = registry_env.agent()
    assert registry_env.cli("publish", "--sign", folder).exit_code == 0
    registry_env.cli("key", "trust", old["public_key"], "--prefix", "reach_*")
    new = json.loads(registry_env.cli("key", "generate", "--force", "--json").stdout)
    assert registry_env.cli("key", "register").exit_code == 0
    registry_env.cli("key", "trust", new["public_key"], "--prefix", "reach_*")
    resigned = registry_env.cli("key", "sign", folder)  # the published version, signed again by the new key
    assert resigned.exit_code == 0, resigned.output
    assert f"with key {new['key_id']}" in resigned.stdout
    assert registry_env.cli("key", "unregister", old["key_id"]).exit_code == 0
    revoked = registry_env.cli("key", "revoke", old["key_id"], "--note", "laptop lost")
    assert revoked.exit_code == 0 and "its signatures no longer count" in revoked.stdout
    installed = registry_env.cli("install", "reach_test", "--require-signed")
    assert installed.exit_code == 0, installed.output
    assert f"signed by {new['key_id']}" in installed.stdout
    registered = json.loads(registry_env.cli("key", "registered", "--json").stdout)
    assert {k["key_id"]: k["revoked"] for k in registered} == {old["key_id"]: True, new["key_id"]: False}
    # the registry refuses new signatures by the unregistered key (kept as retired-<id>.key)
    retired = get_settings().signing_key_file.parent / f"retired-{old['key_id']}.key"
    registry_env.monkeypatch.setenv("AGENTPKG_SIGNING_KEY", str(retired))
    assert f"key {old['key_id']} was revoked on this registry" in _error(registry_env.cli("key", "sign", folder))
    registry_env.monkeypatch.delenv("AGENTPKG_SIGNING_KEY")
    again = registry_env.cli("key", "untrust", new["key_id"])
    assert again.exit_code == 0 and f"removed key {new['key_id']}" in again.stdout
    refused = registry_env.cli("install", "reach_test", "--require-signed")
    assert "revoked in" in _error(refused) and "not in" in _error(refused)


def test_bad_key_arguments_are_clean_errors(registry_env):
    for args, expected in [
        (("key", "trust", "ed25519:short", "--prefix", "reach_*"), "not a valid public key"),
        (("key", "trust", "ed25519:" + "A" * 43 + "=", "--prefix", "re*ach"), "is not a name prefix"),
        (("key", "untrust", "nothing"), "neither a key id"),
        (("key", "unregister", "NOTHEX"), "not a valid key id"),
        (("key", "show",), "no signing key at"),
    ]:
        assert expected in _error(registry_env.cli(*args)), args


# ---- the runtime ---------------------------------------------------------------------------------

def _publish_high(env, sign: bool) -> None:
    folder = write_high_agent(env.tmp / "high", high_manifest_dict())
    args = ("publish", "--sign", folder) if sign else ("publish", folder)
    assert env.cli(*args).exit_code == 0


def test_the_lock_records_each_agents_signer(registry_env):
    made = _key(registry_env)
    registry_env.cli("key", "register")
    registry_env.cli("key", "trust", made["public_key"], "--prefix", "high_*")
    _publish_high(registry_env, sign=True)
    path = write_stack(registry_env.tmp, stack())
    locked = RUNTIME.invoke(runtime_app, ["lock", str(path), "--require-signed"])
    assert locked.exit_code == 0, locked.output
    assert f"signer {made['key_id']}" in locked.stdout
    assert read_lock(lock_path(path)).agents["high"].signer == made["key_id"]
    checked = RUNTIME.invoke(runtime_app, ["check", str(path), "--require-signed"])
    assert checked.exit_code == 0, checked.output
    assert f"signed by {made['key_id']}" in checked.stdout


def test_runtime_check_and_run_refuse_unsigned_agents_under_require_signed(registry_env):
    _publish_high(registry_env, sign=False)
    path = write_stack(registry_env.tmp, stack())
    locked = RUNTIME.invoke(runtime_app, ["lock", str(path)])
    assert locked.exit_code == 0 and "signer unsigned" in locked.stdout
    assert read_lock(lock_path(path)).agents["high"].signer == "unsigned"
    for command in (["check", str(path), "--require-signed"], ["run", str(path), "--episodes", "1", "--require-signed"]):
        shown = _error(RUNTIME.invoke(runtime_app, command))
        assert "high_test 1.0.0 is not signed by a key trusted for 'high_test'" in shown
        assert "it has no signatures" in shown


def test_a_lock_with_a_hostile_signer_is_refused(registry_env):
    _publish_high(registry_env, sign=False)
    path = write_stack(registry_env.tmp, stack())
    RUNTIME.invoke(runtime_app, ["lock", str(path)])
    lock = lock_path(path)
    lock.write_text(lock.read_text().replace('signer = "unsigned"', 'signer = "../../etc\\u001b[2J"'))
    shown = _error(RUNTIME.invoke(runtime_app, ["check", str(path)]))
    assert "is not a signer: a key id (16 hex digits) or 'unsigned'" in shown

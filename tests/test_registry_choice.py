"""Which registry a command acts on: `--registry`, AGENTPKG_REGISTRY, `login`'s default, the local one.

Every command that talks to a registry says which one, `login URL` makes URL the default, and the
settings (environment, credentials file) are validated: a bad value is one clear ConfigError.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from agentpkg.client.registry import open_registry
from agentpkg.client.settings import get_settings
from agentpkg.manifests.errors import ConfigError

REGISTRY_COMMANDS = [["publish"], ["install"], ["search"], ["info"], ["yank"], ["gc"],
                     ["token", "create"], ["token", "list"], ["token", "revoke"]]


def test_login_makes_the_url_the_default_registry_for_token_create(http_env, isolated_home, monkeypatch):
    monkeypatch.delenv("AGENTPKG_REGISTRY")
    http_env.use_token(None)
    result = http_env.cli("login", http_env.url, "--token", http_env.admin_token)
    assert result.exit_code == 0, result.output
    assert f"{http_env.url} is now the default registry for agentpkg commands" in result.output
    assert json.loads((isolated_home / "credentials.json").read_text())["default_registry"] == http_env.url

    result = http_env.cli("token", "create", "--scope", "publish:reach_*", "--description", "after login")
    assert result.exit_code == 0, result.output
    assert f"created on {http_env.url}: apk_" in result.output
    assert "after login" in [t.description for t in http_env.service.list_tokens()]
    assert not (isolated_home / "registry").exists()  # the local embedded registry was never touched


def test_environment_and_option_win_over_the_login_default(http_env, isolated_home, monkeypatch, tmp_path):
    http_env.use_token(None)
    assert http_env.cli("login", http_env.url, "--token", http_env.admin_token).exit_code == 0
    local = tmp_path / "local_registry"
    monkeypatch.setenv("AGENTPKG_REGISTRY", str(local))
    result = http_env.cli("login", http_env.url, "--token", http_env.admin_token)
    assert f"but AGENTPKG_REGISTRY={local} is set and wins over it" in result.output

    result = http_env.cli("publish", http_env.agent())
    assert result.exit_code == 0, result.output
    assert f"published reach_test 1.0.0 to {local}" in result.output
    result = http_env.cli("publish", http_env.agent(version="1.1.0"), "--registry", http_env.url)
    assert result.exit_code == 0, result.output
    assert f"published reach_test 1.1.0 to {http_env.url}" in result.output
    assert [v.version for v in http_env.service.agent("reach_test").versions] == ["1.1.0"]

    result = http_env.cli("install", "reach_test", "--registry", http_env.url, "--json")
    assert json.loads(result.stdout)[0]["version"] == "1.1.0"
    assert json.loads(result.stdout)[0]["registry"] == http_env.url


def test_commands_say_which_registry_they_acted_on(registry_env):
    env = registry_env
    where = env.location
    assert f"to {where}" in env.cli("publish", env.agent()).output
    assert f"(registry: {where})" in env.cli("yank", "reach_test@1.0.0", "--reason", "r").output
    assert f"(registry: {where})" in env.cli("yank", "reach_test@1.0.0", "--undo").output
    assert f"registry: {where}" in env.cli("install", "reach_test").output
    assert f"registry: {where}" in env.cli("info", "reach_test").output
    assert f"from the registry at {where}" in env.cli("gc").output
    created = json.loads(env.cli("token", "create", "--scope", "admin", "--json").output)
    assert created["registry"] == where
    assert f"on {where}" in env.cli("token", "revoke", str(created["id"])).output


@pytest.mark.parametrize("command", REGISTRY_COMMANDS, ids=" ".join)
def test_every_registry_command_takes_the_registry_option(registry_env, command):
    result = registry_env.cli(*command, "--help")
    assert result.exit_code == 0, result.output
    assert "--registry" in result.output and "URL_OR_DIR" in result.output


def test_registry_option_names_a_folder_too(registry_env, tmp_path):
    other = tmp_path / "other_registry"
    result = registry_env.cli("publish", registry_env.agent(), "--registry", str(other))
    assert result.exit_code == 0, result.output
    assert f"to {other}" in result.output and (other / "registry.db").is_file()
    assert "no agents match" not in registry_env.cli("search", "--registry", str(other)).output
    assert "no agents match" in registry_env.cli("search").output


@pytest.mark.parametrize("variable, value, says", [
    ("AGENTPKG_OFFLINE", "maybe", "AGENTPKG_OFFLINE='maybe': Input should be a valid boolean"),
    ("AGENTPKG_DEBUG", "sometimes", "AGENTPKG_DEBUG='sometimes': Input should be a valid boolean"),
    ("AGENTPKG_MAX_ARCHIVE_BYTES", "lots", "AGENTPKG_MAX_ARCHIVE_BYTES='lots': Input should be a valid integer"),
    ("AGENTPKG_MAX_ARCHIVE_BYTES", "-5", "AGENTPKG_MAX_ARCHIVE_BYTES='-5': Input should be greater than or equal"),
    ("AGENTPKG_READ_TIMEOUT_S", "0", "AGENTPKG_READ_TIMEOUT_S='0': Input should be greater than 0"),
    # no number slips through as a non-number: nan, inf, an overflow, a fraction or hex for an integer
    ("AGENTPKG_READ_TIMEOUT_S", "nan", "AGENTPKG_READ_TIMEOUT_S='nan': Input should be a finite number"),
    ("AGENTPKG_DOWNLOAD_DEADLINE_S", "inf", "AGENTPKG_DOWNLOAD_DEADLINE_S='inf': Input should be a finite number"),
    ("AGENTPKG_RETRY_TOTAL_S", "1e400", "AGENTPKG_RETRY_TOTAL_S='1e400': Input should be a finite number"),
    ("AGENTPKG_RETRY_ATTEMPTS", "5.5", "AGENTPKG_RETRY_ATTEMPTS='5.5': Input should be a valid integer"),
    ("AGENTPKG_RETRY_ATTEMPTS", "0x10", "AGENTPKG_RETRY_ATTEMPTS='0x10': Input should be a valid integer"),
    ("AGENTPKG_RETRY_ATTEMPTS", "101", "AGENTPKG_RETRY_ATTEMPTS='101': Input should be less than or equal to 100"),
    ("AGENTPKG_REQUIRE_SIGNED", "yes please", "AGENTPKG_REQUIRE_SIGNED='yes please': Input should be a valid boolean"),
])
def test_a_bad_setting_is_a_config_error_naming_the_variable(monkeypatch, variable, value, says):
    monkeypatch.setenv(variable, value)
    with pytest.raises(ConfigError) as caught:
        get_settings()
    assert caught.value.message.startswith("agentpkg's settings are not valid: ")
    assert says in caught.value.message
    assert "see the Settings table in README.md" in caught.value.hint


def test_a_bad_setting_is_one_paragraph_from_the_console_script(isolated_home):
    env = {**os.environ, "AGENTPKG_HOME": str(isolated_home), "AGENTPKG_OFFLINE": "maybe"}
    done = subprocess.run([sys.executable, "-c", "from agentpkg.client.cli.app import main; main()", "install", "x"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert "error: agentpkg's settings are not valid: AGENTPKG_OFFLINE='maybe'" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize("content, says", [
    ("{not json", "the credentials file is corrupt (Expecting property name"),
    ('{"tokens": ["apk_x"]}', "the credentials file is corrupt (Input should be a valid dictionary"),
    ('{"tokens": {}, "default_registry": 5}', "the credentials file is corrupt (Input should be a valid string"),
    ('{"tokns": {}}', "the credentials file is corrupt (Extra inputs are not permitted"),
])
def test_a_corrupt_credentials_file_is_a_clear_error(isolated_home, content, says):
    isolated_home.mkdir(parents=True, exist_ok=True)
    (isolated_home / "credentials.json").write_text(content)
    (isolated_home / "credentials.json").chmod(0o600)  # as `login` writes it: the content is what is tested
    with pytest.raises(ConfigError) as caught:
        open_registry()
    assert caught.value.message.startswith(f"{isolated_home / 'credentials.json'}: {says}")
    assert "delete it and run `agentpkg login URL` again" in caught.value.hint


def test_runtime_lock_resolves_from_the_registry_option(tmp_path, monkeypatch):
    from agentpkg.runtime.cli.app import _register
    from agentpkg.runtime.cli.app import app as runtime_app
    from tests.factory import high_manifest_dict, write_high_agent
    from tests.registry_fixtures import RUNNER
    from tests.test_runtime_checks import stack, write_stack

    _register()
    elsewhere = tmp_path / "team_registry"
    with open_registry(registry=str(elsewhere)) as registry:
        registry.publish(write_high_agent(tmp_path / "high", high_manifest_dict(version="1.0.0")))
    path = write_stack(tmp_path, stack())
    result = RUNNER.invoke(runtime_app, ["lock", str(path)])
    assert "high_test" in str(result.exception)  # the default (local) registry does not have it
    result = RUNNER.invoke(runtime_app, ["lock", str(path), "--registry", str(elsewhere)])
    assert result.exit_code == 0, result.output
    assert "high: high_test 1.0.0" in result.output

"""Hostile client-side files and command lines: modes that let others in, values that would become TOML.

- The trust file, the pinned registry keys and the saved tokens decide whose signatures, which
  registry and which identity count: a copy others can change (or, for the tokens, read) is
  refused, with the `chmod 600` that fixes it; what agentpkg writes passes.
- `agentpkg init` writes every value with a TOML writer: a name, environment id, robot, joint or
  port name holding a newline, a quote, a backslash or another control character never becomes a
  TOML key of its own, and a bad name is refused as a name before anything is written.
"""
from __future__ import annotations

import os
import stat
import tomllib

import pytest
from typer.testing import CliRunner

from agentpkg.client.certificates import pins_file, read_pins
from agentpkg.client.cli.app import _register, app
from agentpkg.client.credentials import save_token, token_for
from agentpkg.client.export.scaffold import toml_comment, toml_text
from agentpkg.client.settings import get_settings
from agentpkg.client.trust import load_trust, trust_key
from agentpkg.manifests import signatures as sig
from agentpkg.manifests.errors import ConfigError
from tests.hostile import refused

_register()
runner = CliRunner()


# 1. Files whose mode protects them ---------------------------------------------------------------

def test_a_trust_file_others_can_write_is_refused_with_the_chmod_that_fixes_it(tmp_path):
    path = tmp_path / "trusted-keys.toml"
    trust_key(path, sig.generate_keypair()[1], ["low_*"])
    assert stat.S_IMODE(path.stat().st_mode) == 0o600  # as agentpkg writes it
    assert load_trust(path).keys
    path.chmod(0o666)
    error = refused(lambda: load_trust(path), ConfigError,
                    rf"the trust file {path} can be written by others \(mode 666\); refused")
    assert f"Run `chmod 600 {path}`" in str(error) and "agentpkg key list" in str(error)
    path.chmod(0o620)  # group-writable is others too
    refused(lambda: load_trust(path), ConfigError, r"can be written by others \(mode 620\)")
    path.chmod(0o644)  # public keys: reading it is fine, only changing it is not
    assert load_trust(path).keys


def test_the_trust_file_is_refused_through_the_cli_too(tmp_path, monkeypatch):
    path = tmp_path / "trusted-keys.toml"
    monkeypatch.setenv("AGENTPKG_TRUSTED_KEYS", str(path))
    trust_key(path, sig.generate_keypair()[1], ["*"])
    path.chmod(0o666)
    result = runner.invoke(app, ["key", "list"])
    assert result.exit_code == 1
    assert f"chmod 600 {path}" in str(result.exception) and "can be written by others" in str(result.exception)


def test_saved_tokens_others_can_read_are_refused(isolated_home):
    settings = get_settings()
    path = save_token(settings, "https://registry.example", "apk_secret")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert token_for(settings, "https://registry.example") == "apk_secret"
    for mode in (0o644, 0o666, 0o640):
        path.chmod(mode)
        error = refused(lambda: token_for(settings, "https://registry.example"), ConfigError,
                        rf"the credentials file {path} can be read or written by others \(mode {mode:o}\); refused")
        assert f"Run `chmod 600 {path}`" in str(error) and "agentpkg login URL" in str(error)


def test_pinned_registry_keys_others_can_write_are_refused(isolated_home):
    path = pins_file(get_settings())
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'[registries]\n"https://registry.example" = "{sig.generate_keypair()[1]}"\n')
    os.chmod(path, 0o600)
    assert read_pins(path)
    os.chmod(path, 0o666)
    error = refused(lambda: read_pins(path), ConfigError,
                    rf"the registry key pins {path} can be written by others \(mode 666\); refused")
    assert f"chmod 600 {path}" in str(error)


# 2. Values written into agent.toml ---------------------------------------------------------------

INJECTIONS = ['x"\nlicense = "MIT', 'x\\', "x\n[extra]\ny = 1", 'x"\ttags = ["evil"] #', "x\x1b[2J", "x\x00y",
              "x\u2028tags = []", "x\x7f"]


@pytest.mark.parametrize("name", INJECTIONS)
def test_init_refuses_a_name_that_is_no_name_and_writes_nothing(tmp_path, name):
    out = tmp_path / "agent"
    result = runner.invoke(app, ["init", str(out), "--env", "Pendulum-v1", "--name", name])
    assert result.exit_code == 1
    message = str(result.exception)
    assert message.startswith("--name: '") and "is not a valid agent name" in message
    assert "Names are 1 to 64 lowercase letters" in message
    assert "\n" not in message.split("\n")[0][len("--name: "):]  # the name is shown escaped, on one line
    assert not out.exists()


@pytest.mark.parametrize("option, value, problem", [
    ("--robot", 'ur5e"\ntags = ["evil"]', "embodiment.robot"),
    ("--joints", 'a"\n[extra]\nb = "', "embodiment.joints"),
    ("--env", 'Foo-v0"\ntags = ["evil"]\n#', "environment"),
    ("--observation", 'po"s\n#=box:3', "ports"),
])
def test_init_values_with_quotes_and_newlines_stay_values(tmp_path, option, value, problem):
    out = tmp_path / "agent"
    args = ["init", str(out), "--observation", "box:3", "--action", "box:1", "--env", "Foo-v0"]
    if option == "--robot":
        args += ["--robot", value, "--joints", "a,b"]
    elif option == "--joints":
        args += ["--robot", "ur5e", "--joints", value]
    elif option == "--env":
        args[args.index("Foo-v0")] = value
    else:
        args[args.index("box:3")] = value
    result = runner.invoke(app, args)
    assert result.exit_code == 1
    message = str(result.exception)
    # refused as a value (by the option's own check or the manifest's), never as TOML it broke
    assert (problem in message or message.startswith(option)) and "not valid TOML" not in message
    assert "unknown field" not in message
    assert not out.exists()


def test_every_control_character_and_quote_in_a_value_or_comment_reads_back_as_written():
    hostile = "".join(chr(c) for c in range(32)) + '\x7f"\\\'\u2028\u2029\x85 ]\n[extra]\nkey = 1 # end'
    data = {"name": "x", "description": hostile, "tags": [hostile, "b"], "rate": {"hz": 10.0, hostile: hostile}}
    comments = {("description",): hostile, ("rate",): hostile, ("rate", "hz"): hostile}
    text = toml_text(data, comments, [hostile, "second line"])
    assert tomllib.loads(text) == data
    assert "\n" not in toml_comment(hostile) and "\x7f" not in toml_comment(hostile)
    assert toml_comment("a\nb") == "# a\\u000ab"


def test_the_written_text_is_exactly_the_data(tmp_path):
    out = tmp_path / "agent"
    result = runner.invoke(app, ["init", str(out), "--observation", "box:3", "--action", "box:1", "--env",
                                 "Foo-v0", "--robot", "ur5e", "--joints", "a,b"])
    assert result.exit_code == 0, result.output
    data = tomllib.loads((out / "agent.toml").read_text())
    assert data["embodiment"] == {"robot": "ur5e", "joints": ["a", "b"], "dof": 2}
    assert "extra" not in data and data["name"] == "agent"


# ---- the store's install markers -----------------------------------------------------------------

def _marker_of(tmp_path, **change):
    import json

    from agentpkg.client import store
    from agentpkg.client.package import read_folder
    from agentpkg.client.settings import Settings
    from tests.factory import write_agent

    settings = Settings(home=tmp_path / "home")
    files = dict(read_folder(write_agent(tmp_path / "agent")).files)
    found = store.install_files("reach_test", "1.0.0", "a" * 64, files, settings, yanked=True, yank_reason="old")
    marker = found.path / store.MARKER
    marker.write_text(json.dumps({**json.loads(marker.read_text()), **change}))
    return store.installed("reach_test", "1.0.0", settings)


def test_a_marker_is_read_with_any_yank_reason_the_wire_allows(tmp_path):
    found = _marker_of(tmp_path, yank_reason="r" * 2000)  # the wire's Text holds up to 64 Ki characters
    assert found is not None and found.yanked and found.yank_reason == "r" * 2000


@pytest.mark.parametrize("change", [{"sha256": "A" * 64}, {"sha256": "a" * 64 + "\n"}, {"yanked": "yes"},
                                    {"yank_reason": 5}, {"name": "other"}, {"signatures": "none"}])
def test_a_marker_that_does_not_hold_counts_as_no_install(tmp_path, change):
    assert _marker_of(tmp_path, **change) is None

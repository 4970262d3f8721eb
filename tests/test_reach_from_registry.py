"""`runtime reach --low NAME` resolves and installs a published agent from the registry, as `runtime run`
resolves a stack's agents (the same registry choice and the registry's own messages), through the real
CLI and the embedded registry of the test's AGENTPKG_HOME."""
from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.client.store import list_installed
from agentpkg.manifests.errors import ConfigError, NotFound
from agentpkg.runtime.cli.app import _register, app

ROOT = Path(__file__).resolve().parent.parent
XARM6 = ROOT / "agents" / "low_reach_xarm6"
_register()
runner = CliRunner()


def reach(*args: str):
    return runner.invoke(app, ["reach", "--robot", "xarm6", "--episodes", "1", *args])


def test_reach_installs_a_published_agent_by_name_that_was_never_installed():
    with open_registry() as registry:
        published = registry.publish(XARM6)
    assert list_installed() == []
    result = reach("--low", "low_reach_xarm6")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["low"] == f"low_reach_xarm6@{published.version}"
    assert [(a.name, a.version) for a in list_installed()] == [("low_reach_xarm6", published.version)]


def test_reach_takes_a_requirement_and_the_registry_option_like_run(tmp_path):
    elsewhere = tmp_path / "team-registry"
    with open_registry(registry=str(elsewhere)) as registry:
        published = registry.publish(XARM6)
    result = reach("--low", "low_reach_xarm6@^1", "--registry", str(elsewhere))
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["low"] == f"low_reach_xarm6@{published.version}"
    default = reach("--low", "low_reach_xarm6")  # the default registry has none
    assert isinstance(default.exception, NotFound)


def test_reach_says_what_the_registry_says_prefixed_with_the_option():
    with open_registry() as registry:
        published = registry.publish(XARM6)
    unknown = reach("--low", "low_reach_nothing")
    assert unknown.exit_code == 1 and isinstance(unknown.exception, NotFound)
    assert str(unknown.exception) == ("--low 'low_reach_nothing': no agent named 'low_reach_nothing' in the registry "
                                      "(did you mean 'low_reach_xarm6'?)\n`agentpkg search` lists the agents there are.")
    version = reach("--low", "low_reach_xarm6@9.0.0")
    assert str(version.exception).startswith(f"--low 'low_reach_xarm6@9.0.0': no version of low_reach_xarm6 matches "
                                             f"'9.0.0' (published: {published.version})")


def test_reach_names_a_missing_folder_as_a_folder_not_as_an_agent_name():
    result = reach("--low", "./low_reach_gen3")
    assert result.exit_code == 1 and isinstance(result.exception, ConfigError)
    assert str(result.exception) == ("--low './low_reach_gen3': no such agent folder or .agent archive\n"
                                     "Give an agent folder, an .agent archive, an agent name from the registry "
                                     "(`agentpkg search`), or 'ik'.")

"""Hostile and broken composites: stack files whose `[package]` / `[[expose]]` tables are wrong or
oversized, an installed composite changed on disk, names that grow past the limit once expanded,
and nesting deeper than the runtime follows. Each is refused with its place and a way out, quickly."""
from __future__ import annotations

import pytest

from agentpkg.client import store
from agentpkg.manifests.errors import AgentpkgError, StackError
from agentpkg.manifests.stack import load_stack
from agentpkg.runtime import session
from tests.composites import GRID_SKILL, OUTER, agentpkg, nesting, publish_stack, skill, write_stack
from tests.hostile import refused


def _stack_refusal(tmp_path, data: dict, match: str) -> None:
    path = write_stack(tmp_path / "hostile.toml", data)
    refused(lambda: load_stack(path), StackError, match)


@pytest.mark.parametrize("change, match", [
    ({"expose": [{"name": f"p{i}", "to": ["high.occupancy"]} for i in range(10_000)]},
     r"10,000 exposed ports, over the limit of 64 a stack may have"),
    ({"expose": [{"name": "occupancy", "to": [f"high.p{i}" for i in range(5_000)]}]},
     r"expose\[0\] \(occupancy\)\.to: .*5,000 inner ports, over the limit of 64 an exposed input may feed"),
    ({"expose": [{"name": "occupancy", "to": []}]}, r"expose\[0\] \(occupancy\)\.to: List should have at least 1 item"),
    ({"expose": [{"name": "occupancy", "to": ["high.occupancy"], "from": "high.action"}]},
     r"expose 'occupancy': give exactly one of to = \[\"node.port\", ...\]"),
    ({"expose": [{"name": "../etc", "to": ["high.occupancy"]}]}, r"expose\[0\] \(\.\./etc\)\.name: '\.\./etc' is not a valid identifier"),
    ({"expose": [{"name": "occupancy", "to": ["high"]}]}, r"'high' must be 'node.port'"),
    ({"expose": [{"name": "occupancy", "to": ["world.occupancy"]}]}, r"'world.occupancy' is the world's"),
    ({"expose": [{"name": "a", "to": ["high.occupancy"]}, {"name": "a", "from": "high.action"}]},
     r"the name 'a' is exposed twice"),
    ({"package": {"name": "grid_skill", "version": "1.0", "license": "MIT"}}, r"package\.version"),
    ({"package": {"name": "Grid Skill!", "version": "1.0.0"}}, r"package\.name"),
    ({"package": {"name": "grid_skill", "version": "1.0.0", "description": "x" * 100_000}},
     r"package\.description"),
    ({"package": {"name": "grid_skill", "version": "1.0.0", "extra": 1}},
     r"package: unknown field 'extra'; allowed: authors, description, license, name, version"),
])
def test_a_hostile_package_or_expose_table_is_refused_naming_the_field(tmp_path, change, match):
    _stack_refusal(tmp_path, skill(**change), match)


def test_an_installed_composite_changed_on_disk_is_refused_before_anything_runs(published_high, tmp_path):
    assert publish_stack(tmp_path, GRID_SKILL).exit_code == 0
    assert agentpkg("install", "grid_skill").exit_code == 0
    [installed] = [a for a in store.list_installed() if a.name == "grid_skill"]
    stack_file = installed.path / "stack.toml"
    stack_file.write_text(stack_file.read_text().replace("high_test@^1", "evil@^1"))
    outer = write_stack(tmp_path / "outer.toml", OUTER)
    refused(lambda: session.load(outer), AgentpkgError, r"is not the stack file the manifest describes")
    stack_file.unlink()
    stack_file.symlink_to("/etc/passwd")
    refused(lambda: session.load(outer), AgentpkgError, r"lacks stack.toml \(or it is not a plain file\)")


def test_expanded_names_past_the_limit_and_nesting_past_the_depth_are_refused(published_high, tmp_path):
    assert publish_stack(tmp_path, GRID_SKILL).exit_code == 0
    long_name = "n" * 60
    data = {**OUTER, "nodes": {long_name: {"agent": "grid_skill@^1"}},
            "wires": [{"from": "world.occupancy", "to": f"{long_name}.occupancy"},
                      {"from": f"{long_name}.action", "to": "world.action"}]}
    refused(lambda: session.load(write_stack(tmp_path / "long.toml", data)), StackError,
            r"expanded node name .* Give the composite node a shorter name")
    inner, refusal = "grid_skill", None
    for depth in range(1, 12):
        wrapper = f"wrap_{depth}"
        result = publish_stack(tmp_path, nesting(wrapper, inner))
        if result.exit_code != 0:
            refusal = result.output
            break
        inner = wrapper
    assert refusal is not None and "composites nested more than 8 deep" in refusal, refusal
    assert "Traceback" not in refusal


def test_a_stack_file_given_where_an_agent_package_goes_says_what_to_do_with_it(tmp_path):
    path = write_stack(tmp_path / "skill.toml", GRID_SKILL)
    for verb in ("verify", "pack", "info"):
        result = agentpkg(verb, path)
        assert result.exit_code == 1 and "a TOML file, not an agent folder or .agent archive" in result.output
        assert f"agentpkg publish {path}" in result.output
    manifest = tmp_path / "agent" / "agent.toml"
    manifest.parent.mkdir()
    manifest.write_text("name = 'x'\n")
    assert f"Give the folder: {manifest.parent}." in agentpkg("verify", manifest).output


def test_a_composite_in_the_store_is_not_loaded_as_an_agent(published_high, tmp_path):
    import agentpkg as api
    from agentpkg.manifests.errors import NotFound

    assert publish_stack(tmp_path, GRID_SKILL).exit_code == 0
    assert agentpkg("install", "grid_skill").exit_code == 0
    refused(lambda: api.load("grid_skill"), NotFound,
            r"(?s)grid_skill 1.0.0 is installed as a package of kind 'stack' .*Run it with `runtime run grid_skill@1.0.0`")
    assert api.load("high_test").ports  # what it pins loads by name

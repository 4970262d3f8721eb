"""Composite stacks for the tests: a grid-world skill around `tests.factory`'s high_test agent, the
stacks that embed it, and helpers to publish and install them through the real CLI."""
from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import tomli_w
from typer.testing import CliRunner

from agentpkg.client.cli.app import _register, app
from agentpkg.manifests.errors import AgentpkgError

_register()
runner = CliRunner()

# A composite: the grid world's high level as one skill, its observation in and its action out.
GRID_SKILL = {
    "name": "grid_skill",
    "package": {"name": "grid_skill", "version": "1.0.0", "description": "the grid high level as a skill",
                "license": "MIT"},
    "world": {"kind": "grid", "physics_hz": 1.0},
    "nodes": {"high": {"agent": "high_test@^1", "trigger": "world.step_done"}},
    "wires": [{"from": "world.occupancy", "to": "high.occupancy"}, {"from": "high.action", "to": "world.action"}],
    "expose": [{"name": "occupancy", "to": ["high.occupancy"]}, {"name": "action", "from": "high.action"}],
}

# A stack that embeds it as its node `skill`.
OUTER = {
    "name": "outer",
    "world": {"kind": "grid", "physics_hz": 1.0},
    "nodes": {"skill": {"agent": "grid_skill@^1"}},
    "wires": [{"from": "world.occupancy", "to": "skill.occupancy"}, {"from": "skill.action", "to": "world.action"}],
}


def skill(name: str = "grid_skill", version: str = "1.0.0", **changes) -> dict:
    """GRID_SKILL under another name or version, with top-level fields replaced."""
    data = copy.deepcopy(GRID_SKILL)
    data["name"] = name
    data["package"].update(name=name, version=version)
    data.update(changes)
    return data


def nesting(name: str, inner: str, version: str = "1.0.0") -> dict:
    """A composite whose one node is the composite `inner`, exposing the same two ports."""
    return {
        "name": name,
        "package": {"name": name, "version": version, "description": f"{inner}, wrapped", "license": "MIT"},
        "world": {"kind": "grid", "physics_hz": 1.0},
        "nodes": {"inner": {"agent": f"{inner}@^1"}},
        "wires": [{"from": "world.occupancy", "to": "inner.occupancy"},
                  {"from": "inner.action", "to": "world.action"}],
        "expose": [{"name": "occupancy", "to": ["inner.occupancy"]}, {"name": "action", "from": "inner.action"}],
    }


def write_stack(path: Path, data: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(data))
    return path


@dataclass
class Ran:
    exit_code: int
    output: str  # what was printed, then a refusal as the CLI shows it (message, problems, hint)


def agentpkg(*args: str) -> Ran:
    """The real `agentpkg` CLI (typer's runner, in this process)."""
    result = runner.invoke(app, [str(a) for a in args])
    error = result.exception
    if isinstance(error, AgentpkgError):
        return Ran(1, f"{result.output}error: {error}\n{error.hint or ''}")
    if error is not None and not isinstance(error, SystemExit):
        raise error
    return Ran(result.exit_code, result.output)


def publish_stack(folder: Path, data: dict):
    return agentpkg("publish", write_stack(folder / f"{data['name']}-{data['package']['version']}.toml", data))

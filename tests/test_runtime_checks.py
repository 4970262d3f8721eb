"""`runtime check`: each check, on a broken stack, with the message a user sees."""
from __future__ import annotations

from pathlib import Path

import pytest
import tomli_w
from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import InterfaceMismatch, StackError
from agentpkg.runtime import session
from agentpkg.runtime.cli.app import _register, app
from tests.factory import GRID_STACK, high_manifest_dict, manifest_dict, write_agent, write_high_agent

_register()
runner = CliRunner()



def write_stack(tmp_path: Path, data: dict, name: str = "stack.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data))
    return path


def problems(path: Path) -> str:
    with pytest.raises(InterfaceMismatch) as caught:
        session.check(session.load(path))
    return str(caught.value)


def stack(**changes) -> dict:
    import copy

    data = copy.deepcopy(GRID_STACK)
    data.update(changes)
    return data


def test_a_sound_stack_checks_ok(published_high):
    result = runner.invoke(app, ["check", str(write_stack(published_high, stack()))])
    assert result.exit_code == 0, result.output
    assert "ok grid_test" in result.output and "high_test 1.0.0" in result.output


def test_unwired_input_is_named(published_high):
    path = write_stack(published_high, stack(wires=[{"from": "high.action", "to": "world.action"}]))
    assert "high.occupancy (occupancy_grid [3x3x3x3] float32 1 @ grid) is not wired" in problems(path)


def test_input_wired_twice_is_refused(published_high):
    wires = GRID_STACK["wires"] + [{"from": "world.step_done", "to": "high.occupancy"}]
    text = problems(write_stack(published_high, stack(wires=wires)))
    assert "high.occupancy is wired 2 times (from world.occupancy, world.step_done)" in text
    # and the second wire's types differ too: every problem is listed
    assert "type differs: occupancy_grid vs flag" in text


def test_unknown_port_suggests_the_closest(published_high):
    wires = [{"from": "world.ocupancy", "to": "high.occupancy"}, GRID_STACK["wires"][1]]
    assert "world has no output port 'ocupancy' (did you mean 'occupancy'?)" in problems(write_stack(published_high, stack(wires=wires)))


def test_unknown_node_in_a_wire_is_a_stack_error(published_high):
    wires = [{"from": "wrold.occupancy", "to": "high.occupancy"}, GRID_STACK["wires"][1]]
    with pytest.raises(StackError, match=r"no node named 'wrold' \(did you mean 'world'\?\)"):
        session.load(write_stack(published_high, stack(wires=wires)))


def test_port_difference_names_both_ends(tmp_path):
    data = high_manifest_dict()
    data["ports"][0]["frame"] = "table"
    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "high_test", data))
    text = problems(write_stack(tmp_path, stack()))
    assert ("high.occupancy (occupancy_grid [3x3x3x3] float32 1 @ table) <- world.occupancy "
            "(occupancy_grid [3x3x3x3] float32 1 @ grid): frame differs: table vs grid") in text


def test_rate_must_match_the_agents_trained_rate(tmp_path):
    data = high_manifest_dict(rate={"hz": 2.0, "tolerance": 0.1, "mode": "periodic"})
    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "high_test", data))
    nodes = {"high": {"agent": "high_test@^1", "rate_hz": 1.0}}
    text = problems(write_stack(tmp_path, stack(world={"kind": "grid", "physics_hz": 10.0}, nodes=nodes)))
    assert "high: rate_hz = 1 but high_test 1.0.0 was trained at 2 Hz (± 10%): set rate_hz = 2" in text


def test_physics_rate_must_be_a_whole_multiple(published_high):
    nodes = {"high": {"agent": "high_test@^1", "trigger": "world.step_done"},
             "extra": {"logic": "planner", "rate_hz": 7.0}}
    wires = GRID_STACK["wires"] + [{"from": "world.occupancy", "to": "extra.occupancy"}]
    text = problems(write_stack(published_high, stack(world={"kind": "grid", "physics_hz": 240.0}, nodes=nodes, wires=wires)))
    assert "extra: rate_hz = 7 does not divide the physics rate 240 Hz" in text


def test_trigger_must_be_a_flag(published_high):
    nodes = {"high": {"agent": "high_test@^1", "trigger": "world.occupancy"}}
    assert "world.occupancy is a occupancy_grid, not a flag" in problems(write_stack(published_high, stack(nodes=nodes)))


def test_robot_bound_agent_needs_that_robot(tmp_path):
    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "high_test"))
        registry.publish(write_agent(tmp_path / "reach_test", manifest_dict()))
    nodes = {"high": {"agent": "high_test@^1", "trigger": "world.step_done"},
             "low": {"agent": "reach_test@^1", "rate_hz": 1.0}}
    text = problems(write_stack(tmp_path, stack(nodes=nodes)))
    assert "low (reach_test 1.0.0) drives a toy, but the world 'grid' has no robot" in text


def test_changed_installed_file_is_caught(published_high):
    path = write_stack(published_high, stack())
    loaded = session.load(path)
    readme = loaded.agents["high"].path / "README.md"
    readme.write_text("changed after install")
    text = problems(path)
    assert "installed files do not match the archive sha256" in text and "agentpkg install high_test@1.0.0" in text


def test_unknown_logic_node_suggests(published_high):
    nodes = {"high": {"logic": "planer", "trigger": "world.step_done"}}
    with pytest.raises(StackError, match=r"no logic node named 'planer' \(did you mean 'planner'\?\)"):
        session.load(write_stack(published_high, stack(nodes=nodes)))


def test_check_cli_prints_every_problem_and_exits_1(published_high):
    import subprocess
    import sys

    path = write_stack(published_high, stack(wires=[{"from": "high.action", "to": "world.action"}]))
    proc = subprocess.run([sys.executable, "-c", "from agentpkg.runtime.cli.app import main; main()", "check", str(path)],
                          capture_output=True, text=True)
    assert proc.returncode == 1
    assert "is not wired" in proc.stderr and "Traceback" not in proc.stderr

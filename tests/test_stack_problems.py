"""Every problem at once, across stages: stack file, agent resolution, node construction, checks.

Each test breaks a stack in several places at once (in different stages) and checks that one
refusal names every one of them, with the file, node and field, and nothing that is only a
consequence of another (a node that could not be built is not also "not wired").
"""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest
import tomli_w
from typer.testing import CliRunner

from agentpkg.manifests.errors import NotFound, StackError
from agentpkg.runtime import session
from agentpkg.runtime.cli.app import _register, app
from tests.factory import GRID_STACK as GRID

_register()
runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent


def write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "stack.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def refusal(path: Path) -> str:
    with pytest.raises(StackError) as caught:
        session.load(path)
    return str(caught.value)


def panda_ik() -> dict:
    data = tomllib.loads((ROOT / "examples" / "panda_ik_stack.toml").read_text())
    data["nodes"]["high"]["agent"] = "high_test@^1"
    return data


def test_robot_port_and_parameter_typos_are_all_reported(published_high):
    data = panda_ik()
    data["world"]["robot"] = "pandaa"
    high_wire = next(w for w in data["wires"] if w["to"] == "high.occupancy")
    high_wire["to"] = "high.ocupancy"
    data["nodes"]["middle"]["params"]["reach_tolerence_m"] = 0.01
    path = write(published_high, data)
    text = refusal(path)
    assert text.startswith(f"{path}: ")
    assert "world: Unknown robot 'pandaa' (did you mean 'panda'?)" in text
    assert "middle.params.reach_tolerence_m: unknown parameter (did you mean 'reach_tolerance_m'?)" in text
    assert "high has no input port 'ocupancy' (did you mean 'occupancy'?)" in text
    # the unknown robot fails the world and every robot-bound node: said once, not once per node,
    # and nothing is said about those nodes' wires (they were not built)
    assert text.count("Unknown robot") == 1
    assert "perception has no" not in text and "perception." not in text.replace("perception.occupancy ->", "")
    assert "low." not in text and "world.joint" not in text


def test_two_missing_agents_are_both_named(published_high):
    data = copy.deepcopy(GRID)
    data["nodes"]["high"]["agent"] = "high_tset@^1"
    data["nodes"]["other"] = {"agent": "nothing_here@^2", "rate_hz": 1.0}
    text = refusal(write(published_high, data))
    assert "nodes.high.agent (high_tset@^1): no agent named 'high_tset' in the registry" in text
    assert "nodes.other.agent (nothing_here@^2): no agent named 'nothing_here' in the registry" in text
    # inputs of nodes that could not be resolved are not reported as unwired
    assert "not wired" not in text


def test_one_missing_agent_stays_not_found(published_high):
    data = copy.deepcopy(GRID)
    data["nodes"]["high"]["agent"] = "high_tset@^1"
    with pytest.raises(NotFound, match="no agent named 'high_tset'"):
        session.load(write(published_high, data))


def test_stack_file_problems_come_with_the_other_stages(published_high):
    data = copy.deepcopy(GRID)
    data["nodes"]["bad"] = {"logic": "planner", "rate": 1.0}          # stack file: unknown field
    data["nodes"]["slow"] = {"logic": "planer", "rate_hz": 1.0}       # construction: unknown logic node
    data["nodes"]["lost"] = {"agent": "lost_agent@^1", "rate_hz": 1.0}  # resolution
    data["wires"].append({"from": "wrold.occupancy", "to": "slow.occupancy"})  # stack file: node name
    data["wires"].append({"from": "world.occupancy", "to": "high.ocupancy"})   # wiring: port name
    path = write(published_high, data)
    text = refusal(path)
    assert str(path) in text.splitlines()[0]
    for expected in (
        "nodes.bad: unknown field 'rate' (did you mean 'rate_hz'?)",
        "wires[2].from: no node named 'wrold' (did you mean 'world'?)",
        "nodes.lost.agent (lost_agent@^1): no agent named 'lost_agent'",
        "nodes.slow.logic: no logic node named 'planer' (did you mean 'planner'?)",
        "wires[3] (world.occupancy -> high.ocupancy): high has no input port 'ocupancy' (did you mean 'occupancy'?)",
    ):
        assert expected in text, f"{expected!r} missing from:\n{text}"


def test_an_unknown_top_level_key_does_not_hide_the_rest(published_high):
    data = copy.deepcopy(GRID)
    data["wirez"] = []
    data["nodes"]["high"]["rate_hz"] = -1.0
    data["wires"][0]["to"] = "hihg.occupancy"
    text = refusal(write(published_high, data))
    assert "unknown field 'wirez' (did you mean 'wires'?)" in text
    assert "nodes.high.rate_hz: " in text
    assert "wires[0].to: no node named 'hihg' (did you mean 'high'?)" in text


def test_a_broken_world_section_still_reports_node_problems(published_high):
    data = copy.deepcopy(GRID)
    data["world"] = {"kind": "gird", "physics_hz": 1.0}
    data["nodes"]["high"]["agent"] = "high_tset@^1"
    data["nodes"]["x"] = {"agent": "x_missing@^1", "rate_hz": 1.0}
    text = refusal(write(published_high, data))
    assert "world.kind: no world named 'gird' (did you mean 'grid'?); known: grid, pybullet" in text
    assert "no agent named 'high_tset'" in text and "no agent named 'x_missing'" in text


def test_runtime_check_prints_every_stage_and_exits_1(published_high):
    data = copy.deepcopy(GRID)
    data["nodes"]["high"]["agent"] = "high_tset@^1"
    data["nodes"]["p"] = {"logic": "planner", "rate_hz": 1.0, "params": {}, "hots": "x"}
    path = write(published_high, data)
    result = runner.invoke(app, ["check", str(path)])
    assert result.exit_code == 1
    text = str(result.exception)
    assert "nodes.p: unknown field 'hots' (did you mean 'host'?)" in text and "no agent named 'high_tset'" in text


def test_a_sound_stack_still_loads_and_checks(published_high):
    loaded = session.load(write(published_high, copy.deepcopy(GRID)))
    session.check(loaded)
    assert set(loaded.built.nodes) == {"high"}


def test_runtime_lock_names_every_missing_agent(published_high):
    data = copy.deepcopy(GRID)
    data["nodes"]["high"]["agent"] = "high_tset@^1"
    data["nodes"]["other"] = {"agent": "nothing_here@^2", "rate_hz": 1.0}
    path = write(published_high, data)
    result = runner.invoke(app, ["lock", str(path)])
    assert result.exit_code == 1 and isinstance(result.exception, StackError)
    text = str(result.exception)
    assert "no agent named 'high_tset'" in text and "no agent named 'nothing_here'" in text
    assert not path.with_suffix(".lock").exists()


def test_a_vanishingly_small_rate_is_refused_not_a_crash(published_high):
    """1e-308 Hz is positive, but physics / rate overflows to infinity (found by the property test): rates start at 0.001 Hz."""
    data = copy.deepcopy(GRID)
    data["world"]["physics_hz"] = 2.0
    data["nodes"]["extra"] = {"logic": "planner", "rate_hz": 1e-308}
    data["wires"].append({"from": "world.occupancy", "to": "extra.occupancy"})
    with pytest.raises(StackError) as caught:
        session.check(session.load(write(published_high, data)))
    assert "nodes.extra.rate_hz: Input should be greater than or equal to 0.001" in str(caught.value)

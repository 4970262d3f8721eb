"""Problems are data: validators and checks return `Problem`s whose `where` names the place as
structure (node, field, port, file), and whose text is the line a user reads."""
from __future__ import annotations

import copy
import json
import pickle
from pathlib import Path

import pytest
import tomli_w

from agentpkg.manifests.errors import InterfaceMismatch, StackError
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.stack import StackFile, load_stack
from agentpkg.runtime import session
from tests.factory import GRID_STACK


def write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "stack.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def refused(path: Path, kind=StackError):
    with pytest.raises(kind) as caught:
        session.check(session.load(path))
    return caught.value


def test_a_problem_is_its_line_and_keeps_its_parts():
    where = Where(node="high", field=("nodes", "high", "rate_hz"), label="high")
    problem = Problem(where, "rate_hz = 3 but high_test 1.0.0 was trained at 1 Hz", "Set rate_hz = 1.")
    assert str(problem) == "high: rate_hz = 3 but high_test 1.0.0 was trained at 1 Hz Set rate_hz = 1."
    assert problem.where.node == "high" and problem.hint == "Set rate_hz = 1."
    assert Problem(Where(node="high"), "high.occupancy is not wired") == "high.occupancy is not wired"
    with pytest.raises(AttributeError, match="immutable"):
        problem.message = "other"  # type: ignore[misc]
    again = pickle.loads(pickle.dumps(problem))
    assert again == problem and again.where == where and again.message == problem.message


def test_an_error_keeps_problems_and_sends_their_lines():
    problem = Problem(Where(node="high", label="nodes.high"), "no agent")
    error = StackError("stack.toml: 2 problems:", problems=[problem, "a plain line"])
    assert error.problems[0] is problem and error.problems[1].where == Where()
    wire = error.to_dict()["problems"]
    assert wire == ["nodes.high: no agent", "a plain line"] and all(type(p) is str for p in wire)
    assert json.loads(json.dumps(error.to_dict()))["problems"] == wire
    assert str(error) == "stack.toml: 2 problems:\n  - nodes.high: no agent\n  - a plain line"


def test_a_field_problem_names_its_field_and_node(tmp_path):
    data = copy.deepcopy(GRID_STACK)
    data["nodes"]["high"]["rate_hz"] = -1.0
    error = refused(write(tmp_path, data))
    (problem,) = [p for p in error.problems if p.where.field == ("nodes", "high", "rate_hz")]
    assert problem.where.node == "high" and problem.startswith("nodes.high.rate_hz: ")


def test_the_stack_cross_check_gives_one_problem_per_bad_name(tmp_path):
    data = copy.deepcopy(GRID_STACK)
    data["wires"][0]["from"] = "wrold.occupancy"
    data["wires"][1]["to"] = "wordl.action"
    data["nodes"]["high"]["trigger"] = "hihg.step_done"
    with pytest.raises(Exception) as caught:
        StackFile.model_validate(data)
    from agentpkg.manifests.base import format_validation_error

    problems = format_validation_error(caught.value, data, file="stack.toml")
    assert [p.where.field for p in problems] == [("wires", 0, "from"), ("wires", 1, "to"),
                                                ("nodes", "high", "trigger")]
    assert problems[2].where.node == "high"
    assert [str(p) for p in problems] == [
        "wires[0].from: no node named 'wrold' (did you mean 'world'?)",
        "wires[1].to: no node named 'wordl' (did you mean 'world'?)",
        "nodes.high.trigger: no node named 'hihg' (did you mean 'high'?)",
    ]
    # and the stack file's refusal counts them as three, each on its own line
    with pytest.raises(StackError) as refusal:
        load_stack(write(tmp_path, data))
    assert "invalid stack file (3 problems):" in str(refusal.value)
    assert refusal.value.problems == problems


def test_two_bad_nodes_give_problems_with_each_node(published_high):
    data = copy.deepcopy(GRID_STACK)
    data["nodes"]["high"]["rate_hz"] = 3.0
    data["nodes"]["planner"] = {"logic": "planner", "rate_hz": 0.3}
    error = refused(write(published_high, data), InterfaceMismatch)
    rates = [p for p in error.problems if p.where.field[-1:] == ("rate_hz",)]
    assert {p.where.node for p in rates} == {"high", "planner"}
    for p in rates:
        assert p.where.field == ("nodes", p.where.node, "rate_hz") and p.startswith(f"{p.where.node}: ")
    unwired = [p for p in error.problems if "is not wired" in p]
    assert unwired and all(p.where.node == "planner" and p.where.port for p in unwired)


def test_a_construction_problem_that_names_its_node_is_shown_as_it_is(published_high):
    data = copy.deepcopy(GRID_STACK)
    data["nodes"]["high"]["agent"] = "high_tset@^1"  # resolution: its line is placed under nodes.high.agent
    data["nodes"]["slow"] = {"logic": "planer", "rate_hz": 1.0}  # construction: the line names the node
    error = refused(write(published_high, data))
    by_node = {p.where.node: p for p in error.problems}
    assert by_node["slow"] == "nodes.slow.logic: no logic node named 'planer' (did you mean 'planner'?)"
    assert by_node["high"].startswith("nodes.high.agent (high_tset@^1): no agent named 'high_tset'")
    assert by_node["high"].where.field == ("nodes", "high", "agent")


def test_the_manifest_cross_check_gives_one_problem_per_field():
    from agentpkg.manifests.errors import ManifestError
    from agentpkg.manifests.manifest import parse_manifest
    from tests.factory import manifest_dict

    data = manifest_dict()
    data["policy"]["scale"] = [2.0, 2.0, 2.0]
    data["policy"]["inputs"][0]["ports"] = ["joint_positions"]  # goal now feeds nothing
    with pytest.raises(ManifestError) as caught:
        parse_manifest(tomli_w.dumps(data), "agent.toml")
    error = caught.value
    assert error.message == "agent.toml: invalid agent manifest (2 problems):"  # one line was two problems
    assert [str(p) for p in error.problems] == [
        "policy.scale: 3 values for an action of size 2",
        "ports (goal): an input port that feeds no policy input",
    ]
    scale, unfed = error.problems
    assert scale.where.field == ("policy", "scale") and scale.where.file == "agent.toml"
    assert unfed.where.field == ("ports",) and unfed.where.port == "goal"


def test_a_robot_files_name_problems_name_their_fields(tmp_path):
    from agentpkg.manifests.errors import ManifestError
    from agentpkg.runtime.robots.lookup import get_robot
    from tests.test_robot_descriptions import ur5e_data, write_robot

    data = ur5e_data()
    data["arm"]["joints"][2] = "elbow_jiont"
    data["tcp"]["link"] = "tpc"
    with pytest.raises(ManifestError) as caught:
        get_robot(str(write_robot(tmp_path / "myarm", data)))
    fields = {p.where.field: p for p in caught.value.problems}
    assert fields[("arm", "joints", 2)].startswith("arm.joints[2]: no joint 'elbow_jiont'")
    assert fields[("tcp", "link")] == "tcp.link: no link 'tpc' in ur5e_2f85.urdf (did you mean 'tcp'?)"

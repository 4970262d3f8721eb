"""The IK logic node: same ports as the reach agents, and it reaches goals in PyBullet."""
from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from agentpkg.manifests.manifest import load_manifest
from agentpkg.manifests.ports import Port
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.logic.ik import IKController, ik_goal_and_action_ports, ik_ports
from agentpkg.runtime.robots import get_robot
from agentpkg.runtime.robots.reach_eval import evaluate_reach
from tests.test_reach_policy import AGENTS, FIXED_GOALS

_register()


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_ik_node_has_the_agents_ports(name):
    manifest = load_manifest(AGENTS / f"low_reach_{name}" / "agent.toml")
    agent_ports = {p.name: p for p in manifest.ports}
    goal, action = ik_goal_and_action_ports(name)
    assert agent_ports["goal"] == Port.model_validate(goal)
    assert agent_ports[manifest.policy.action] == Port.model_validate(action)
    assert [Port.model_validate(p) for p in ik_ports(name)] == manifest.ports


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_ik_node_reaches_fixed_goals_in_pybullet(name):
    model = get_robot(name)
    report = evaluate_reach(IKController(model), model, goals=FIXED_GOALS[name])
    assert report["within_5mm"] == 1.0, report["failures"]
    assert report["max_tilt_deg"] < 1.0


def test_ik_commands_stay_within_the_velocity_limits_and_keep_direction():
    model = get_robot("ur5e")
    ik = IKController(model)
    obs = {"joint_positions": model.ready, "goal": np.array([0.4, -0.15, 0.03])}
    v = ik.act(obs)
    assert (np.abs(v) <= 0.8 * model.velocity_limits + 1e-6).all() and np.abs(v).max() > 0.5
    raw = ik.gain * (ik.solve(obs["goal"], model.ready) - model.ready)
    assert np.allclose(v / np.linalg.norm(v), raw / np.linalg.norm(raw), atol=1e-5)


def test_ik_cli_runs_through_runtime_reach():
    result = CliRunner().invoke(app, ["reach", "--robot", "panda", "--low", "ik", "--episodes", "2"])
    assert result.exit_code == 0, result.output
    assert '"low": "ik"' in result.output and '"within_5mm": 1.0' in result.output

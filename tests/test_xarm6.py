"""The third shipped arm, the UFactory xArm6 with the xArm Gripper: its robot file's numbers (the
manufacturer's figures, docs/robots.md), its PyBullet world, its shipped reach agent, and its
stacks, which differ from the other arms' only in the robot, the low level and the workspace.

Real PyBullet (DIRECT), real onnxruntime, the shipped agents published to this test's embedded
registry; one fixed trial per stack (`runtime run ... --episodes 10` does more, see the report)."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from agentpkg.client.package import verify_path
from agentpkg.client.registry import open_registry
from agentpkg.manifests.manifest import load_manifest
from agentpkg.manifests.stack import load_stack
from agentpkg.runtime import session
from agentpkg.runtime.robots import get_robot
from agentpkg.runtime.robots.sim import RobotSim
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.trials import episodes, trials_from_file

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
AGENT = ROOT / "agents" / "low_reach_xarm6"
TRIAL = trials_from_file(EXAMPLES / "demo_trials.toml")[:1]


@pytest.fixture
def shipped_agents():
    with open_registry() as registry:
        for name in ("high_stacking", "low_reach_xarm6"):
            registry.publish(ROOT / "agents" / name)


def test_the_robot_file_carries_the_manufacturers_figures():
    m = get_robot("xarm6")
    assert m.dof == 6 and m.arm_joints == tuple(f"joint{i}" for i in range(1, 7))
    deg = np.degrees
    # UFactory: J1/J4/J6 +-360, J2 -118..120, J3 -225..11, J5 -97..180 degrees; 180 deg/s every joint
    assert np.allclose(deg(m.lower), [-360, -118, -225, -360, -97, -360], atol=0.1)
    assert np.allclose(deg(m.upper), [360, 120, 11, 360, 180, 360], atol=0.1)
    assert np.allclose(deg(m.velocity_limits), 180, atol=0.1)
    assert m.tcp_link == "link6" and m.tcp_offset == (0.0, 0.0, 0.16)
    assert m.gripper_width_open == pytest.approx(0.087) and m.finger_joints[:2] == ("drive_joint", "right_outer_knuckle_joint")


def test_the_world_loads_and_the_tcp_points_down_between_the_pads_at_the_ready_pose():
    m = get_robot("xarm6")
    sim = RobotSim(m)
    try:
        pos, rot = sim.tcp_pose()
        fk_pos, fk_rot = m.fk(m.ready)
        assert np.allclose(pos, fk_pos, atol=1e-6) and np.allclose(rot, fk_rot, atol=1e-6)
        assert pos == pytest.approx([0.4, 0.0, 0.3], abs=1e-3) and rot[2, 2] < -0.9999
        # the pads straddle the TCP along base y, symmetrically
        left, _ = sim.link_pose("left_finger")
        right, _ = sim.link_pose("right_finger")
        assert left[1] < pos[1] < right[1] and abs(left[1] + right[1] - 2 * pos[1]) < 1e-6
        sim.close_gripper()
        sim.step(240)
        closed = [s[0] for s in p.getJointStates(sim.body, sim.fingers, physicsClientId=sim.client)]
        assert np.allclose(closed, m.finger_closed, atol=0.02)  # every commanded joint closes (no <mimic>)
    finally:
        sim.close()


def test_the_shipped_reach_agent_verifies_and_was_trained_by_the_recipe():
    verify_path(AGENT)
    manifest = load_manifest(AGENT / "agent.toml")
    assert manifest.embodiment.robot == "xarm6" and manifest.embodiment.joints == list(get_robot("xarm6").arm_joints)
    physics = {e.metric: e.value for e in manifest.evaluation if "pybullet" in e.where}
    assert physics["within_5mm"] >= 0.99
    # the card names the recipe as it was run; cards written before the one installed name say `agents.low_reach`
    assert re.search(r"python -m (agentpkg\.)?agents\.low_reach\.train --robot xarm6", (AGENT / "README.md").read_text())


@pytest.mark.parametrize("stack_name", ["xarm6_stack", "xarm6_ik_stack"])
def test_the_stacks_check_and_build_the_tower(shipped_agents, stack_name):
    loaded = session.load(EXAMPLES / f"{stack_name}.toml")
    session.check(loaded)
    try:
        result = Scheduler(loaded.built).run_episode(episodes(TRIAL, seed=0)[0])
    finally:
        loaded.built.close()
    assert result.success, result.failure
    assert result.high_steps >= 10


def test_runtime_check_passes_on_the_cli(shipped_agents):
    from typer.testing import CliRunner

    from agentpkg.runtime.cli.app import _register, app

    _register()
    result = CliRunner().invoke(app, ["check", str(EXAMPLES / "xarm6_stack.toml")])
    assert result.exit_code == 0, result.output
    assert "ok xarm6_stack" in result.output and "low_reach_xarm6 1.0.1" in result.output


def test_only_the_robot_low_level_and_workspace_differ_from_the_other_arms():
    xarm, _ = load_stack(EXAMPLES / "xarm6_stack.toml")
    for other in ("ur5e_stack", "panda_stack"):
        them, _ = load_stack(EXAMPLES / f"{other}.toml")
        assert xarm.nodes["high"] == them.nodes["high"] and xarm.nodes["middle"] == them.nodes["middle"]
        assert xarm.nodes["perception"] == them.nodes["perception"] and xarm.wires == them.wires
    assert xarm.world.robot == "xarm6" and xarm.nodes["low"].agent == "low_reach_xarm6@^1"
    ik, _ = load_stack(EXAMPLES / "xarm6_ik_stack.toml")
    assert ik.nodes["low"].logic == "ik" and ik.world == xarm.world and ik.wires == xarm.wires

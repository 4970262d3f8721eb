"""Full physics episodes through the runtime: both robots, the RL and the IK low levels, bad actions.

Real PyBullet (DIRECT), real onnxruntime, the shipped agents published to this test's embedded
registry. One fixed trial each keeps the suite short; `make bench` and `runtime run` do more.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import InterfaceMismatch
from agentpkg.manifests.stack import load_stack
from agentpkg.runtime import session
from agentpkg.runtime.graph import build_stack
from agentpkg.runtime.nodes.agent_node import ResolvedAgent
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.trials import episodes, trials_from_file
from tests.factory import nan_reach_agent

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
TRIAL = trials_from_file(EXAMPLES / "demo_trials.toml")[:1]


@pytest.fixture
def shipped_agents():
    with open_registry() as registry:
        for name in ("high_stacking", "low_reach_panda", "low_reach_ur5e"):
            registry.publish(ROOT / "agents" / name)


def run_one(stack_name: str):
    loaded = session.load(EXAMPLES / f"{stack_name}.toml")
    session.check(loaded)
    try:
        return Scheduler(loaded.built).run_episode(episodes(TRIAL, seed=0)[0])
    finally:
        loaded.built.close()


@pytest.mark.parametrize("stack_name", ["panda_stack", "ur5e_stack", "panda_ik_stack", "ur5e_ik_stack"])
def test_physics_stack_builds_the_tower(shipped_agents, stack_name):
    result = run_one(stack_name)
    assert result.success, result.failure
    assert result.failure is None and result.high_steps >= 10 and result.sim_time_s > 1.0


def test_swapping_robots_changes_only_robot_low_level_and_workspace():
    panda, _ = load_stack(EXAMPLES / "panda_stack.toml")
    ur5e, _ = load_stack(EXAMPLES / "ur5e_stack.toml")
    assert panda.nodes["high"] == ur5e.nodes["high"] and panda.nodes["middle"] == ur5e.nodes["middle"]
    assert panda.wires == ur5e.wires and panda.nodes["perception"] == ur5e.nodes["perception"]
    assert (panda.world.robot, ur5e.world.robot) == ("panda", "ur5e")


def test_panda_agent_cannot_drive_the_ur5e(shipped_agents, tmp_path):
    text = (EXAMPLES / "ur5e_stack.toml").read_text().replace("low_reach_ur5e@^1", "low_reach_panda@^1")
    path = tmp_path / "wrong_robot.toml"
    path.write_text(text)
    with pytest.raises(InterfaceMismatch) as caught:
        session.check(session.load(path))
    message = str(caught.value)
    assert "low (low_reach_panda 1.1.1) is bound to panda (7 joints" in message
    assert "but the world's robot is ur5e" in message
    # the wires say it too: 7 joint velocities cannot feed a 6-joint arm
    assert "world.joint_velocity_targets" in message and "shape differs: [6] vs [7]" in message


def test_workspace_beyond_the_reach_agents_goals_is_refused(shipped_agents, tmp_path):
    text = (EXAMPLES / "panda_stack.toml").read_text().replace("center = [0.5, 0.0]", "center = [0.9, 0.0]")
    path = tmp_path / "far.toml"
    path.write_text(text)
    with pytest.raises(InterfaceMismatch, match=r"low.goal .* <- middle.target .*: range differs"):
        session.check(session.load(path))


def test_low_level_nan_ends_the_episode_cleanly(shipped_agents, tmp_path):
    """A policy that outputs NaN in the loop (built around `runtime check`) ends its episode with a reason."""
    folder = nan_reach_agent(tmp_path / "nan_reach")
    stack, _ = load_stack(EXAMPLES / "panda_stack.toml")
    loaded = session.load(EXAMPLES / "panda_stack.toml")
    agents = {**loaded.agents, "low": ResolvedAgent("nan_reach@^1", "nan_reach", "1.0.0", "0" * 64, folder)}
    built = build_stack(stack, agents)
    try:
        scheduler = Scheduler(built)
        results = [scheduler.run_episode(e) for e in episodes(TRIAL * 2, seed=0)]
    finally:
        built.close()
    assert [r.success for r in results] == [False, False]  # the second episode ran too
    assert results[0].failure.startswith("low.joint_velocity_targets published NaN or infinite values")


def test_run_writes_report_and_an_animated_gif(tmp_path):
    from PIL import Image
    from typer.testing import CliRunner

    from agentpkg.runtime.cli.app import _register, app

    _register()
    gif, report = tmp_path / "run.gif", tmp_path / "run.json"
    trials = tmp_path / "one.toml"
    trials.write_text("[[trial]]\ncubes = [[0, 0], [1, 0], [2, 1]]\ngoal = [1, 1]\n")
    stack = (EXAMPLES / "panda_ik_stack.toml").read_text().replace('agent = "high_stacking@^1"', 'logic = "planner"')
    (tmp_path / "stack.toml").write_text(stack)
    result = CliRunner().invoke(app, ["run", str(tmp_path / "stack.toml"), "--trials", str(trials),
                                      "--report", str(report), "--gif", str(gif)])
    assert result.exit_code == 0, result.output
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames > 10 and image.size == (200, 150)
    assert '"success": true' in report.read_text()

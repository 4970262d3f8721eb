"""The shipped reach agents in PyBullet physics, and the `runtime reach` command."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agentpkg.manifests.manifest import load_manifest
from agentpkg.manifests.ports import Port
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.robots import get_robot
from agentpkg.runtime.robots.reach_eval import evaluate_reach
from agentpkg.runtime.robots.reach_policy import ReachPolicy, reach_ports

AGENTS = Path(__file__).resolve().parent.parent / "agents"
FIXED_GOALS = {  # cell centres on the table and mid-stack, a corner at lift height
    name: np.array([get_robot(name).workspace.cell_position(i, j, k) for i, j, k in
                    [(1, 1, 0), (0, 0, 0), (2, 2, 1), (0, 2, 2), (2, 0, 0)]]) + [0, 0, 0]
    for name in ("panda", "ur5e")
}
_register()
runner = CliRunner()


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_shipped_policy_reaches_fixed_goals_in_pybullet(name):
    folder = AGENTS / f"low_reach_{name}"
    manifest = load_manifest(folder / "agent.toml")
    model = get_robot(name)
    policy = ReachPolicy.from_manifest(folder, manifest, model)
    report = evaluate_reach(policy, model, goals=FIXED_GOALS[name])
    assert report["within_5mm"] == 1.0, report["failures"]
    assert report["max_tilt_deg"] < 5.0


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_shipped_manifest_declares_the_reach_ports_and_physics_results(name):
    manifest = load_manifest(AGENTS / f"low_reach_{name}" / "agent.toml")
    model = get_robot(name)
    assert manifest.ports == [Port.model_validate(p) for p in reach_ports(model)]
    physics = {e.metric: e.value for e in manifest.evaluation if "pybullet" in e.where}
    assert physics["within_5mm"] >= 0.95 and physics["within_10mm"] >= physics["within_5mm"]


def test_reach_cli_writes_the_report_fields(tmp_path):
    report = tmp_path / "r.json"
    result = runner.invoke(app, ["reach", "--robot", "ur5e", "--low", str(AGENTS / "low_reach_ur5e"),
                                 "--episodes", "2", "--seed", "3", "--report", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert {"robot", "low", "episodes", "within_5mm", "within_10mm", "median_time_s", "failures"} <= set(data)
    assert data["robot"] == "ur5e" and data["low"] == "low_reach_ur5e@1.1.1" and data["episodes"] == 2
    assert 0.0 <= data["within_5mm"] <= data["within_10mm"] <= 1.0
    assert "within 5 mm" in result.output


def test_reach_cli_runs_a_packed_archive(tmp_path):
    from agentpkg.client.package import pack_folder

    archive = pack_folder(AGENTS / "low_reach_panda", tmp_path).path
    result = runner.invoke(app, ["reach", "--robot", "panda", "--low", str(archive), "--episodes", "1"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["low"] == "low_reach_panda@1.1.1"


def test_reach_cli_bad_robot_is_a_clear_message():
    result = runner.invoke(app, ["reach", "--robot", "ur10", "--low", "ik", "--episodes", "1"])
    assert result.exit_code != 0
    assert "Unknown robot 'ur10'" in str(result.exception) and "panda, ur5e" in str(result.exception)


def test_reach_cli_refuses_an_agent_for_the_other_robot():
    result = runner.invoke(app, ["reach", "--robot", "panda", "--low", str(AGENTS / "low_reach_ur5e"), "--episodes", "1"])
    message = str(result.exception)
    assert result.exit_code != 0
    assert "drives a ur5e (6 joints)" in message and "--robot is panda (7 joints)" in message


def test_reach_cli_unknown_agent_name_says_the_registry_has_none(tmp_path, monkeypatch):
    monkeypatch.setenv("AGENTPKG_HOME", str(tmp_path))
    result = runner.invoke(app, ["reach", "--robot", "ur5e", "--low", "low_reach_nothing", "--episodes", "1"])
    assert result.exit_code != 0
    assert "--low 'low_reach_nothing': no agent named 'low_reach_nothing' in the registry" in str(result.exception)


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_shipped_policy_holds_the_goal_long_after_reaching_it(name):
    from agentpkg.runtime.robots.sim import RobotSim

    folder = AGENTS / f"low_reach_{name}"
    model = get_robot(name)
    policy = ReachPolicy.from_manifest(folder, load_manifest(folder / "agent.toml"), model)
    sim = RobotSim(model)
    goal = model.workspace.cell_position(2, 0, 1).astype(np.float32)
    distances = []
    try:
        for _ in range(200):  # 5 s at 40 Hz, 2.5x the training episode
            obs = sim.observe()
            obs["goal"] = goal
            distances.append(np.linalg.norm(obs["tcp_position"] - goal))
            sim.set_joint_velocity_targets(policy.act(obs))
            sim.step(6)
    finally:
        sim.close()
    assert max(distances[60:]) < 0.005, max(distances[60:])


def test_reach_cli_finds_an_installed_agent_by_name_offline(tmp_path, monkeypatch):
    from agentpkg.client.package import load_package, pack_folder
    from agentpkg.client.store import install_files

    monkeypatch.setenv("AGENTPKG_HOME", str(tmp_path / "home"))
    monkeypatch.setenv("AGENTPKG_OFFLINE", "1")  # as `runtime run`: offline, the installed versions
    packed = pack_folder(AGENTS / "low_reach_panda", tmp_path)
    install_files("low_reach_panda", "1.1.1", packed.sha256, load_package(packed.path).files)
    result = runner.invoke(app, ["reach", "--robot", "panda", "--low", "low_reach_panda", "--episodes", "1"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["low"] == "low_reach_panda@1.1.1"
    missing = runner.invoke(app, ["reach", "--robot", "panda", "--low", "low_reach_panda@2.0.0", "--episodes", "1"])
    assert "offline: no installed or cached version of low_reach_panda matches '2.0.0'" in str(missing.exception)


def test_the_runtime_path_never_imports_torch():
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from agentpkg.runtime.robots import get_robot\n"
            "from agentpkg.runtime.robots.reach_policy import ReachPolicy\n"
            "from agentpkg.runtime.robots.reach_eval import evaluate_reach\n"
            "import agentpkg.runtime.cli.reach, runtime.logic.ik\n"
            f"m = get_robot('ur5e'); p = ReachPolicy(r'{AGENTS / 'low_reach_ur5e' / 'policy.onnx'}', m)\n"
            "evaluate_reach(p, m, episodes=1, episode_s=0.1)\n"
            "print('torch' in sys.modules, 'stable_baselines3' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False False"


@pytest.mark.parametrize("name", ["panda", "ur5e", "xarm6"])
def test_the_reach_policy_is_the_policy_runner(name):
    """The reach evaluation's batch path and `agentpkg.load().act` are one implementation: equal actions."""
    import agentpkg
    from agentpkg.manifests.errors import ManifestError
    from agentpkg.runtime.robots.reach_policy import OBSERVATION_PORTS, port_sizes

    folder, model = AGENTS / f"low_reach_{name}", get_robot(name)
    batch = ReachPolicy.from_manifest(folder, load_manifest(folder), model)
    plain, agent = ReachPolicy(folder / "policy.onnx", model), agentpkg.load(folder)
    rng = np.random.default_rng(1)
    observations = [{port: rng.uniform(-0.5, 0.5, size).astype(np.float32)
                     for port, size in port_sizes(model.dof).items()} for _ in range(4)]
    for obs in observations:
        obs["dt"] = np.array([0.025], np.float32)
    matrix = np.stack([np.concatenate([o[p] for p in (*OBSERVATION_PORTS, "goal")]) for o in observations])
    together = batch.act_batch(matrix)
    for i, obs in enumerate(observations):
        np.testing.assert_allclose(together[i], agent.act(obs), rtol=0, atol=1e-6)  # a batch may round apart
        np.testing.assert_array_equal(plain.act(obs), agent.act(obs))
    with pytest.raises(ManifestError, match="a reach policy takes one ONNX input, 'x'; the graph's is 'obs'"):
        ReachPolicy(folder / "policy.onnx", model, input_name="x")

"""Reach training: a tiny PPO run through the one recipe (`agents.low_reach.train`) writes a valid,
verifiable agent for every shipped arm; the per-robot entry points are aliases of it; arms the
recipe was not made for are refused; the ONNX export matches SB3's deterministic predict."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from agentpkg.agents.common_reach import PPOConfig, ReachVecEnv, export_onnx, hyperparameters, make_model, onnx_parity
from agentpkg.agents.low_reach import train as recipe
from agentpkg.client.package import verify_path
from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.manifest import load_manifest
from agentpkg.runtime.robots import get_robot, robot_names
from agentpkg.runtime.robots.models import SHIPPED_DIR
from agentpkg.runtime.robots.reach_policy import INPUT_PORTS, ReachPolicy, obs_size
from agentpkg.runtime.robots.reach_sim import BatchedReachSim, ReachFeatures

torch.set_num_threads(1)


SHIPPED = sorted(p.parent.name for p in SHIPPED_DIR.glob("*/robot.toml"))
SMOKE = ["--steps", "2048", "--envs", "64", "--physics-episodes", "2"]


def test_every_shipped_arm_has_a_reach_agent_folder_and_alias():
    assert len(SHIPPED) >= 3 and set(SHIPPED) <= set(robot_names())
    for name in SHIPPED:
        folder = recipe.AGENTS / f"low_reach_{name}"
        assert (folder / "train.py").is_file(), name
        assert f'main(robot="{name}")' in (folder / "train.py").read_text()


@pytest.mark.parametrize("robot_name", SHIPPED)
def test_recipe_smoke_run_for_every_shipped_arm(tmp_path, robot_name):
    out = tmp_path / f"low_reach_{robot_name}"
    recipe.main(["--robot", robot_name, "--out", str(out), *SMOKE])
    robot = get_robot(robot_name)
    manifest = load_manifest(out / "agent.toml")
    assert manifest.name == f"low_reach_{robot_name}" and manifest.embodiment.robot == robot_name
    assert manifest.embodiment.dof == robot.dof and manifest.embodiment.joints == list(robot.arm_joints)
    assert f"python -m agentpkg.agents.low_reach.train --robot {robot_name}" in (out / "README.md").read_text()
    verify_path(out)


def test_recipe_trains_a_robot_given_by_file(tmp_path):
    """A robot outside the shipped folder (here a copy of a shipped file under another name) trains
    with the same command; its default folder is in the working directory, not in agents/."""
    import shutil

    folder = tmp_path / "my_arm"
    shutil.copytree(SHIPPED_DIR / "ur5e", folder)
    text = (folder / "robot.toml").read_text().replace('name = "ur5e"', 'name = "my_arm"')
    (folder / "robot.toml").write_text(text)
    model = recipe.resolve_robot(str(folder / "robot.toml"))
    assert model.name == "my_arm" and not recipe.is_shipped(model)
    assert recipe.default_out(model).parent == Path.cwd()
    out = tmp_path / "low_reach_my_arm"
    recipe.main(["--robot", str(folder / "robot.toml"), "--out", str(out), *SMOKE])
    assert load_manifest(out / "agent.toml").embodiment.robot == "my_arm"
    verify_path(out)


def test_recipe_refuses_arms_it_was_not_made_for(tmp_path, capsys):
    import dataclasses

    ur5e = get_robot("ur5e")
    five = dataclasses.replace(ur5e, arm_joints=ur5e.arm_joints[:5])
    five.__dict__["chain"] = ur5e.chain  # the chain's joint kinds are what is checked; 6 revolute ones
    with pytest.raises(ConfigError) as caught:
        recipe.check_trainable(five)
    assert "Robot 'ur5e' cannot be trained with the reach recipe" in str(caught.value)
    assert "it has 5 arm joints; the reach recipe trains arms with 6 or 7" in str(caught.value)
    assert "--low ik" in str(caught.value)
    with pytest.raises(SystemExit) as exited:
        recipe.main(["--robot", "no_such_arm", "--out", str(tmp_path / "x")])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert "error: Unknown robot 'no_such_arm'" in err and "Traceback" not in err
    with pytest.raises(SystemExit):
        recipe.main(["--robot", "ur5e", "--steps", "0", "--out", str(tmp_path / "x")])
    assert "--steps must be positive, not 0" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_smoke_run_writes_a_valid_manifest_with_measured_facts(tmp_path):
    out = tmp_path / "low_reach_ur5e"
    recipe.main(["--out", str(out), *SMOKE], robot="ur5e")  # what the per-robot alias runs
    for name in ("agent.toml", "policy.onnx", "metrics.json", "training_curve.png", "README.md"):
        assert (out / name).is_file(), name
    manifest = load_manifest(out / "agent.toml")
    assert manifest.name == "low_reach_ur5e" and manifest.level == "low"
    assert manifest.embodiment.robot == "ur5e" and manifest.embodiment.dof == 6
    assert manifest.policy.inputs[0].ports == list(INPUT_PORTS)
    assert manifest.rate.hz == 40.0
    metrics = json.loads((out / "metrics.json").read_text())
    assert manifest.training.steps == metrics["steps"] >= 2048
    assert manifest.training.wall_time_s == metrics["wall_time_s"] > 0
    assert manifest.training.hyperparameters["n_envs"] == 64
    assert metrics["onnx_parity_max_abs"] <= 1e-5
    wheres = {(e.metric, e.where) for e in manifest.evaluation}
    assert ("within_5mm", "training simulation, random goals") in wheres
    assert any(m == "within_5mm" and "pybullet" in w for m, w in wheres)
    card = (out / "README.md").read_text()
    assert f"{metrics['steps']:,} environment steps" in card and "Where SB3 differs" in card
    verify_path(out)  # raises on any problem (ONNX graph vs declared ports included)


@pytest.mark.parametrize("robot_name", SHIPPED)
def test_onnx_export_matches_sb3_deterministic_predict(tmp_path, robot_name):
    robot = get_robot(robot_name)
    cfg = PPOConfig.default()
    cfg.batch_size = 2048  # = n_envs * n_steps below
    norm = ReachFeatures.fit(robot, cfg.task, n=256, steps=4)
    env = ReachVecEnv(robot, 64, cfg.task, norm)
    model = make_model(cfg, env, seed=0)
    with torch.no_grad():  # push outputs past [-1, 1] so the folded clipping is exercised too
        model.policy.action_net.weight.mul_(100.0)
    export_onnx(model, norm, robot, tmp_path / "policy.onnx")
    policy = ReachPolicy(tmp_path / "policy.onnx", robot)
    assert onnx_parity(model, norm, policy, robot, cfg.task, n=512) <= 1e-5
    raw = BatchedReachSim(robot, 512, cfg.task).observe()
    out = policy.act_batch(raw)
    assert out.shape == (512, robot.dof) and raw.shape[1] == obs_size(robot.dof)
    assert np.isclose(np.abs(out).max(0), robot.velocity_limits, rtol=1e-5).any()  # saturates at the limits


def test_seed_config_follows_table_3():
    cfg = PPOConfig.seed()
    hp = hyperparameters(cfg)
    assert (cfg.n_envs, cfg.n_steps, cfg.batch_size, cfg.net_arch, cfg.activation) == (1024, 16, 8192, (128, 128, 128), "elu")
    assert (cfg.gamma, cfg.gae_lambda, cfg.learning_rate) == (0.99, 0.95, 5e-4)
    assert cfg.task.episode_steps == 16 and cfg.task.substeps == 6 and cfg.task.terminate_on_reach
    assert (hp["task.dist_reward"], hp["task.done_reward"], hp["task.action_penalty"], hp["task.orientation_penalty"]) == (2.0, 7.5, 0.001, 5.0)

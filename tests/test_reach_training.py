"""Reach training: a tiny PPO run through the real train.py entry point writes a valid, verifiable
agent; the ONNX export matches SB3's deterministic predict."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from agents.common_reach import PPOConfig, ReachVecEnv, export_onnx, hyperparameters, main, make_model, onnx_parity
from client.package import verify_path
from manifests.manifest import load_manifest
from runtime.robots import get_robot
from runtime.robots.reach_policy import INPUT_PORTS, ReachPolicy, obs_size
from runtime.robots.reach_sim import BatchedReachSim, ReachFeatures

torch.set_num_threads(1)


def test_smoke_run_writes_a_valid_manifest_with_measured_facts(tmp_path):
    out = tmp_path / "low_reach_ur5e"
    main("ur5e", ["--out", str(out), "--steps", "2048", "--envs", "64", "--physics-episodes", "2"])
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


@pytest.mark.parametrize("robot_name", ["panda", "ur5e"])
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

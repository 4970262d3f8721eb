"""The reach recipe's parallel update (`agents.sharded_ppo.ShardedPPO`): with one thread it is SB3's
`PPO.train` bit for bit, with two the same step up to the order of floating-point sums, and the
threads never share a distribution object. Real SB3 on the real batched reach simulation, tiny."""
from __future__ import annotations

import pytest
import torch
from stable_baselines3 import PPO

from agentpkg.agents.common_reach import PPOConfig, ReachVecEnv, TrainingCallback, default_threads, make_model
from agentpkg.agents.sharded_ppo import ShardedPPO
from agentpkg.runtime.robots import get_robot
from agentpkg.runtime.robots.reach_sim import ReachFeatures

torch.set_num_threads(1)


def trained(cls, rollouts: int = 3, **kwargs):
    """Weights and logged KL after `rollouts` rollouts of a small PPO on the UR5e reach task."""
    robot = get_robot("ur5e")
    cfg = PPOConfig.default()
    cfg.n_envs, cfg.n_steps, cfg.batch_size = 64, 16, 256
    norm = ReachFeatures.fit(robot, cfg.task, seed=0)
    env = ReachVecEnv(robot, cfg.n_envs, cfg.task, norm, seed=0)
    model = cls("MlpPolicy", env, n_steps=cfg.n_steps, batch_size=cfg.batch_size, n_epochs=3, seed=0, device="cpu",
                policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}}, **kwargs)
    model.learn(cfg.n_envs * cfg.n_steps * rollouts, callback=TrainingCallback(cfg))
    weights = torch.cat([p.detach().flatten() for p in model.policy.parameters()])
    return weights, float(model.logger.name_to_value["train/approx_kl"])


def test_one_thread_is_sb3s_update_bit_for_bit():
    sb3, kl = trained(PPO)
    ours, our_kl = trained(ShardedPPO, threads=1)
    assert torch.equal(sb3, ours)
    assert our_kl == pytest.approx(kl, rel=1e-6)


def test_two_threads_take_the_same_steps_up_to_rounding():
    sb3, kl = trained(PPO)
    ours, our_kl = trained(ShardedPPO, threads=2)
    assert not torch.equal(sb3, ours)  # the shards' sums round differently...
    assert (sb3 - ours).abs().max().item() < 1e-5  # ...and nothing else differs
    assert our_kl == pytest.approx(kl, rel=1e-3)


def test_the_recipe_builds_sharded_ppo_with_the_threads_asked_for():
    robot = get_robot("ur5e")
    cfg = PPOConfig.default()
    cfg.n_envs = 64
    env = ReachVecEnv(robot, cfg.n_envs, cfg.task, ReachFeatures.fit(robot, cfg.task), seed=0)
    model = make_model(cfg, env, seed=0, threads=3)
    assert isinstance(model, ShardedPPO) and model.threads == 3
    assert default_threads() >= 1
    with pytest.raises(ValueError, match="threads must be at least 1"):
        make_model(cfg, env, seed=0, threads=0)

"""The batched reach simulation and its SB3 VecEnv: shapes, reset/step semantics, randomization."""
from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecEnv

from agentpkg.agents.common_reach import PPOConfig, ReachVecEnv
from agentpkg.runtime.robots import get_robot
from agentpkg.runtime.robots.reach_policy import obs_size
from agentpkg.runtime.robots.reach_sim import BatchedReachSim, Randomization, ReachFeatures, ReachTask


@pytest.fixture(scope="module", params=["panda", "ur5e"])
def robot(request):
    return get_robot(request.param)


def test_vecenv_shapes_and_spaces(robot):
    task = ReachTask(episode_steps=5)
    norm = ReachFeatures.fit(robot, task, n=256, steps=3)
    env = ReachVecEnv(robot, 64, task, norm)
    assert isinstance(env, VecEnv) and env.num_envs == 64
    obs = env.reset()
    assert obs.shape == (64, obs_size(robot.dof) + 6) == (64,) + env.observation_space.shape
    assert env.action_space.shape == (robot.dof,) and env.action_space.high.max() == 1.0
    env.step_async(np.zeros((64, robot.dof), np.float32))
    obs, reward, done, infos = env.step_wait()
    assert obs.shape == (64, obs_size(robot.dof) + 6) and reward.shape == (64,) and done.shape == (64,)
    assert len(infos) == 64 and np.isfinite(obs).all() and np.isfinite(reward).all()


def test_episodes_truncate_at_the_horizon_and_reset_with_a_terminal_observation(robot):
    task = ReachTask(episode_steps=4)
    norm = ReachFeatures.fit(robot, task, n=256, steps=2)
    env = ReachVecEnv(robot, 32, task, norm)
    env.sim.t[:] = 0  # unstagger: every env finishes on the same step
    env.reset()
    goals = env.sim.goal.copy()
    for step in range(4):
        env.step_async(np.zeros((32, robot.dof), np.float32))
        _, _, done, infos = env.step_wait()
        assert done.all() == (step == 3)
    assert all("terminal_observation" in info for info in infos)
    assert not np.allclose(env.sim.goal, goals)  # new episodes, new goals
    assert (env.sim.t == 0).all()


def test_truncation_is_bootstrapped_in_one_batched_value_call(robot):
    task = ReachTask(episode_steps=2)
    norm = ReachFeatures.fit(robot, task, n=256, steps=2)
    env = ReachVecEnv(robot, 16, task, norm, gamma=0.5)
    env.sim.t[:] = 0
    calls = []
    env.value_fn = lambda obs: calls.append(len(obs)) or np.full(len(obs), 10.0)
    env.reset()
    env.step_async(np.zeros((16, robot.dof), np.float32))
    _, first, _, _ = env.step_wait()
    env.step_async(np.zeros((16, robot.dof), np.float32))
    _, last, _, _ = env.step_wait()
    assert calls == [16]
    assert np.all(last > first + 4.0)  # + gamma * V = 5 on top of a similar step reward


def test_reaching_terminates_in_the_seed_config(robot):
    sim = BatchedReachSim(robot, 8, PPOConfig.seed().task, stagger=False)
    pos, _ = sim.tcp()
    sim.goal[:] = pos  # already there: the first step reaches unless the arm drifts away
    sim.qd[:] = 0.0
    sim.target[:] = 0.0
    _, reward, terminated, truncated, _ = sim.step(np.zeros((8, robot.dof)))
    assert terminated.all() and not truncated.any()
    assert (reward > 5.0).all()


def test_randomization_varies_what_it_claims(robot):
    sim = BatchedReachSim(robot, 2048, ReachTask(), stagger=False)
    r = sim.task.randomization
    params = sim.sample_parameters(2048)
    assert params["tau"].min() >= r.tau[0] and params["tau"].max() <= r.tau[1] and params["tau"].std() > 0.005
    scale = params["vmax"] / robot.velocity_limits
    assert scale.min() >= r.vmax_scale[0] - 1e-9 and scale.max() <= 1.0 + 1e-9 and scale.std() > 0.02
    assert set(np.unique(params["delay"])) == set(range(r.delay_substeps[0], r.delay_substeps[1] + 1))
    # Observation noise: two reads of the same state differ; the dt port is noisy around 1/40 s.
    a, b = sim.observe(), sim.observe()
    d = robot.dof
    assert np.abs(a[:, :d] - b[:, :d]).std() > 0.5 * r.noise_q
    dt = sim.observe()[:, 2 * d + 6]
    assert abs(dt.mean() - 0.025) < 0.001 and dt.std() > 0.5 * r.noise_dt
    # Goals fill the goal box; starts are spread over the workspace, not only the ready pose.
    low, high = robot.workspace.goal_box(sim.task.goal_margin, sim.task.goal_z_margin)
    assert (sim.goal >= low).all() and (sim.goal <= high).all()
    assert (sim.goal.max(0) - sim.goal.min(0) > 0.9 * (high - low)).all()
    assert sim.tcp()[0].std(0).min() > 0.05


def test_without_randomization_the_dynamics_are_exact(robot):
    task = ReachTask(randomization=Randomization.none())
    sim = BatchedReachSim(robot, 4, task, stagger=False)
    q0 = sim.q.copy()
    sim.qd[:] = 0.0
    a = np.full((4, robot.dof), 0.1)
    sim.step(a)
    assert np.allclose(sim.q, np.clip(q0 + 0.1 * robot.velocity_limits / 40, robot.lower, robot.upper))

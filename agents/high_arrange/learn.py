"""Learning from reward alone: SB3 double DQN with n-step targets on the batch grid world.

This module is the whole of what training sees: standard starts (the world's own list), the batch
world's `reset`/`step` and its reward, and greedy evaluations of the current network made by
stepping the same world. It imports no planner, no transition tables, no demonstrations; the test
tests/test_high_arrange_training.py checks that `runtime.tasks.stacking.planner` is never imported while it
runs. The start curriculum: every `eval_every` env steps the current greedy policy is run from every
standard start (in the batch world), and resets draw the starts it failed on `1 / solved_weight`
times as often as the ones it solved.

Shared by `agents.high_arrange.train` (165 goals, 13,776 starts) and
`agents.high_stacking.train --config reward` (the 9 tower goals, 756 starts).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from agentpkg.agents.high_arrange.dqn import DoubleDQN
from agentpkg.agents.high_arrange.network import ArrangeExtractor
from agentpkg.agents.high_arrange.vecenv import ArrangeVecEnv, greedy_rollout


@dataclass
class Config:
    """Ours (no paper's table fits a 64-env batch world); each value was chosen by short runs, see the card."""

    name: str = "reward"
    total_timesteps: int = 1_500_000
    n_envs: int = 64
    learning_rate: float = 5e-4
    lr_final_fraction: float = 0.1  # linear decay to this fraction of learning_rate by the last step
    buffer_size: int = 500_000
    learning_starts: int = 5_000
    batch_size: int = 128
    gamma: float = 0.9
    n_steps: int = 3  # n-step returns (SB3's NStepReplayBuffer)
    train_freq: int = 1  # one batch-world step (n_envs transitions) between updates
    gradient_steps: int = 2
    target_update_interval: int = 2_000  # env steps
    exploration_fraction: float = 0.1
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.05
    net_arch: list[int] = field(default_factory=lambda: [256, 256])
    # Start curriculum: after each greedy evaluation, solved starts are drawn with this weight
    # relative to failed ones (1.0 = uniform over the standard starts).
    solved_weight: float = 0.1
    eval_every: int = 100_000
    stop_at_success: float = 1.0  # stop once greedy success on every standard start reaches this
    seed: int = 0


def torch_q_function(model: DoubleDQN) -> Callable[[np.ndarray], np.ndarray]:
    def q_fn(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model.q_net(torch.as_tensor(obs)).numpy()

    return q_fn


def make_model(cfg: Config, env: ArrangeVecEnv) -> DoubleDQN:
    return DoubleDQN(
        "MlpPolicy", env, learning_rate=lambda remaining: cfg.learning_rate * (
            cfg.lr_final_fraction + (1 - cfg.lr_final_fraction) * remaining), buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts, batch_size=cfg.batch_size, gamma=cfg.gamma,
        train_freq=cfg.train_freq, gradient_steps=cfg.gradient_steps, n_steps=cfg.n_steps,
        target_update_interval=cfg.target_update_interval, exploration_fraction=cfg.exploration_fraction,
        exploration_initial_eps=cfg.exploration_initial_eps, exploration_final_eps=cfg.exploration_final_eps,
        policy_kwargs={"net_arch": cfg.net_arch, "features_extractor_class": ArrangeExtractor,
                       "optimizer_kwargs": {"fused": True}},
        seed=cfg.seed, device="cpu", verbose=0,
    )


class Curriculum(BaseCallback):
    """Greedy evaluation on every standard start each `eval_every` env steps (the curve), re-weights
    which starts resets draw, stops at `stop_at_success` or at a wall-time limit."""

    def __init__(self, cfg: Config, env: ArrangeVecEnv, shapes: np.ndarray, start: float,
                 time_limit_s: float | None, log: Callable[[str], None]):
        super().__init__()
        self.cfg, self.env, self.shapes, self.start = cfg, env, shapes, start
        self.time_limit_s, self.log = time_limit_s, log
        self.curve: list[dict[str, Any]] = []
        self.next_eval = cfg.eval_every
        self.eval_s = 0.0
        self.stopped = ""

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_eval:
            self.next_eval += self.cfg.eval_every
            if self.record() >= self.cfg.stop_at_success:
                self.stopped = "success"
                return False
        if self.time_limit_s is not None and time.perf_counter() - self.start > self.time_limit_s:
            self.stopped = "time limit"
            return False
        return True

    def record(self) -> float:
        began = time.perf_counter()
        env = self.env
        solved, lengths = greedy_rollout(torch_q_function(self.model), env.start_occ, env.start_goal, env.start_ee)
        env.set_weights(np.where(solved, self.cfg.solved_weight, 1.0))
        self.last = (solved, lengths)
        self.eval_s += time.perf_counter() - began
        point = {"steps": int(self.num_timesteps), "wall_s": round(time.perf_counter() - self.start, 2),
                 "gradient_steps": int(self.model._n_updates), "success_rate": float(solved.mean()),
                 "mean_length": float(lengths[solved].mean()) if solved.any() else None,
                 "by_shape": {str(name): float(solved[self.shapes == name].mean()) for name in sorted(set(self.shapes))}}
        self.curve.append(point)
        self.log(f"[eval] {point}")
        return point["success_rate"]


def learn(cfg: Config, starts: list[dict[str, Any]], shapes: list[str], time_limit_s: float | None = None,
          log: Callable[[str], None] | None = None) -> tuple[DoubleDQN, dict[str, Any]]:
    """Train from reward on the given standard starts; returns the model and the training facts."""
    torch.set_num_threads(1)  # 2 shared cores: a second torch thread stalls every forward pass
    log = log or (lambda line: print(line, flush=True))
    start, cpu_start = time.perf_counter(), time.process_time()
    env = ArrangeVecEnv(starts, n_envs=cfg.n_envs, seed=cfg.seed)
    model = make_model(cfg, env)
    curriculum = Curriculum(cfg, env, np.asarray(shapes), start, time_limit_s, log)
    model.learn(total_timesteps=cfg.total_timesteps, callback=curriculum)
    if not curriculum.curve or curriculum.curve[-1]["gradient_steps"] != model._n_updates:
        curriculum.record()  # the final weights (SB3 trains after the last collected step), so the curve ends there
    wall = time.perf_counter() - start
    first_99 = next((p for p in curriculum.curve if p["success_rate"] >= 0.99), None)
    facts = {
        "steps": int(model.num_timesteps), "gradient_steps": int(model._n_updates), "episodes": int(env.episodes),
        "wall_time_s": wall, "cpu_s": time.process_time() - cpu_start, "eval_s": curriculum.eval_s,
        "env_steps_per_s": model.num_timesteps / wall, "stopped": curriculum.stopped or "step budget",
        "curve": curriculum.curve, "first_99": first_99,
        # How busy the shared machine was: wall-clock figures above depend on it.
        "load_average_1min_at_end": os.getloadavg()[0], "cpu_count": os.cpu_count(),
    }
    return model, facts

"""SB3 DQN with double-DQN targets and per-env epsilon-greedy exploration (an SB3 subclass).

`train()` is SB3's (replay sampling incl. its n-step buffer, target network, Huber loss, gradient
clipping, optimiser) with one change, the double-DQN target (van Hasselt et al. 2016): the online
network picks the next action, the target network values it. `predict()` draws exploration per env
(SB3's draws one coin for the whole batch, so with 64 envs either all explore or none).
"""
from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import DQN
from torch.nn import functional as F


class DoubleDQN(DQN):
    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = data.discounts if data.discounts is not None else self.gamma
            with torch.no_grad():
                best = self.q_net(data.next_observations).argmax(dim=1, keepdim=True)
                next_q = torch.gather(self.q_net_target(data.next_observations), 1, best)
                target = data.rewards + (1 - data.dones) * discounts * next_q
            current = torch.gather(self.q_net(data.observations), 1, data.actions.long())
            loss = F.smooth_l1_loss(current, target)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        action, state = self.policy.predict(observation, state, episode_start, deterministic)
        if not deterministic and np.ndim(action) == 1 and self.exploration_rate > 0:
            explore = np.random.rand(len(action)) < self.exploration_rate
            action = np.where(explore, np.random.randint(self.action_space.n, size=len(action)), action)
        return action, state

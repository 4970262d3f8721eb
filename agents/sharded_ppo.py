"""SB3 PPO whose update spreads each minibatch over threads: how the reach recipe uses every core.

The reach recipe spends most of its time in PPO's update (20 gradient steps on minibatches of
8192 per rollout, ~85% of a run; the batched kinematic simulation is cheap). Torch's own intra-op
threads do not pay on the shared 2-core machines: every matmul of a 128-wide MLP is a fork and a
join, and a thread that the scheduler takes away stalls the others. A probe of this
update's 20 steps with other jobs on the cores took 1.0-1.8 s with one intra-op thread, 1.5-6.9 s
with two, and 0.5-0.6 s as two shards on two Python threads. Here each gradient step cuts the minibatch
into `threads` contiguous shards, and each shard's forward and backward runs whole on its own
Python thread (torch releases the GIL inside its kernels; intra-op threads stay at 1), one join
per gradient step. The shards' losses are weighted by their share of the minibatch and their
gradients summed in shard order, so the step is SB3's: with one thread it is SB3's arithmetic
exactly (tests/test_reach_recipe_threads.py compares the weights bit for bit), with more it
differs only by the order of floating-point sums. Advantages are normalised over the whole
minibatch, as SB3 does, before it is cut.
"""
from __future__ import annotations

import copy
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F


class ShardedPPO(PPO):
    """`PPO` with `threads` gradient shards per minibatch; the algorithm and its settings are SB3's.

    Supports what the reach recipe uses: a Box action space, no `clip_range_vf`, no `target_kl`."""

    def __init__(self, *args, threads: int = 1, **kwargs):
        if threads < 1:
            raise ValueError(f"threads must be at least 1, not {threads}")
        super().__init__(*args, **kwargs)
        if self.clip_range_vf is not None or self.target_kl is not None:
            raise ValueError("ShardedPPO supports neither clip_range_vf nor target_kl")
        if not isinstance(self.policy.action_dist, DiagGaussianDistribution):
            raise ValueError("ShardedPPO supports a Box action space with a diagonal Gaussian policy only")
        self.threads = threads
        self._pool: ThreadPoolExecutor | None = None

    def _evaluate_actions(self, obs, actions):
        """`ActorCriticPolicy.evaluate_actions`, op for op, with a distribution object of this call's
        own: the policy's `action_dist` holds the last distribution, which threads would share."""
        policy = self.policy
        features = policy.extract_features(obs)
        if policy.share_features_extractor:
            latent_pi, latent_vf = policy.mlp_extractor(features)
        else:
            latent_pi = policy.mlp_extractor.forward_actor(features[0])
            latent_vf = policy.mlp_extractor.forward_critic(features[1])
        distribution = copy.copy(policy.action_dist).proba_distribution(policy.action_net(latent_pi), policy.log_std)
        return policy.value_net(latent_vf), distribution.log_prob(actions), distribution.entropy()

    def _shard_grads(self, params, data, advantages, weight: float, clip_range: float):
        """Gradients of one shard's share of the loss, and its sums for the logs."""
        values, log_prob, entropy = self._evaluate_actions(data.observations, data.actions)
        values = values.flatten()
        ratio = torch.exp(log_prob - data.old_log_prob)
        policy_loss = -torch.min(advantages * ratio, advantages * torch.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
        value_loss = F.mse_loss(data.returns, values)
        entropy_loss = -torch.mean(-log_prob) if entropy is None else -torch.mean(entropy)
        loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
        if weight != 1.0:
            loss = loss * weight
        grads = torch.autograd.grad(loss, params, allow_unused=True)
        with torch.no_grad():  # the minibatch's means are the shards' means weighted by their share
            log_ratio = log_prob - data.old_log_prob
            means = [policy_loss.item(), value_loss.item(), entropy_loss.item(),
                     torch.mean((torch.abs(ratio - 1) > clip_range).float()).item(),
                     float(torch.mean((torch.exp(log_ratio) - 1) - log_ratio).cpu().numpy())]
        return grads, [weight * m for m in means] + [loss.item()]

    def _step(self, params, rollout_data, clip_range: float) -> list[float]:
        """One gradient step on one minibatch; returns the minibatch's mean statistics."""
        advantages = rollout_data.advantages
        if self.normalize_advantage and len(advantages) > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        size = len(advantages)
        bounds = np.linspace(0, size, min(self.threads, size) + 1).round().astype(int)
        shards = [(type(rollout_data)(*(t[lo:hi] for t in rollout_data)), advantages[lo:hi], (hi - lo) / size)
                  for lo, hi in zip(bounds[:-1], bounds[1:])]
        if len(shards) == 1:
            data, adv, _ = shards[0]
            results = [self._shard_grads(params, data, adv, 1.0, clip_range)]
        else:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads - 1, thread_name_prefix="ppo-shard")
            futures = [self._pool.submit(self._shard_grads, params, d, a, w, clip_range) for d, a, w in shards[1:]]
            results = [self._shard_grads(params, *shards[0][:2], shards[0][2], clip_range)]
            results += [f.result() for f in futures]
        for i, p in enumerate(params):
            grads = [r[0][i] for r in results if r[0][i] is not None]
            p.grad = grads[0] if len(grads) == 1 else torch.stack(grads).sum(0) if grads else None
        torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
        self.policy.optimizer.step()
        return [sum(column) for column in zip(*(r[1] for r in results))]

    def train(self) -> None:
        """SB3's `PPO.train` with the gradient of each minibatch computed in shards (see the module)."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        params = [p for p in self.policy.parameters() if p.requires_grad]
        pg_losses, value_losses, entropy_losses, clip_fractions = [], [], [], []
        approx_kl_divs: list[float] = []
        loss = 0.0
        for _ in range(self.n_epochs):
            approx_kl_divs = []
            for rollout_data in self.rollout_buffer.get(self.batch_size):
                pg, value, entropy, clipped, kl, loss = self._step(params, rollout_data, clip_range)
                pg_losses.append(pg)
                value_losses.append(value)
                entropy_losses.append(entropy)
                clip_fractions.append(clipped)
                approx_kl_divs.append(kl)
            self._n_updates += 1
        explained_var = explained_variance(self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten())
        log = self.logger.record
        log("train/entropy_loss", np.mean(entropy_losses))
        log("train/policy_gradient_loss", np.mean(pg_losses))
        log("train/value_loss", np.mean(value_losses))
        log("train/approx_kl", np.mean(approx_kl_divs))
        log("train/clip_fraction", np.mean(clip_fractions))
        log("train/loss", loss)
        log("train/explained_variance", explained_var)
        if hasattr(self.policy, "log_std"):
            log("train/std", torch.exp(self.policy.log_std).mean().item())
        log("train/n_updates", self._n_updates, exclude="tensorboard")
        log("train/clip_range", clip_range)

    def close_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

"""The Stable-Baselines3 and sb3-contrib algorithms `agentpkg export` knows, one `Algorithm` each.

A model zip does not name its algorithm; its `policy_class` names the policy's module (and, where
the class defines `__init__`, the class), and a few hyperparameters only one algorithm has tell
the rest apart (`identify`): PPO's `clip_range`, TRPO's `cg_max_steps`, DDPG's TD3 settings with
one critic update per actor update and no target smoothing. Each entry says which library it comes
from, which policy classes rebuild it from the zip's text, how to read `net_arch` from the weights'
shapes, and its deterministic action path (`actor(policy) -> Actor`): the features extractor and
the layers after it, as `policy.predict(obs, deterministic=True)` runs them:

- PPO, A2C, TRPO, MaskablePPO (no mask given): mlp_extractor.forward_actor -> action_net, the
  Gaussian mean (tanh'd under gSDE's squash), or the logits of a Categorical, MultiCategorical
  or Bernoulli distribution;
- RecurrentPPO: the same after the actor's LSTM (client/export/recurrent.py carries its state);
- SAC, TQC, CrossQ: latent_pi -> mu -> tanh;  TD3, DDPG: mu (ends in tanh);
- DQN: q_net;  QR-DQN: the quantile net's mean over quantiles;
- ARS: action_net (tanh-squashed for a Box unless its policy is ARSLinearPolicy).

A new algorithm is one more entry in `ALGORITHMS`. HER is not an algorithm but a replay buffer:
its models are exported like the off-policy algorithm they were trained with.
"""
from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

SB3, CONTRIB = "stable-baselines3", "sb3-contrib"
_CLASS_OF_INIT = re.compile(r"<function (\w+)\.__init__ at 0x[0-9a-f]+>")


@dataclass
class Actor:
    """An algorithm's deterministic action path: `head(extractor(obs))`; `squashed`: its Box output is in [-1, 1]."""

    extractor: Any
    head: Callable[[Any], Any]
    squashed: bool


@dataclass(frozen=True)
class Algorithm:
    name: str
    library: str
    module: str  # the policy module a zip's policy_class names
    policies: tuple[str, ...]  # the policy classes rebuilt from the zip's text; the first is the default
    actor: Callable[[Any], Actor]
    net_arch: Callable[[dict], list | dict]
    recurrent: bool = False

    @property
    def display(self) -> str:
        """The library's name as its authors write it, for messages."""
        return "Stable-Baselines3" if self.library == SB3 else "sb3-contrib"

    @property
    def package(self) -> str:
        """The Python package to import for this algorithm's classes."""
        return "stable_baselines3" if self.library == SB3 else "sb3_contrib"


def widths(state: dict, prefix: str) -> list[int]:
    """The output sizes of the Linear layers of an nn.Sequential saved under `prefix`, in order."""
    pattern = re.compile(re.escape(prefix) + r"(\d+)\.weight")
    found = sorted((int(m.group(1)), int(t.shape[0])) for k, t in state.items()
                   if (m := pattern.fullmatch(k)) and t.ndim == 2)
    return [width for _, width in found]


# --- the action paths ---------------------------------------------------------------------------

def _actor_critic(policy) -> Actor:
    squashed = bool(policy.squash_output)

    def head(features):
        out = policy.action_net(policy.mlp_extractor.forward_actor(features))
        return out.tanh() if squashed else out
    return Actor(policy.pi_features_extractor, head, squashed)


def _squashed_gaussian(policy) -> Actor:  # SAC, TQC, CrossQ
    actor = policy.actor
    return Actor(actor.features_extractor, lambda f: actor.mu(actor.latent_pi(f)).tanh(), True)


def _deterministic_actor(policy) -> Actor:  # TD3, DDPG
    actor = policy.actor
    return Actor(actor.features_extractor, actor.mu, True)


def _q_values(policy) -> Actor:
    q_net = policy.q_net
    return Actor(q_net.features_extractor, q_net.q_net, False)


def _quantile_means(policy) -> Actor:
    net = policy.quantile_net
    n_quantiles, n_actions = int(net.n_quantiles), int(net.action_space.n)
    return Actor(net.features_extractor,
                 lambda f: net.quantile_net(f).view(-1, n_quantiles, n_actions).mean(dim=1), False)


def _ars(policy) -> Actor:
    return Actor(policy.features_extractor, policy.action_net, bool(policy.squash_output))


# --- net_arch from the weights ------------------------------------------------------------------

def _pi_vf(state: dict) -> dict:
    return {"pi": widths(state, "mlp_extractor.policy_net."), "vf": widths(state, "mlp_extractor.value_net.")}


def _sac_like(state: dict) -> dict:
    return {"pi": widths(state, "actor.latent_pi."), "qf": widths(state, "critic.qf0.")[:-1]}


def _td3_like(state: dict) -> dict:
    return {"pi": widths(state, "actor.mu.")[:-1], "qf": widths(state, "critic.qf0.")[:-1]}


ALGORITHMS: dict[str, Algorithm] = {a.name: a for a in [
    Algorithm("PPO", SB3, "stable_baselines3.common.policies", ("ActorCriticPolicy",), _actor_critic, _pi_vf),
    Algorithm("A2C", SB3, "stable_baselines3.common.policies", ("ActorCriticPolicy",), _actor_critic, _pi_vf),
    Algorithm("SAC", SB3, "stable_baselines3.sac.policies", ("SACPolicy",), _squashed_gaussian, _sac_like),
    Algorithm("TD3", SB3, "stable_baselines3.td3.policies", ("TD3Policy",), _deterministic_actor, _td3_like),
    Algorithm("DDPG", SB3, "stable_baselines3.td3.policies", ("TD3Policy",), _deterministic_actor, _td3_like),
    Algorithm("DQN", SB3, "stable_baselines3.dqn.policies", ("DQNPolicy",), _q_values,
              lambda s: widths(s, "q_net.q_net.")[:-1]),
    Algorithm("TRPO", CONTRIB, "stable_baselines3.common.policies", ("ActorCriticPolicy",), _actor_critic, _pi_vf),
    Algorithm("MaskablePPO", CONTRIB, "sb3_contrib.common.maskable.policies", ("MaskableActorCriticPolicy",),
              _actor_critic, _pi_vf),
    Algorithm("RecurrentPPO", CONTRIB, "sb3_contrib.common.recurrent.policies", ("RecurrentActorCriticPolicy",),
              _actor_critic, _pi_vf, recurrent=True),
    Algorithm("TQC", CONTRIB, "sb3_contrib.tqc.policies", ("TQCPolicy",), _squashed_gaussian, _sac_like),
    Algorithm("CrossQ", CONTRIB, "sb3_contrib.crossq.policies", ("CrossQPolicy",), _squashed_gaussian, _sac_like),
    Algorithm("QRDQN", CONTRIB, "sb3_contrib.qrdqn.policies", ("QRDQNPolicy",), _quantile_means,
              lambda s: widths(s, "quantile_net.quantile_net.")[:-1]),
    Algorithm("ARS", CONTRIB, "sb3_contrib.ars.policies", ("ARSPolicy", "ARSLinearPolicy"), _ars,
              lambda s: widths(s, "action_net.")[:-1]),
]}
NAMES = tuple(ALGORITHMS)


def identify(data: dict) -> Algorithm | None:
    """The algorithm a zip's `data` was saved by, or None for a policy module no entry names."""
    policy_class = data.get("policy_class")
    module = str(policy_class.get("__module__", "")) if isinstance(policy_class, dict) else ""
    candidates = [a for a in ALGORITHMS.values() if a.module == module]
    if not candidates:
        return None
    if module == "stable_baselines3.common.policies":
        return ALGORITHMS["TRPO" if "cg_max_steps" in data else "PPO" if "clip_range" in data else "A2C"]
    if module == "stable_baselines3.td3.policies":
        # DDPG is TD3 with one critic update per actor update and no target smoothing (SB3 2.x
        # writes the smoothing off as target_noise_clip = 0, older versions as target_policy_noise = 0)
        ddpg = data.get("policy_delay") == 1 and 0.0 in (data.get("target_noise_clip"), data.get("target_policy_noise"))
        return ALGORITHMS["DDPG" if ddpg else "TD3"]
    return candidates[0]


def policy_class_name(algorithm: Algorithm, data: dict) -> str:
    """The policy class to rebuild: the zip's own where it names one this algorithm has, else the default."""
    policy_class = data.get("policy_class")
    text = str(policy_class.get("__init__", "")) if isinstance(policy_class, dict) else ""
    match = _CLASS_OF_INIT.fullmatch(text)
    return match.group(1) if match and match.group(1) in algorithm.policies else algorithm.policies[0]

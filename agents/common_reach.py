"""The reach recipe's training code (`python -m agentpkg.agents.low_reach.train --robot NAME_OR_FILE`): SB3
PPO on the batched kinematic simulation, ONNX export with the feature normalisation folded in, and
the manifest, metrics and training curve written from what the run measured. Generic over
`RobotModel`: the same configuration trains every arm; nothing here names one.

Two configurations (`CONFIGS`): `seed` follows the seed's Table 3 as far as SB3 allows; `default`
is ours (longer episodes from varied start poses, so the agent converges onto a goal and holds it).
PPO's update, most of a run's time, is spread over `threads` gradient shards (`agents.sharded_ppo`,
one per core by default); torch's own intra-op threads stay at 1.
Imports torch and stable-baselines3: the runtime never imports this module.
"""
from __future__ import annotations

import dataclasses
import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from agentpkg.agents.sharded_ppo import ShardedPPO
from agentpkg.runtime.robots.models import RobotModel
from agentpkg.runtime.robots.reach_sim import FINE_SCALE, BatchedReachSim, ReachFeatures, ReachTask

# -- configuration ---------------------------------------------------------------------------------


@dataclass
class PPOConfig:
    """Hyperparameters. `seed()` is the seed's Table 3; `default()` is ours (see the agent card)."""

    name: str = "default"
    n_envs: int = 1024
    n_steps: int = 32  # rollout horizon per env
    batch_size: int = 8192  # minibatch
    n_epochs: int = 5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    learning_rate: float = 5e-4
    kl_target: float = 0.016  # KL-adaptive learning rate, as rl_games' "adaptive" schedule
    lr_bounds: tuple[float, float] = (1e-6, 1e-2)
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 1.0
    max_grad_norm: float = 1.0
    log_std_init: float = -2.0
    net_arch: tuple[int, ...] = (128, 128, 128)
    activation: str = "elu"
    total_steps: int = 4_000_000
    task: ReachTask = field(default_factory=ReachTask)

    @classmethod
    def seed(cls) -> "PPOConfig":
        task = ReachTask(episode_steps=16, terminate_on_reach=True, dist_scales=(0.1,), start_from_workspace=0.0,
                         ready_noise=0.1, start_velocity=0.0, velocity_penalty=0.0)
        return cls(name="seed", n_steps=16, n_epochs=8, kl_target=0.008, log_std_init=0.0, vf_coef=1.0,
                   total_steps=5_000_000, task=task)

    @classmethod
    def default(cls) -> "PPOConfig":
        return cls(task=ReachTask(velocity_penalty=0.01))


CONFIGS = {"seed": PPOConfig.seed, "default": PPOConfig.default}


def hyperparameters(cfg: PPOConfig) -> dict:
    """A flat, TOML-friendly view of the configuration for the manifest."""
    data = dataclasses.asdict(cfg)
    task = data.pop("task")
    rand = task.pop("randomization")
    flat = {k: (list(v) if isinstance(v, tuple) else v) for k, v in data.items() if k != "name"}
    flat.update({f"task.{k}": (list(v) if isinstance(v, tuple) else v) for k, v in task.items()})
    flat.update({f"randomization.{k}": (list(v) if isinstance(v, tuple) else v) for k, v in rand.items()})
    return flat


# -- the SB3 view of the batched simulation --------------------------------------------------------


class ReachVecEnv(VecEnv):
    """`BatchedReachSim` as an SB3 VecEnv with normalised feature observations.

    Time-limit truncation is bootstrapped here, in one batched critic call per step
    (`value_fn`, set by `BootstrapCallback`), and reported to SB3 as a plain termination: SB3's own
    per-env bootstrapping costs ~0.1 s per rollout with 1024 envs (measured on 2 cores).
    """

    def __init__(self, model: RobotModel, n_envs: int, task: ReachTask, norm: ReachFeatures, seed: int = 0, gamma: float = 0.99):
        self.sim = BatchedReachSim(model, n_envs, task, seed=seed)
        self.norm = norm
        self.gamma = gamma
        self.value_fn = None
        dim = len(norm.mean)
        self.render_mode = None
        super().__init__(n_envs, spaces.Box(-np.inf, np.inf, (dim,), np.float32),
                         spaces.Box(-1.0, 1.0, (model.dof,), np.float32))
        self._actions = np.zeros((n_envs, model.dof), np.float32)
        self._empty = [{} for _ in range(n_envs)]
        self.ep_return = np.zeros(n_envs)
        self.finished: list[tuple[float, float]] = []  # (final distance, return) of finished episodes

    def reset(self):
        return self.norm(self.sim.observe())

    def step_async(self, actions):
        self._actions = actions

    def step_wait(self):
        raw, reward, terminated, truncated, info = self.sim.step(self._actions)
        reward = reward.astype(np.float64)
        idx = info["done_idx"]
        infos = list(self._empty)
        if len(idx):
            trunc = truncated[idx]
            term_obs = self.norm(info["terminal_obs"])
            if self.value_fn is not None and trunc.any():
                reward[idx[trunc]] += self.gamma * self.value_fn(term_obs[trunc])
            self.ep_return += reward
            for k, i in enumerate(idx):
                infos[i] = {"terminal_observation": term_obs[k]}
            self.finished.extend(zip(info["final_distance"].tolist(), self.ep_return[idx].tolist()))
            self.ep_return[idx] = 0.0
        else:
            self.ep_return += reward
        return self.norm(raw), reward.astype(np.float32), terminated | truncated, infos

    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs)] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def seed(self, seed=None):
        return [None] * self.num_envs

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices


class _Schedule:
    """A learning-rate 'schedule' whose value the KL callback moves."""

    def __init__(self, value: float):
        self.value = value

    def __call__(self, _progress: float) -> float:
        return self.value


class TrainingCallback(BaseCallback):
    """Wires the batched bootstrap, adapts the learning rate to the KL (rl_games' rule: /1.5 above
    2x target, x1.5 below target/2) and records a training curve."""

    def __init__(self, cfg: PPOConfig):
        super().__init__()
        self.cfg = cfg
        self.curve: list[dict] = []
        self.t0 = time.perf_counter()

    def _on_training_start(self) -> None:
        env: ReachVecEnv = self.training_env
        policy = self.model.policy

        def value_fn(obs: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return policy.predict_values(torch.as_tensor(obs)).numpy()[:, 0]

        env.value_fn = value_fn
        self.schedule = _Schedule(self.cfg.learning_rate)
        self.model.lr_schedule = self.schedule

    def _on_rollout_start(self) -> None:
        kl = self.model.logger.name_to_value.get("train/approx_kl")
        if kl is None:
            return
        low, high = self.cfg.lr_bounds
        if kl > 2.0 * self.cfg.kl_target:
            self.schedule.value = max(self.schedule.value / 1.5, low)
        elif kl < 0.5 * self.cfg.kl_target:
            self.schedule.value = min(self.schedule.value * 1.5, high)

    def _on_rollout_end(self) -> None:
        env: ReachVecEnv = self.training_env
        if not env.finished:
            return
        dist = np.array([d for d, _ in env.finished])
        ret = np.array([r for _, r in env.finished])
        env.finished.clear()
        self.curve.append({
            "steps": int(self.num_timesteps), "wall_s": time.perf_counter() - self.t0,
            "within_5mm": float(np.mean(dist < 0.005)), "return": float(ret.mean()),
            "lr": self.schedule.value,
        })

    def _on_step(self) -> bool:
        return True


def make_model(cfg: PPOConfig, env: ReachVecEnv, seed: int, threads: int = 1) -> ShardedPPO:
    """SB3 PPO with the config; `threads` gradient shards per minibatch (1: SB3's update exactly)."""
    activation = {"elu": torch.nn.ELU, "tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[cfg.activation]
    arch = list(cfg.net_arch)
    return ShardedPPO(
        "MlpPolicy", env, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
        ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm, seed=seed, verbose=0,
        device="cpu", threads=threads,
        policy_kwargs={"net_arch": {"pi": arch, "vf": arch}, "activation_fn": activation, "log_std_init": cfg.log_std_init},
    )


def default_threads() -> int:
    """The cores this process may run on: the recipe's default number of gradient shards."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


# -- export ----------------------------------------------------------------------------------------


class ExportedActor(torch.nn.Module):
    """raw ports [B, n] -> joint velocity targets [B, dof] in rad/s: features, normalisation, the
    deterministic actor, clipping to [-1, 1] and scaling by the velocity limits, in one graph."""

    def __init__(self, policy, norm: ReachFeatures, velocity_limits: np.ndarray):
        super().__init__()
        self.extractor = policy.mlp_extractor.policy_net
        self.action_net = policy.action_net
        self.dof = norm.dof
        self.register_buffer("mean", torch.as_tensor(norm.mean))
        self.register_buffer("std", torch.as_tensor(norm.std))
        self.register_buffer("vmax", torch.as_tensor(velocity_limits, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        d = self.dof
        err = obs[:, -3:] - obs[:, 2 * d:2 * d + 3]
        x = torch.cat([obs, err, torch.tanh(err / FINE_SCALE)], dim=1)
        x = (x - self.mean) / self.std
        return torch.clamp(self.action_net(self.extractor(x)), -1.0, 1.0) * self.vmax


def export_onnx(model: PPO, norm: ReachFeatures, robot: RobotModel, path: Path) -> None:
    actor = ExportedActor(model.policy, norm, robot.velocity_limits).eval()
    example = torch.zeros(1, len(norm.mean) - 6)
    torch.onnx.export(actor, example, str(path), input_names=["obs"], output_names=["action"],
                      dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}}, opset_version=17, dynamo=False)


def onnx_parity(model: PPO, norm: ReachFeatures, onnx_policy, robot: RobotModel, task: ReachTask, seed: int = 0,
                n: int = 2048) -> float:
    """max |ONNX - SB3 deterministic predict| over states of the training simulation, in units of
    SB3's normalised action (a fraction of each joint's velocity limit)."""
    sim = BatchedReachSim(robot, n, task, seed=seed + 99)
    raw = sim.observe()
    sb3, _ = model.predict(norm(raw), deterministic=True)
    return float(np.abs(onnx_policy.act_batch(raw) / robot.velocity_limits - sb3).max())


# -- evaluation in the training simulation ---------------------------------------------------------


def evaluate_in_sim(act_batch, robot: RobotModel, task: ReachTask, episodes: int = 4096, seed: int = 123) -> dict:
    """Deterministic episodes with the training randomization: final-distance success rates."""
    sim = BatchedReachSim(robot, episodes, task, seed=seed, stagger=False)
    obs = sim.observe()
    final = np.full(episodes, np.nan)
    for _ in range(task.episode_steps):
        obs, _, terminated, truncated, info = sim.step(act_batch(obs) / robot.velocity_limits)
        idx = info["done_idx"]
        if not len(idx):
            continue
        fresh = idx[np.isnan(final[idx])]
        final[fresh] = info["final_distance"][np.isin(idx, fresh)]
    return {"within_5mm": float(np.mean(final < 0.005)), "within_10mm": float(np.mean(final < 0.010)),
            "median_final_distance_m": float(np.median(final)), "episodes": episodes}


# -- the training run ------------------------------------------------------------------------------


def train(robot: RobotModel, cfg: PPOConfig, out: Path, seed: int = 0, log=print, threads: int = 1,
          package: dict | None = None) -> dict:
    """Trains, exports `policy.onnx`, evaluates in the training simulation and writes the facts
    (`agent.toml`, `metrics.json`, `training_curve.png`) into `out`. Returns the metrics.

    `threads`: gradient shards of PPO's update (`agents.sharded_ppo`). `package`: the manifest's
    name, version, authors and license where they are not the recipe's defaults (they are kept in
    metrics.json, so that a manifest written again from it keeps them)."""
    torch.set_num_threads(1)  # intra-op threads; the update's parallelism is the shards' threads
    torch.manual_seed(seed)
    robot_name = robot.name
    out.mkdir(parents=True, exist_ok=True)
    norm = ReachFeatures.fit(robot, cfg.task, seed=seed)
    env = ReachVecEnv(robot, cfg.n_envs, cfg.task, norm, seed=seed, gamma=cfg.gamma)
    model = make_model(cfg, env, seed, threads)
    callback = TrainingCallback(cfg)
    load_start = _load_average()
    start, cpu_start = time.perf_counter(), time.process_time()
    chunk = max(cfg.n_envs * cfg.n_steps, min(cfg.total_steps, 500_000))
    try:
        while model.num_timesteps < cfg.total_steps:
            model.learn(min(chunk, cfg.total_steps - model.num_timesteps), callback=callback, reset_num_timesteps=False)
            if callback.curve:
                c = callback.curve[-1]
                log(f"{robot_name}: {c['steps']:>9} steps {c['wall_s']:6.1f} s  within_5mm {c['within_5mm']:.3f}  "
                    f"return {c['return']:8.2f}  lr {c['lr']:.2e}")
    finally:
        model.close_pool()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    load_end = _load_average()
    export_onnx(model, norm, robot, out / "policy.onnx")

    from agentpkg.runtime.robots.reach_policy import ReachPolicy

    onnx_policy = ReachPolicy(out / "policy.onnx", robot)
    parity = onnx_parity(model, norm, onnx_policy, robot, cfg.task, seed)
    if parity > 1e-5:
        raise RuntimeError(f"exported policy differs from SB3's predict by {parity:.2e} of the velocity limit (> 1e-5)")
    sim_eval = evaluate_in_sim(onnx_policy.act_batch, robot, cfg.task, seed=seed + 1000)
    log(f"{robot_name}: training simulation, {sim_eval['episodes']} episodes: within 5 mm {sim_eval['within_5mm']:.4f}")
    facts = {
        "robot": robot_name, "config": cfg.name, "seed": seed, "steps": int(model.num_timesteps),
        "wall_time_s": round(wall, 1), "cpu_time_s": round(cpu, 1), "threads": threads, "torch_threads": 1,
        "load_average": {"start": load_start, "end": load_end}, "hardware": hardware(threads),
        "versions": versions(), "hyperparameters": hyperparameters(cfg), "sim_eval": sim_eval,
        "onnx_parity_max_abs": parity, "curve": callback.curve, **({"package": package} if package else {}),
    }
    (out / "metrics.json").write_text(json.dumps(facts, indent=1) + "\n")
    plot_curve(callback.curve, out / "training_curve.png", f"{robot_name} ({cfg.name})", sim_eval["within_5mm"])
    from agentpkg.agents.low_reach.manifest import write_reach_manifest

    write_reach_manifest(out, robot, facts)
    return facts


def _load_average() -> float | None:
    """The 1-minute load average: how busy the machine was (a slow run or a shared machine)."""
    import os

    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def hardware(threads: int = 1) -> str:
    import os

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    shards = f"{threads} gradient-shard threads" if threads > 1 else "1 thread"
    return f"{os.cpu_count()} vCPU {cpu}, no GPU, {shards}, torch intra-op threads {torch.get_num_threads()}"


def versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3

    return {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__,
            "stable-baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__}


def plot_curve(curve: list[dict], path: Path, title: str, final: float | None = None) -> None:
    """Success of the (stochastic) training episodes and return over steps; `final` marks the
    deterministic evaluation of the exported policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=90)
    lines = []
    if curve:
        steps = [c["steps"] for c in curve]
        lines += ax.plot(steps, [c["within_5mm"] for c in curve], label="training episodes ending within 5 mm")
        if final is not None:
            lines += ax.plot([steps[-1]], [final], "*", color="tab:green", markersize=12,
                             label=f"exported policy, deterministic: {final:.3f}")
        ax2 = ax.twinx()
        lines += ax2.plot(steps, [c["return"] for c in curve], color="tab:orange", alpha=0.6, label="episode return")
        ax2.set_ylabel("episode return")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("fraction within 5 mm")
    ax.set_ylim(0, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if lines:
        ax.legend(lines, [line.get_label() for line in lines], loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)

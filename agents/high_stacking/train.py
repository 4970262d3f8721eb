"""Train the high-level stacking agent (SB3 DQN on the grid world), export it, write its manifest.

    python -m agentpkg.agents.high_stacking.train                   # the default config -> agents/high_stacking/
    python -m agentpkg.agents.high_stacking.train --config seed --steps 50000 --out /tmp/seed
    python -m agentpkg.agents.high_stacking.train --steps 300 --out /tmp/smoke   # smoke run

Two configs, hyperparameters in one dataclass (CleanRL style):
- `seed`: the seed paper's Table 2 exactly (flat MLP on the raw grids, 199 gradient steps per
  update); about 10 env-steps/s here, so run it with `--steps` and read the projected time.
- `default` (ours): the end-effector-centred Q-network (agents/high_stacking/network.py), warm
  started by regression onto the exact optimal Q-values that value iteration computes over the
  grid world's 5,580 states x 9 goals with the planner's transition tables, then trained online
  by SB3 DQN on the env with DQfD's large-margin loss on demonstrations from that optimal policy
  added to SB3's TD loss (class `DQfD`); the weights after the last DQN update ship. A plain SB3
  DQN control run from the same warm start is measured for the card. The card says what each part
  contributes.

`--config reward` trains the same tower task from reward alone with high_arrange's recipe
(agents/high_arrange/learn.py: no warm start, no demonstrations, no planner in training) and writes
its facts, including the time of the first evaluation at >= 99% of the 756 starts, to
`reward_run.json` (the shipped policy stays as it is; `--out DIR` also exports that run's ONNX there).

Everything the manifest and the card state is measured here; nothing is typed by hand.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

torch.set_num_threads(1)  # 2 shared cores: a second thread makes every forward pass stall (measured)

import gymnasium  # noqa: E402
import stable_baselines3  # noqa: E402
from stable_baselines3 import DQN  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from agentpkg.agents import grid_package  # noqa: E402
from agentpkg.agents.grid_package import hardware, onnx_q_function  # noqa: E402
from agentpkg.agents.high_stacking import card  # noqa: E402
from agentpkg.agents.high_stacking.evaluate import evaluate  # noqa: E402
from agentpkg.agents.high_stacking.network import EECentredExtractor, export_onnx  # noqa: E402
from agentpkg.runtime.tasks.stacking import grid  # noqa: E402
from agentpkg.runtime.tasks.stacking.planner import TOWERS as GOALS  # noqa: E402  (the 9 tower goals)
from agentpkg.runtime.tasks.stacking.planner import canonical, shared_planner  # noqa: E402

HERE = Path(__file__).resolve().parent


@dataclass
class Config:
    name: str = "default"
    total_timesteps: int = 5_000
    learning_rate: float = 5e-5
    buffer_size: int = 50_000
    learning_starts: int = 1_000
    batch_size: int = 128
    gamma: float = 0.9
    train_freq: int = 4
    gradient_steps: int = 1
    target_update_interval: int = 1_000
    exploration_fraction: float = 0.1
    exploration_initial_eps: float = 0.2
    exploration_final_eps: float = 0.05
    net_arch: list[int] = field(default_factory=lambda: [256, 256])
    ee_centred: bool = True
    # Supervised warm start onto exact Q* (0 epochs = none).
    warm_start_epochs: int = 30
    warm_start_everywhere: bool = True
    warm_start_lr: float = 2e-3
    warm_start_batch: int = 256
    warm_start_margin: float = 0.05
    warm_start_margin_weight: float = 3.0
    # DQfD (Hester et al. 2018) during the DQN phase: each SB3 gradient step adds
    # demo_margin_weight x the large-margin loss on a batch of demonstration states to SB3's TD
    # loss, and the replay buffer is pre-filled with the demonstration transitions (kept for good:
    # buffer_size > their number + total_timesteps). 0 = plain SB3 DQN.
    demo_margin_weight: float = 3.0
    demo_margin: float = 0.1
    demo_batch: int = 128
    # Control run for the card: plain SB3 DQN (no demonstrations) from the same warm start.
    plain_dqn_control: bool = True
    eval_every: int = 1_000
    seed: int = 0


CONFIGS = {
    # Ours: the fastest setting found that solves all 756 starts (see the card).
    "default": Config(),
    # The seed's Table 2; everything it does not list stays at SB3's defaults.
    "seed": Config(
        name="seed",
        total_timesteps=500_000,
        learning_rate=8e-4,
        buffer_size=1_000_000,
        learning_starts=1_000,
        batch_size=128,
        gamma=0.82,
        train_freq=4,
        gradient_steps=199,
        target_update_interval=30,
        exploration_fraction=0.0258,
        exploration_initial_eps=1.0,
        exploration_final_eps=0.067,
        net_arch=[64, 64],
        ee_centred=False,
        warm_start_epochs=0,
        demo_margin_weight=0.0,
        eval_every=5_000,
    ),
}


def optimal_q(gamma: float) -> np.ndarray:
    """Exact Q*[goal, state, action] by value iteration over the planner's tables with the env's rewards."""
    planner = shared_planner()
    nxt, air = planner.next, planner.air
    q_all = np.zeros((len(GOALS), len(planner.keys), grid.N_ACTIONS))
    for g in range(len(GOALS)):
        tower, success = planner.in_goal[:, g], planner.success[:, g]
        done = success[nxt]
        reward = (
            grid.STEP_COST
            + grid.AIR_PENALTY * air
            + grid.PLACE_BONUS * (tower[nxt] - tower[:, None])
            + grid.SUCCESS_BONUS * done
        )
        value = np.zeros(len(planner.keys))
        while True:
            q = reward + gamma * np.where(done, 0.0, value[nxt])
            new = q.max(axis=1)
            if np.abs(new - value).max() < 1e-9:
                break
            value = new
        q_all[g] = q
    return q_all


def optimal_visits(q_all: np.ndarray) -> list[tuple[int, int]]:
    """(goal, state) pairs that some optimal policy visits from the 756 starts (11,201)."""
    planner = shared_planner()
    frontier = {(GOALS.index(tuple(s["goal"])), planner.index[canonical(grid.state_from_options(s))])
                for s in grid.standard_starts()}
    seen: set[tuple[int, int]] = set()
    while frontier:
        seen |= frontier
        step = set()
        for g, i in frontier:
            q = q_all[g, i]
            for a in np.flatnonzero(q >= q.max() - 1e-6):
                j = int(planner.next[i, a])
                if not planner.success[j, g] and (g, j) not in seen:
                    step.add((g, j))
        frontier = step
    return sorted(seen)


def warm_start_data(gamma: float, everywhere: bool) -> tuple[np.ndarray, np.ndarray]:
    """(observations, Q* rows) of every state that some optimal policy visits from the 756 starts,
    then (if `everywhere`) of every non-terminal state and goal once more.

    Greedy rollouts stay on this set as long as the argmax is right on it, so this is where the
    fit must be exact (11,201 states), which is why they come twice when `everywhere`.
    """
    planner = shared_planner()
    q_all = optimal_q(gamma)
    pairs = optimal_visits(q_all)
    if everywhere:
        # Bootstrapped DQN targets read Q at states off that set too; unfitted values there
        # (first tried) let the DQN phase pull suboptimal actions above optimal ones.
        pairs += [(g, i) for g in range(len(GOALS)) for i in range(len(planner.keys)) if not planner.success[i, g]]
    obs = np.stack([grid.build_observation(planner.keys[i][0], planner.keys[i][1], -1, GOALS[g]) for g, i in pairs])
    return obs.astype(np.float32), np.stack([q_all[g, i] for g, i in pairs]).astype(np.float32)


def warm_start(model: DQN, cfg: Config) -> tuple[list[float], int]:
    """Fit the Q-network to Q* on the optimal-visit set; copy it into the target network.

    Loss: MSE to Q* plus a large-margin term (as in DQfD): every non-optimal action must score at
    least `warm_start_margin` below the best optimal one, because MSE alone left the argmax wrong
    on rare but decisive states (grasps). Returns the epoch losses and the number of samples.
    """
    obs, target = warm_start_data(cfg.gamma, cfg.warm_start_everywhere)
    obs_t, target_t = torch.as_tensor(obs), torch.as_tensor(target)
    optimal = target_t >= target_t.max(dim=1, keepdim=True).values - 1e-6
    generator = torch.Generator().manual_seed(cfg.seed)
    optimizer = torch.optim.Adam(model.q_net.parameters(), lr=cfg.warm_start_lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=cfg.warm_start_epochs)
    losses = []
    model.q_net.train()
    for _ in range(cfg.warm_start_epochs):
        order = torch.randperm(len(obs_t), generator=generator)
        total = 0.0
        for start in range(0, len(order), cfg.warm_start_batch):
            batch = order[start : start + cfg.warm_start_batch]
            q = model.q_net(obs_t[batch])
            loss = (torch.nn.functional.mse_loss(q, target_t[batch])
                    + cfg.warm_start_margin_weight * margin_loss(q, optimal[batch], cfg.warm_start_margin))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(batch)
        schedule.step()
        losses.append(total / len(order))
    model.q_net_target.load_state_dict(model.q_net.state_dict())
    return losses, len(obs)


def margin_loss(q: torch.Tensor, optimal: torch.Tensor, margin: float) -> torch.Tensor:
    """DQfD's large-margin loss, max_a [Q(s,a) + l(a)] - max_{a optimal} Q(s,a), with l = margin on
    non-optimal actions and 0 on optimal ones (several actions can be optimal), hinged at 0."""
    worst_gap = (torch.where(optimal, -1e9, q).max(dim=1).values + margin
                 - torch.where(optimal, q, -1e9).max(dim=1).values)
    return torch.relu(worst_gap).mean()


def demonstrations(gamma: float) -> tuple[dict, list[tuple]]:
    """Demonstrations from the exact optimal policy (Q*, value iteration over the planner's tables).

    Returns the supervised set, observations and optimal-action masks of every (state, goal) an
    optimal policy visits from the 756 starts, and the transitions (obs, next_obs, action, reward,
    done) of one optimal episode per start, for the replay buffer.
    """
    planner = shared_planner()
    q_all = optimal_q(gamma)
    pairs = optimal_visits(q_all)
    obs = np.stack([grid.build_observation(planner.keys[i][0], planner.keys[i][1], -1, GOALS[g]) for g, i in pairs])
    q = np.stack([q_all[g, i] for g, i in pairs])
    supervised = {"obs": torch.as_tensor(obs.astype(np.float32)),
                  "optimal": torch.as_tensor(q >= q.max(axis=1, keepdims=True) - 1e-6)}
    transitions = []
    for start in grid.standard_starts():
        state, g, done = grid.state_from_options(start), GOALS.index(tuple(start["goal"])), False
        while not done:
            action = int(np.argmax(q_all[g, planner.index[canonical(state)]]))
            nxt, reward, done, _ = grid.transition(state, action)
            transitions.append((grid.observation_of(state), grid.observation_of(nxt), action, reward, done))
            state = nxt
    return supervised, transitions


class DQfD(DQN):
    """SB3 DQN whose `train()` is SB3's (same replay sampling, target network, Huber TD loss,
    gradient clipping, optimiser) plus DQfD's supervised large-margin loss on a batch of
    demonstration states (Hester et al. 2018, J(Q) = J_DQ + lambda_2 J_E). Call `add_demonstrations`
    before `learn()`."""

    demo: dict | None = None

    def add_demonstrations(self, supervised: dict, transitions: list[tuple], weight: float, margin: float,
                           batch: int) -> None:
        self.demo = {**supervised, "weight": weight, "margin": margin, "batch": batch,
                     "generator": torch.Generator().manual_seed(self.seed or 0)}
        for obs, next_obs, action, reward, done in transitions:  # pre-fill, as DQfD does
            self.replay_buffer.add(obs[None], next_obs[None], np.array([[action]]), np.array([reward]),
                                   np.array([done]), [{}])

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        td_losses, demo_losses = [], []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            with torch.no_grad():
                next_q_values = self.q_net_target(replay_data.next_observations).max(dim=1).values.reshape(-1, 1)
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
            current_q_values = torch.gather(self.q_net(replay_data.observations), dim=1,
                                            index=replay_data.actions.long())
            loss = torch.nn.functional.smooth_l1_loss(current_q_values, target_q_values)
            td_losses.append(loss.item())
            if self.demo is not None and self.demo["weight"] > 0:
                pick = torch.randint(len(self.demo["obs"]), (self.demo["batch"],), generator=self.demo["generator"])
                demo_loss = margin_loss(self.q_net(self.demo["obs"][pick]), self.demo["optimal"][pick],
                                        self.demo["margin"])
                demo_losses.append(demo_loss.item())
                loss = loss + self.demo["weight"] * demo_loss
            self.policy.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(td_losses))
        if demo_losses:
            self.logger.record("train/demo_margin_loss", np.mean(demo_losses))


def torch_q_function(model: DQN):
    def q_fn(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model.q_net(torch.as_tensor(obs)).numpy()

    return q_fn


class Progress(BaseCallback):
    """Evaluates on all 756 starts every `every` steps (the curve), logs throughput, stops at a
    wall-time limit. It selects nothing: the weights after the last update ship."""

    def __init__(self, every: int, time_limit_s: float | None, start_time: float):
        super().__init__()
        self.every, self.time_limit_s, self.start_time = every, time_limit_s, start_time
        self.curve: list[dict] = []
        self.stopped_early = False

    def _on_step(self) -> bool:
        n = self.num_timesteps
        if n % 1000 == 0:
            elapsed = time.perf_counter() - self.start_time
            print(f"[train] {n} steps  {elapsed:.1f} s  {n / max(elapsed, 1e-9):.1f} steps/s", flush=True)
        if n % self.every == 0:
            self.record(n, self.model)
        if self.time_limit_s is not None and time.perf_counter() - self.start_time > self.time_limit_s:
            self.stopped_early = True
            print(f"[train] wall-time limit {self.time_limit_s} s reached at {n} steps", flush=True)
            return False
        return True

    def record(self, n: int, model: DQN) -> None:
        result = evaluate(torch_q_function(model))
        point = {"steps": n, "wall_s": time.perf_counter() - self.start_time,
                 "success_rate": result["success_rate"], "plan_length_ratio": result.get("plan_length_ratio")}
        self.curve.append(point)
        print(f"[eval] {point}", flush=True)


def onnx_parity(model: DQN, policy: str, tolerance: float = 1e-5) -> dict:
    """Exported ONNX vs the torch Q-network on every state and goal, and greedy actions on the starts."""
    planner = shared_planner()
    states = np.stack([grid.build_observation(k[0], k[1], -1, goal) for goal in GOALS for k in planner.keys])
    starts = np.stack([grid.observation_of(grid.state_from_options(s)) for s in grid.standard_starts()])
    onnx_q, torch_q = onnx_q_function(policy), torch_q_function(model)
    max_dq = max(float(np.abs(onnx_q(b) - torch_q(b)).max()) for b in (states, starts))
    same = bool((onnx_q(starts).argmax(axis=1) == torch_q(starts).argmax(axis=1)).all())
    if max_dq > tolerance or not same:
        raise RuntimeError(f"ONNX export differs from the torch network: max |dq| {max_dq:.2e}, same greedy {same}")
    return {"states": len(states) + len(starts), "max_abs_dq": max_dq, "same_greedy_on_756_starts": same}


def plot_curve(path: Path, curve: list[dict], losses: list[float], cfg: Config,
               control: list[dict] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2 if losses else 1, figsize=(10 if losses else 5, 3.6), squeeze=False)
    ax = axes[0][0]
    if curve:
        ax.plot([p["steps"] for p in curve], [p["success_rate"] for p in curve], marker="o",
                label="shipped: SB3 DQN + DQfD margin loss")
    if control:
        ax.plot([p["steps"] for p in control], [p["success_rate"] for p in control], marker="x",
                linestyle="--", label="control: plain SB3 DQN")
        ax.legend(loc="lower left", fontsize=8)
    ax.set(xlabel="DQN env steps (0 = after warm start)", ylabel="greedy success, 756 starts",
           ylim=(-0.05, 1.05), title=f"config '{cfg.name}'")
    ax.grid(alpha=0.3)
    if losses:
        ax = axes[0][1]
        ax.semilogy(range(1, len(losses) + 1), losses)
        ax.set(xlabel="warm-start epoch", ylabel="MSE to Q*", title="supervised warm start")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def make_model(cls: type[DQN], cfg: Config, env: gymnasium.Env, policy_kwargs: dict) -> DQN:
    return cls(
        "MlpPolicy", env, learning_rate=cfg.learning_rate, buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts, batch_size=cfg.batch_size, gamma=cfg.gamma,
        train_freq=cfg.train_freq, gradient_steps=cfg.gradient_steps,
        target_update_interval=cfg.target_update_interval, exploration_fraction=cfg.exploration_fraction,
        exploration_initial_eps=cfg.exploration_initial_eps, exploration_final_eps=cfg.exploration_final_eps,
        policy_kwargs=policy_kwargs, seed=cfg.seed, device="cpu", verbose=0,
    )


def plain_dqn_control(cfg: Config, env: gymnasium.Env, policy_kwargs: dict, warm: dict) -> dict:
    """The same DQN phase with plain SB3 DQN (no demonstrations), from the same warm-started
    weights: what the demonstration loss changes. Not shipped."""
    model = make_model(DQN, cfg, env, policy_kwargs)
    model.q_net.load_state_dict(warm)
    model.q_net_target.load_state_dict(warm)
    progress = Progress(cfg.eval_every, None, time.perf_counter())
    progress.record(0, model)
    model.learn(total_timesteps=cfg.total_timesteps, callback=progress)
    if progress.curve[-1]["steps"] == model.num_timesteps:
        progress.curve.pop()
    progress.record(int(model.num_timesteps), model)
    return {"curve": progress.curve}


def train(cfg: Config, out: Path, time_limit_s: float | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    start, cpu_start = time.perf_counter(), time.process_time()
    env = grid.GridStackEnv()
    policy_kwargs: dict = {"net_arch": cfg.net_arch}
    if cfg.ee_centred:
        policy_kwargs["features_extractor_class"] = EECentredExtractor
    model = make_model(DQfD, cfg, env, policy_kwargs)
    losses, samples = warm_start(model, cfg) if cfg.warm_start_epochs else ([], 0)
    warm = {k: v.detach().clone() for k, v in model.q_net.state_dict().items()} if cfg.warm_start_epochs else None
    warm_s = time.perf_counter() - start
    demo_transitions = 0
    if cfg.demo_margin_weight > 0:
        supervised, transitions = demonstrations(cfg.gamma)
        model.add_demonstrations(supervised, transitions, cfg.demo_margin_weight, cfg.demo_margin, cfg.demo_batch)
        demo_transitions = len(transitions)
    demo_s = time.perf_counter() - start - warm_s
    progress = Progress(cfg.eval_every, time_limit_s, start)
    progress.record(0, model)
    if cfg.total_timesteps:
        model.learn(total_timesteps=cfg.total_timesteps, callback=progress)
    steps = int(model.num_timesteps)
    wall = time.perf_counter() - start  # training only: warm start + DQN, before export and final eval
    dqn_s = wall - warm_s
    # CPU seconds of this process: wall time on shared cores depends on the neighbours' load.
    cpu_s = time.process_time() - cpu_start
    if progress.curve[-1]["steps"] == steps:
        progress.curve.pop()  # evaluated before the last train() call; evaluate the final weights
    progress.record(steps, model)
    control = plain_dqn_control(cfg, env, policy_kwargs, warm) if warm is not None and cfg.plain_dqn_control else None
    # What ships is the network after the last DQN update (no checkpoint selection).

    policy = out / "policy.onnx"
    export_onnx(model.q_net, policy)
    parity = onnx_parity(model, str(policy))
    result = evaluate(onnx_q_function(str(policy)))  # what ships is judged through onnxruntime
    metrics = {
        "config": asdict(cfg), "steps": steps, "wall_time_s": wall, "warm_start_s": warm_s,
        "dqn_s": dqn_s, "cpu_s": cpu_s, "shipped_step": steps, "demo_transitions": demo_transitions, "demo_s": demo_s,
        "dqn_updates": int(model._n_updates), "env_steps_per_s": steps / dqn_s if dqn_s > 0 else None,
        "stopped_at_time_limit": progress.stopped_early, "warm_start_losses": losses,
        "warm_start_samples": samples, "onnx_parity": parity,
        "curve": progress.curve, "plain_dqn_control": control, "evaluation": result,
    }
    previous = out / "metrics.json"
    if previous.is_file():  # keep the seed run's summary that `card --seed-run` recorded
        seed_run = json.loads(previous.read_text(encoding="utf-8")).get("seed_run")
        if seed_run:
            metrics["seed_run"] = seed_run
    card.write_json(previous, metrics)
    plot_curve(out / "training_curve.png", progress.curve, losses, cfg, control and control["curve"])
    write_manifest(out, cfg, metrics)
    card.write(out / "README.md", metrics)
    return metrics


# The package's version: a new manifest or card for the same weights is a new version (published versions
# are immutable). 1.0.1: the card's new first lines. 1.0.2: `goal_kinds = ["tower"]` declared.
VERSION = "1.0.2"


def package_fields() -> dict:
    """The manifest's package fields (everything but the training and evaluation facts)."""
    return {
        "name": "high_stacking", "version": VERSION, "level": "high",
        "description": "High-level cube stacking on the 3x3x3 grid world: picks grasp, release or one "
                       "of 27 end-effector moves to build a three-cube tower at the goal column.",
        "tags": ["stacking", "dqn", "grid"],
        **grid_package.interface("the three cells of the goal tower", card.GOAL_KINDS),
    }


def write_manifest(out: Path, cfg: Config, metrics: dict) -> None:
    from agentpkg.manifests.manifest import AgentManifest, dump_manifest

    result = metrics["evaluation"]
    hyper = {k: v for k, v in asdict(cfg).items() if k not in ("name", "seed")}
    where = "grid world (runtime.worlds.grid), all 756 standard starts, greedy argmax via onnxruntime, 50-step limit"
    evaluation = [{"metric": "success_rate", "value": result["success_rate"], "episodes": result["episodes"],
                   "where": where, "evaluator": "grid_standard_starts", "details": {"events": result["events"], "actions": result["actions"]}}]
    if "plan_length_ratio" in result:
        evaluation.append({
            "metric": "plan_length_ratio", "value": result["plan_length_ratio"], "episodes": result["solved"],
            "evaluator": "grid_standard_starts", "where": where + "; summed episode lengths over summed shortest-plan lengths "
                             "(runtime.logic.planner, no releases in the air), solved starts only",
            "details": {"worst_ratio": result["worst_ratio"], "optimal_plans": result["optimal_plans"],
                        "mean_length": result["mean_length"], "mean_optimal_length": result["mean_optimal_length"]},
        })
    data = {
        **package_fields(),
        "training": {
            "algorithm": "DQN", "library": "stable-baselines3", "library_version": stable_baselines3.__version__,
            # what the policy learned from (manifests.manifest.TRAINING_METHODS); the card's first lines say it too
            "method": "reward" if cfg.name == "reward" else "computed-values",
            "method_detail": "" if cfg.name == "reward" else card.METHOD_DETAIL,
            "config": cfg.name, "steps": metrics["steps"], "wall_time_s": round(metrics["wall_time_s"], 2),
            "hardware": hardware(), "seed": cfg.seed, "hyperparameters": hyper,
            "versions": {"torch": torch.__version__, "gymnasium": gymnasium.__version__,
                         "numpy": np.__version__, "python": platform.python_version()},
            "notes": (f"warm start {metrics['warm_start_s']:.1f} s, DQN {metrics['dqn_s']:.1f} s, "
                      f"{metrics['cpu_s']:.1f} CPU s (shared 2-core machine); DQN phase: SB3 DQN "
                      f"with DQfD's large-margin loss (weight {cfg.demo_margin_weight}), "
                      f"{metrics['dqn_updates']} gradient steps; shipped weights: after the last DQN "
                      f"update (step {metrics['shipped_step']})"
                      + (", stopped at the wall-time limit" if metrics["stopped_at_time_limit"] else "")),
        },
        "evaluation": evaluation,
    }
    dump_manifest(AgentManifest.model_validate(data), out / "agent.toml")


def reward_run(args: argparse.Namespace) -> int:
    """The tower task from reward alone with high_arrange's recipe, on the 756 tower starts.

    Only the greedy evaluations on the starts inform training (the curriculum); the planner
    measures plan lengths after training. Writes reward_run.json (to --out, else beside the card).
    """
    from agentpkg.agents.high_arrange import learn as reward

    cfg = replace(reward.Config(), name="reward-tower", eval_every=20_000)  # finer curve: 756 starts are cheap
    if args.steps is not None:
        cfg = replace(cfg, total_timesteps=args.steps, eval_every=min(cfg.eval_every, max(args.steps, 1)))
    if args.seed is not None:
        cfg = replace(cfg, seed=args.seed)
    starts = grid.standard_starts()
    model, facts = reward.learn(cfg, starts, ["tower"] * len(starts), args.time_limit_s)
    result = evaluate(reward.torch_q_function(model))
    run = {"config": asdict(cfg), **{k: v for k, v in facts.items()}, "hardware": hardware(),
           "evaluation": {k: v for k, v in result.items() if k not in ("actions", "events")},
           "seed_reported_s": 2 * 3600}
    out = args.out if args.out != HERE else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        export_onnx(model.q_net, out / "policy.onnx")
    card.write_json((out or HERE) / "reward_run.json", run)
    first = facts["first_99"]
    print(f"[done] reward-only tower run: {facts['steps']} steps in {facts['wall_time_s']:.1f} s; success "
          f"{result['success_rate']:.4f}, plan length ratio {result.get('plan_length_ratio')}; first >= 99% at "
          + (f"{first['wall_s']:.1f} s ({first['steps']} steps)" if first else "never"), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", choices=sorted([*CONFIGS, "reward"]), default="default")
    parser.add_argument("--steps", type=int, help="DQN env steps (overrides the config)")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--warm-start-epochs", type=int, help="override the config's warm start epochs")
    parser.add_argument("--time-limit-s", type=float, help="stop DQN training after this much wall time")
    parser.add_argument("--out", type=Path, default=HERE, help="folder for policy, manifest, card, curve")
    parser.add_argument("--repackage", action="store_true", help="no training: write the manifest in --out again "
                        "with this script's package fields (version, goal kinds, ports), keeping its training facts")
    args = parser.parse_args(argv)
    if args.repackage:
        print(f"wrote {grid_package.repackage(args.out, package_fields())} ({VERSION})")
        return 0
    if args.config == "reward":
        return reward_run(args)
    cfg = CONFIGS[args.config]
    if args.steps is not None:
        cfg = replace(cfg, total_timesteps=args.steps, eval_every=min(cfg.eval_every, max(args.steps, 1)))
    if args.seed is not None:
        cfg = replace(cfg, seed=args.seed)
    if args.warm_start_epochs is not None:
        cfg = replace(cfg, warm_start_epochs=args.warm_start_epochs)
    metrics = train(cfg, args.out, args.time_limit_s)
    result = metrics["evaluation"]
    print(f"[done] {metrics['steps']} steps in {metrics['wall_time_s']:.1f} s; success {result['success_rate']:.4f}, "
          f"plan length ratio {result.get('plan_length_ratio')}; wrote {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

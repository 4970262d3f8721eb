"""The card (`README.md`) of a reach agent, rendered from its manifest and `metrics.json`.

Every figure in the card comes from the training run or the evaluations recorded in the manifest;
the prose explains the setup, including where SB3 differs from the seed's rl_games configuration.
"""
from __future__ import annotations

import json
from pathlib import Path

SB3_VS_RL_GAMES = """\
- rl_games' `a2c_continuous` shares one MLP trunk between actor and critic; SB3 here uses two
  separate [128, 128, 128] ELU networks (`net_arch = {pi, vf}`).
- rl_games adapts the learning rate to the KL after every minibatch epoch; SB3 has no such hook, so
  `TrainingCallback` applies the same rule (/1.5 above 2x target, x1.5 below target/2) once per
  rollout from SB3's `train/approx_kl`.
- rl_games' fixed-sigma Gaussian, value normalisation, bounds loss and observation running-mean
  normaliser have no SB3 switch: the policy's log-std is a learned parameter, values are not
  normalised, actions are clipped by the env, and observations are normalised with fixed
  statistics sampled from the simulation before training (folded into the ONNX graph).
- Time-limit truncation is bootstrapped with gamma * V(terminal obs) in one batched critic call per
  step (rl_games does it on the GPU tensor; SB3 would call the critic once per env).
- Where Table 3 gives no value we used rl_games' usual ones: 8 mini-epochs, clip 0.2, no entropy
  bonus, grad-norm 1.0, KL target 0.008; `vf_coef` 1.0 stands in for rl_games' critic_coef."""


def folder_text(folder: Path) -> str:
    """The agent folder as the card's commands should name it: `agents/<name>` for a shipped agent in
    this repository, else relative to the current folder (where the recipe wrote it), else absolute."""
    folder = Path(folder).resolve()
    repo = Path(__file__).resolve().parents[2]
    for base in (repo, Path.cwd().resolve()):
        if folder.is_relative_to(base):
            return folder.relative_to(base).as_posix()
    return folder.as_posix()


def write_card(folder: Path) -> None:
    """`README.md` from the manifest and metrics.json: every figure in it comes from the run."""
    from agentpkg.manifests.manifest import load_manifest

    folder = Path(folder)
    where = folder_text(folder)
    m = load_manifest(folder / "agent.toml")
    metrics = json.loads((folder / "metrics.json").read_text())
    t = m.training
    hp = t.hyperparameters
    ports = "\n".join(
        f"| `{p.name}` | {p.role} | {p.type} | {p.shape} | {p.unit} | {p.frame or ''} |" for p in m.ports)
    evals = "\n".join(f"| {e.metric} | {e.value:.4g} | {e.episodes} | {e.where} |" for e in m.evaluation)
    rand = "\n".join(f"| {k.split('.', 1)[1]} | {v} |" for k, v in hp.items() if k.startswith("randomization."))
    core = "\n".join(f"| {k} | {v} |" for k, v in hp.items() if "." not in k)
    task = "\n".join(f"| {k.split('.', 1)[1]} | {v} |" for k, v in hp.items() if k.startswith("task."))
    robot = m.embodiment.robot
    text = f"""# {m.name} {m.version}

{m.description}

A low-level node of the hierarchical cube-stacking stack. Each tick at {m.rate.hz:g} Hz it reads the
arm's state and a goal position and returns joint velocity targets in rad/s for
{m.embodiment.dof} joints ({', '.join(m.embodiment.joints)}). The IK module
(`runtime.logic.ik.IKController`, `--low ik`) has exactly the same ports and can replace it.

    runtime reach --robot {robot} --low {where} --episodes 200 --report {robot}.json
    runtime reach --robot {robot} --low {m.name} --episodes 200   # published: installed from the registry

```python
from agentpkg.runtime.robots import get_robot
from agentpkg.runtime.robots.reach_policy import ReachPolicy
policy = ReachPolicy("{where}/policy.onnx", get_robot("{robot}"))
velocities = policy.act(observation)   # dict: joint_positions, joint_velocities, tcp_position, tcp_z_axis, dt, goal
```

## Ports

The ONNX input `obs` [B, n] is the input ports concatenated in this order; the output `action`
[B, {m.embodiment.dof}] is already in rad/s: the derived features (goal error and tanh(error / 1 cm)),
the fixed normalisation, the clipping to [-1, 1] and the scaling by the velocity limits are folded
into the graph, so `transform = "identity"`.

| port | role | type | shape | unit | frame |
|---|---|---|---|---|---|
{ports}

## Evaluation

Reached = within the distance at the end of the episode (the agent must hold the goal). Physics:
PyBullet DIRECT at 240 Hz, velocity-controlled joints with the rated torques, the policy at 40 Hz
with one physics step of latency, observations from the simulator's state and `dt` from its clock,
goals uniform in the stacking region, each episode starting where the last one ended.

| metric | value | episodes | where |
|---|---|---|---|
{evals}

Time to reach is the first time within 5 mm. ONNX vs SB3 deterministic predict: max |diff|
{metrics['onnx_parity_max_abs']:.2e} (normalised action units, i.e. fractions of the velocity limits).

## Training

`python -m agentpkg.agents.low_reach.train --robot {robot}` (the reach recipe, the same for every arm; `--config seed`
for the seed's Table 3). Config `{t.config}`:
{t.algorithm} ({t.library} {t.library_version}), {t.steps:,} environment steps in {t.wall_time_s:.0f} s
on {t.hardware}; learned from {t.method or 'reward'}; seed {t.seed}; {', '.join(f'{k} {v}' for k, v in t.versions.items())}.
{('Note: ' + t.notes + '.') if t.notes else ''}

The training simulation is the arm's URDF kinematics in numpy, batched over {hp['n_envs']} envs, no
physics engine: at 40 Hz each joint velocity follows its target with a first-order response over
6 substeps (240 Hz), after a random action delay, clipped by a random velocity limit. Our default
config differs from the seed in what the runtime needs: {hp['task.episode_steps']}-step episodes
({hp['task.episode_steps'] / 40:g} s) instead of 16 with no termination on reaching (a bonus for
every step within 5 mm teaches holding), starts at gripper-down poses all over the workspace (so
the previous target is a start) as well as around the ready pose, a two-scale tanh distance term,
a small velocity penalty, and a smaller initial action noise. Training curve: `training_curve.png`.

| hyperparameter | value |
|---|---|
{core}

| task | value |
|---|---|
{task}

| randomization | value |
|---|---|
{rand}

### Where SB3 differs from the seed's rl_games setup

{SB3_VS_RL_GAMES}

## Limits

Goals outside the declared goal range (the stacking region plus 5 cm, up to 10 cm above the lift
height) were never trained. The agent knows nothing of obstacles: the middle level routes moves
(lift, traverse, descend). Tool yaw is left free.
"""
    (folder / "README.md").write_text(text)

"""The batched training simulation for reach agents: arm kinematics only, with domain randomization.

N arms step at once in numpy. There is no physics engine in the loop: the policy runs at 40 Hz,
each policy period is split into `substeps` (6, as physics 240 Hz / controlFrequencyInv 6) in
which every joint velocity follows its target with a first-order response (randomised time
constant), clipped by a randomised velocity limit, after a randomised action delay. Positions
are integrated and clamped to the joint limits; the TCP comes from the URDF's FK.

What is randomised per episode and env (`Randomization`): the joints' response time constants,
velocity-limit scale, the action delay (in physics substeps), the control period jitter; per
step: observation noise on every observed port and on the reported time since the last
observation. `sample_parameters` exposes the draw so that tests can check it varies.

Observations are the raw ports (`reach_policy.INPUT_PORTS` order). `features` appends the goal
error and a saturated fine-scale copy of it; `ReachFeatures` normalises with fixed statistics:
the same arithmetic is folded into the exported ONNX graph.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agentpkg.runtime.robots.ik_solver import solve_ik
from agentpkg.runtime.robots.models import RobotModel
from agentpkg.runtime.robots.reach_policy import RATE_HZ, obs_size

FINE_SCALE = 0.01  # m: the saturated error feature tanh(err / FINE_SCALE) resolves millimetres


@dataclass
class Randomization:
    tau: tuple[float, float] = (0.0, 0.03)  # s, joint velocity response time constant
    tau_zero: float = 0.25  # fraction of envs with an instant response (PyBullet's motors are nearly so)
    vmax_scale: tuple[float, float] = (0.85, 1.0)  # of the nominal velocity limit
    # inclusive range; 6 = one full policy period. Up to 15 (62 ms, 2.5 periods): the loop delay of
    # a 25 ms observation + 25 ms actuation latency in the runtime (docs/robustness.md); was (0, 3)
    delay_substeps: tuple[int, int] = (0, 15)
    period_jitter: float = 0.1  # relative, uniform
    noise_q: float = 0.001  # rad
    noise_qd: float = 0.01  # rad/s
    noise_tcp: float = 0.001  # m
    noise_z: float = 0.005
    noise_dt: float = 0.002  # s

    @classmethod
    def none(cls) -> "Randomization":
        return cls(tau=(0.0, 0.0), tau_zero=1.0, vmax_scale=(1.0, 1.0), delay_substeps=(0, 0), period_jitter=0.0,
                   noise_q=0.0, noise_qd=0.0, noise_tcp=0.0, noise_z=0.0, noise_dt=0.0)


@dataclass
class ReachTask:
    episode_steps: int = 80
    substeps: int = 6
    tolerance: float = 0.005  # m
    terminate_on_reach: bool = False
    dist_reward: float = 2.0
    dist_scales: tuple[float, ...] = (0.2, 0.02)  # m, tanh scales averaged in the distance term
    done_reward: float = 7.5  # on reaching (terminating) or per step within tolerance (holding)
    hold_reward_scale: float = 0.2  # holding: done_reward * scale per step within tolerance
    action_penalty: float = 0.001
    orientation_penalty: float = 5.0
    velocity_penalty: float = 0.0  # on |qd / vmax|^2, damps oscillation while holding
    start_from_workspace: float = 0.8  # fraction of starts at a gripper-down pose in the workspace
    start_noise: float = 0.05  # rad on workspace starts
    ready_noise: float = 0.2  # rad on ready-pose starts
    start_velocity: float = 0.1  # of vmax, std of the initial joint velocities
    goal_margin: float = 0.05
    goal_z_margin: float = 0.1
    randomization: Randomization = field(default_factory=Randomization)


_LIBRARIES: dict[tuple, np.ndarray] = {}


def start_library(model: RobotModel, n: int, seed: int, margin: float, z_margin: float) -> np.ndarray:
    """Gripper-down configurations at random points of the goal box (IK from the ready pose).

    Cached by what the draw depends on (the model may come from a robot file, not a name): every
    simulation of a robot draws its starts from the same library."""
    key = (model.name, str(model.urdf), model.tcp_link, tuple(model.ready), tuple(model.lower), tuple(model.upper),
           model.workspace, n, seed, margin, z_margin)
    if key not in _LIBRARIES:
        if len(_LIBRARIES) >= 8:
            _LIBRARIES.pop(next(iter(_LIBRARIES)))
        _LIBRARIES[key] = _draw_library(model, n, seed, margin, z_margin)
    return _LIBRARIES[key]


def _draw_library(model: RobotModel, n: int, seed: int, margin: float, z_margin: float) -> np.ndarray:
    low, high = model.workspace.goal_box(margin, z_margin)
    points = np.random.default_rng(seed).uniform(low, high, (n, 3))
    q, err, axis_err = solve_ik(model, points, iterations=150)
    q = q[(err < 1e-3) & (axis_err < 1e-3)]
    q.setflags(write=False)
    return q


class BatchedReachSim:
    """N reach episodes stepped together; `step` auto-resets finished envs (like an SB3 VecEnv).

    Change the arm state only through `reset_envs` and `step`: the TCP pose is cached between them.
    """

    def __init__(self, model: RobotModel, n: int, task: ReachTask | None = None, seed: int = 0, stagger: bool = True):
        self.model, self.n = model, n
        self.task = task or ReachTask()
        self.rng = np.random.default_rng(seed)
        self.dof = model.dof
        self.obs_dim = obs_size(self.dof)
        self.period = 1.0 / RATE_HZ
        self.goal_low, self.goal_high = model.workspace.goal_box(self.task.goal_margin, self.task.goal_z_margin)
        self.library = start_library(model, 8192, 1, self.task.goal_margin, self.task.goal_z_margin)
        d = self.dof
        self.q, self.qd, self.goal = np.zeros((n, d)), np.zeros((n, d)), np.zeros((n, 3))
        self.target, self.t = np.zeros((n, d)), np.zeros(n, dtype=np.int64)
        self.older = np.zeros((3, n, d))  # the targets 1, 2 and 3 periods back, for delays past a period
        self.tau, self.vmax, self.delay = np.zeros((n, d)), np.zeros((n, d)), np.zeros(n, dtype=np.int64)
        self.dt_obs = np.full(n, self.period)
        self._fk, self._stale = None, np.zeros(0, dtype=np.int64)
        self.reset_envs(np.arange(n))
        if stagger:  # spread episode phases so that each rollout mixes early and late steps
            self.t[:] = self.rng.integers(0, self.task.episode_steps, n)

    # -- sampling ----------------------------------------------------------------------------
    def sample_parameters(self, k: int) -> dict[str, np.ndarray]:
        r, d, rng = self.task.randomization, self.dof, self.rng
        return {
            "tau": np.where(rng.random((k, 1)) < r.tau_zero, 0.0, rng.uniform(*r.tau, (k, d))),
            "vmax": self.model.velocity_limits * rng.uniform(*r.vmax_scale, (k, d)),
            "delay": rng.integers(r.delay_substeps[0], r.delay_substeps[1] + 1, k),
        }

    def sample_starts(self, k: int) -> np.ndarray:
        task, rng, m = self.task, self.rng, self.model
        from_ws = rng.random(k) < task.start_from_workspace
        q = np.where(
            from_ws[:, None],
            self.library[rng.integers(0, len(self.library), k)] + rng.normal(0, task.start_noise, (k, self.dof)),
            m.ready + rng.uniform(-task.ready_noise, task.ready_noise, (k, self.dof)),
        )
        return np.clip(q, m.lower, m.upper)

    def reset_envs(self, idx: np.ndarray) -> None:
        k = len(idx)
        if k == 0:
            return
        params = self.sample_parameters(k)
        self.tau[idx], self.vmax[idx], self.delay[idx] = params["tau"], params["vmax"], params["delay"]
        self.q[idx] = self.sample_starts(k)
        self.qd[idx] = self.rng.normal(0, self.task.start_velocity, (k, self.dof)) * self.model.velocity_limits
        self.target[idx] = self.qd[idx]
        self.older[:, idx] = self.qd[idx]
        self.goal[idx] = self.rng.uniform(self.goal_low, self.goal_high, (k, 3))
        self.t[idx] = 0
        self.dt_obs[idx] = self.period
        self._stale = np.union1d(self._stale, idx)

    # -- dynamics ----------------------------------------------------------------------------
    def _integrate(self, target: np.ndarray) -> None:
        task, r = self.task, self.task.randomization
        period = self.period * (1.0 + self.rng.uniform(-r.period_jitter, r.period_jitter, self.n)) if r.period_jitter else np.full(self.n, self.period)
        h = (period / task.substeps)[:, None]
        alpha = 1.0 - np.exp(-h / np.maximum(self.tau, 1e-9))
        # a delay of d substeps: at substep s the arm still follows the target of ceil((d - s) / substeps)
        # periods back (0: this period's)
        history = np.concatenate([target[None], self.target[None], self.older[:2]]) if self.delay.max() > task.substeps \
            else None
        rows = np.arange(self.n)
        for s in range(task.substeps):
            if history is None:
                cmd = np.where((s < self.delay)[:, None], self.target, target)
            else:
                back = np.minimum(np.maximum(0, -((s - self.delay) // task.substeps)), 3)
                cmd = history[back, rows]
            cmd = np.clip(cmd, -self.vmax, self.vmax)
            self.qd += (cmd - self.qd) * alpha
            q = self.q + self.qd * h
            clipped = np.clip(q, self.model.lower, self.model.upper)
            self.qd = np.where(clipped != q, 0.0, self.qd)
            self.q = clipped
        self.older = np.concatenate([self.target[None], self.older[:2]])
        self.target = target
        self._fk = None
        self.dt_obs = period

    def tcp(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP position and tool z axis [N, 3] each; FK runs once per state change (it is most of a step)."""
        if self._fk is None:
            pos, rot = self.model.fk(self.q)
            self._fk = (pos, rot[:, :, 2])
        elif len(self._stale):
            pos, rot = self.model.fk(self.q[self._stale])
            self._fk[0][self._stale], self._fk[1][self._stale] = pos, rot[:, :, 2]
        self._stale = np.zeros(0, dtype=np.int64)
        return self._fk

    def observe(self) -> np.ndarray:
        """Raw port vector [N, n] as a sensor would report it (noisy)."""
        r, rng, n = self.task.randomization, self.rng, self.n
        pos, z = self.tcp()
        z_obs = z + rng.normal(0, r.noise_z, z.shape) if r.noise_z else z
        return np.concatenate([
            self.q + rng.normal(0, r.noise_q, self.q.shape) if r.noise_q else self.q,
            self.qd + rng.normal(0, r.noise_qd, self.qd.shape) if r.noise_qd else self.qd,
            pos + rng.normal(0, r.noise_tcp, pos.shape) if r.noise_tcp else pos,
            z_obs / np.linalg.norm(z_obs, axis=1, keepdims=True),
            np.maximum(self.dt_obs + (rng.normal(0, r.noise_dt, n) if r.noise_dt else 0.0), 0.0)[:, None],
            self.goal,
        ], axis=1).astype(np.float32)

    def step(self, action: np.ndarray):
        """Normalised actions [N, dof] in [-1, 1] -> (raw obs, reward, terminated, truncated, info).

        The returned observation of a finished env is already its next episode's first one; the
        finished episode's last observation is `info["terminal_obs"]` (rows of `info["done_idx"]`).
        """
        task = self.task
        a = np.clip(action, -1.0, 1.0)
        self._integrate(a * self.model.velocity_limits)
        pos, z = self.tcp()
        dist = np.linalg.norm(self.goal - pos, axis=1)
        within = dist < task.tolerance
        tilt = np.arccos(np.clip(-z[:, 2], -1.0, 1.0))
        reward = -task.dist_reward * np.mean([np.tanh(dist / s) for s in task.dist_scales], axis=0)
        reward -= task.action_penalty * np.sum(a * a, axis=1)
        reward -= task.orientation_penalty * tilt
        if task.velocity_penalty:
            reward -= task.velocity_penalty * np.sum((self.qd / self.model.velocity_limits) ** 2, axis=1)
        if task.terminate_on_reach:
            reward += task.done_reward * within
            terminated = within
        else:
            reward += task.done_reward * task.hold_reward_scale * within
            terminated = np.zeros(self.n, dtype=bool)
        self.t += 1
        truncated = (self.t >= task.episode_steps) & ~terminated
        done = terminated | truncated
        info = {"distance": dist, "tilt": tilt, "within": within}
        done_idx = np.flatnonzero(done)
        info["done_idx"] = done_idx
        if len(done_idx):
            info["terminal_obs"] = self.observe()[done_idx]
            info["final_distance"] = dist[done_idx]
            info["final_tilt"] = tilt[done_idx]
            self.reset_envs(done_idx)
        return self.observe(), reward.astype(np.float32), terminated, truncated, info


def features(raw: np.ndarray, dof: int) -> np.ndarray:
    """Raw port vectors [B, n] -> policy features: raw ports, goal error, tanh(goal error / FINE_SCALE)."""
    tcp = raw[:, 2 * dof:2 * dof + 3]
    goal = raw[:, -3:]
    err = goal - tcp
    return np.concatenate([raw, err, np.tanh(err / FINE_SCALE)], axis=1).astype(np.float32)


class ReachFeatures:
    """Fixed normalisation of `features`, from a sample of the simulation's own states."""

    def __init__(self, mean: np.ndarray, std: np.ndarray, dof: int):
        self.mean = mean.astype(np.float32)
        self.std = std.astype(np.float32)
        self.dof = dof

    @classmethod
    def fit(cls, model: RobotModel, task: ReachTask, seed: int = 0, n: int = 4096, steps: int = 40) -> "ReachFeatures":
        sim = BatchedReachSim(model, n, task, seed=seed + 7, stagger=False)
        rng = np.random.default_rng(seed + 8)
        rows = [features(sim.observe(), model.dof)]
        for _ in range(steps):
            # Random smooth-ish actions visit the velocities a policy will produce.
            obs, *_ = sim.step(np.clip(rng.normal(0, 0.5, (n, model.dof)), -1, 1))
            rows.append(features(obs, model.dof))
        data = np.concatenate(rows)
        mean, std = data.mean(0), data.std(0)
        dt_col = 2 * model.dof + 6  # the dt column: a nearly constant input must not blow up
        std[dt_col] = max(std[dt_col], 0.005)
        return cls(mean, np.maximum(std, 1e-3), model.dof)

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        return (features(raw, self.dof) - self.mean) / self.std

"""Parity over whole sequences, for a graph that carries state (frame histories, an LSTM).

A policy with state is compared on `envs` parallel sequences of `steps` observations, with
episode starts inside them, as a VecEnv would give them: from real rollouts of the environment
(random actions, its own resets) where it can be made here, else drawn from the ports' spaces
with an episode start at each step with probability 1/20. The reference is Stable-Baselines3
itself: SB3's own `StackedObservations` (what VecFrameStack runs) builds the stacked observations
and `policy.predict(obs, state, episode_start, deterministic=True)` acts; the ONNX graph is fed
its states explicitly and gets them back to zeros in every row whose episode starts, which is
what the policy runner's `reset()` does for a single agent.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from gymnasium import spaces

from agentpkg.client.export.observed import Observed
from agentpkg.client.export.parity import sample_space

START_PROBABILITY = 0.05


@dataclass
class Sequences:
    observations: list[dict[str, np.ndarray]]  # per step: {port: [envs, *port shape]}
    starts: np.ndarray  # [steps, envs] bool; row 0 all True
    source: str  # for the notes: "real rollouts of X" or "sampled"

    @property
    def count(self) -> int:
        return int(self.starts.size)


def sampled(observed: list[Observed], steps: int, envs: int, rng: np.random.Generator) -> Sequences:
    obs = [{o.name: sample_space(o.port_space, envs, rng) for o in observed} for _ in range(steps)]
    starts = rng.random((steps, envs)) < START_PROBABILITY
    starts[0] = True
    return Sequences(obs, starts, "observations sampled from the ports' spaces, episode starts at random")


def rollouts(make, name: str, observed: list[Observed], steps: int, envs: int, seed: int) -> Sequences:
    """Real observations: `envs` environments (`make()` each) stepped with random actions, reset when done."""
    made = [make() for _ in range(envs)]
    try:
        current = [env.reset(seed=seed + i)[0] for i, env in enumerate(made)]
        for i, env in enumerate(made):
            env.action_space.seed(seed + i)
        obs, starts = [], np.zeros((steps, envs), dtype=bool)
        starts[0] = True
        for t in range(steps):
            obs.append(_by_port(observed, current))
            if t + 1 == steps:
                break
            for i, env in enumerate(made):
                current[i], _, terminated, truncated, _ = env.step(env.action_space.sample())
                if terminated or truncated:
                    current[i] = env.reset()[0]
                    starts[t + 1, i] = True
    finally:
        for env in made:
            env.close()
    return Sequences(obs, starts, f"real rollouts of {name} with random actions")


def _by_port(observed: list[Observed], values: list) -> dict[str, np.ndarray]:
    if observed[0].key is None:
        return {observed[0].name: np.stack([np.asarray(v) for v in values])}
    return {o.name: np.stack([np.asarray(v[o.key]) for v in values]) for o in observed}


def reference(model, recurrent: bool, observed: list[Observed], vecnorm, early: set[str], seqs: Sequences) -> np.ndarray:
    """SB3's actions, [steps * envs, ...]: its frame stacking, its transposition, its predict with state."""
    from stable_baselines3.common.vec_env.stacked_observations import StackedObservations

    envs = seqs.starts.shape[1]
    stackers = {o.name: StackedObservations(envs, o.frames, _float(o) if o.name in early
                                            else cast(spaces.Box, o.port_space), "first" if o.axis == 0 else "last")
                for o in observed if o.frames > 1}
    state, actions = None, []
    for t, step in enumerate(seqs.observations):
        seen = {}
        for o in observed:
            value = step[o.name]
            if o.name in early:
                value = _normalise_one(vecnorm, o, value)
            if o.frames > 1:
                infos = [{"terminal_observation": np.zeros(o.port_shape, value.dtype)} if s else {}
                         for s in seqs.starts[t]]
                value = stackers[o.name].reset(value) if t == 0 else stackers[o.name].update(value, seqs.starts[t],
                                                                                             infos)[0]
            seen[o.key] = np.transpose(value, (0, 3, 1, 2)) if o.transpose else value
        obs = seen[None] if observed[0].key is None else seen
        if vecnorm is not None and vecnorm.norm_obs and not early:
            obs = vecnorm.normalize_obs(obs)
        if recurrent:
            action, state = model.policy.predict(obs, state=state, episode_start=seqs.starts[t], deterministic=True)
        else:
            action, _ = model.policy.predict(obs, deterministic=True)
        actions.append(np.asarray(action))
    return np.concatenate(actions)


def _float(o: Observed) -> spaces.Box:
    return spaces.Box(low=-np.inf, high=np.inf, shape=o.port_shape, dtype=np.float32)


def _normalise_one(vecnorm, o: Observed, value: np.ndarray) -> np.ndarray:
    rms = vecnorm.obs_rms if o.key is None else vecnorm.obs_rms[o.key]
    return np.clip((value - rms.mean) / np.sqrt(rms.var + vecnorm.epsilon), -vecnorm.clip_obs,
                   vecnorm.clip_obs).astype(np.float32)


def onnx_sequence(session, io, feeds_for_step, seqs: Sequences) -> np.ndarray:
    """The graph's raw outputs over the sequences, [steps * envs, ...]: states fed back, zeroed where an episode starts."""
    envs = seqs.starts.shape[1]
    carried = {s.input: np.zeros((envs, *s.port["shape"]), dtype=s.port["dtype"]) for s in io.states}
    outs = []
    for t, step in enumerate(seqs.observations):
        for value in carried.values():
            value[seqs.starts[t]] = 0
        result = session.run(io.outputs, {**feeds_for_step(step), **carried})
        outs.append(result[0])
        carried = {s.input: np.array(r) for s, r in zip(io.states, result[1:])}
    return np.concatenate(outs)

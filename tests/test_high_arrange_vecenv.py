"""The batch grid world of agents/high_arrange steps exactly like `runtime.tasks.stacking.grid.transition`.

Random action sequences (biased towards grasp and release so cubes actually move, fall and land in
goal cells) from random standard starts of every goal shape: each step's observation, reward and
termination must equal the pure-Python rules'.
"""
from __future__ import annotations

import numpy as np
import pytest

from agentpkg.agents.high_arrange.vecenv import ArrangeVecEnv, BatchGrid, start_arrays
from agentpkg.runtime.tasks.stacking import grid


def _random_actions(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    actions = rng.integers(0, grid.N_ACTIONS, size=shape)
    pick = rng.random(shape)
    actions[pick < 0.15] = grid.GRASP
    actions[(pick >= 0.15) & (pick < 0.3)] = grid.RELEASE
    return actions


def _parity(starts: list[dict], steps: int, seed: int) -> dict[str, int]:
    rng = np.random.default_rng(seed)
    occ, goal, ee = start_arrays(starts)
    world = BatchGrid(len(starts))
    world.set(np.arange(len(starts)), occ, goal, ee)
    states = [grid.state_from_options(s) for s in starts]
    seen = {"success": 0, "air_release": 0, "placed": 0}
    actions = _random_actions(rng, (steps, len(starts)))
    for t in range(steps):
        reward, success = world.step(actions[t])
        obs = world.observation()
        for i, state in enumerate(states):
            nxt, r, done, info = grid.transition(state, int(actions[t, i]))
            assert np.array_equal(obs[i], grid.observation_of(nxt)), (t, i, starts[i], actions[: t + 1, i])
            assert reward[i] == pytest.approx(r, abs=1e-6), (t, i, starts[i], actions[: t + 1, i])
            assert bool(success[i]) == done, (t, i, starts[i], actions[: t + 1, i])
            seen["success"] += done
            seen["air_release"] += info["event"] == "air_release"
            seen["placed"] += info["placed"] > 0
            states[i] = nxt
    return seen


def test_batch_grid_matches_transition_on_tower_starts():
    starts = grid.standard_starts()
    rng = np.random.default_rng(1)
    sample = [starts[i] for i in rng.choice(len(starts), 200, replace=False)]
    seen = _parity(sample, 60, seed=2)
    assert seen["air_release"] > 0 and seen["placed"] > 0


def test_batch_grid_matches_transition_on_arrange_starts():
    starts = grid.arrange_starts()
    rng = np.random.default_rng(3)
    sample = [starts[i] for i in rng.choice(len(starts), 300, replace=False)]
    seen = _parity(sample, 60, seed=4)
    assert seen["air_release"] > 0 and seen["placed"] > 0 and seen["success"] > 0


def test_vecenv_resets_to_standard_starts_and_truncates():
    starts = grid.arrange_starts()
    env = ArrangeVecEnv(starts, n_envs=16, seed=0)
    obs = env.reset()
    known = {grid.observation_of(grid.state_from_options(s)).tobytes() for s in starts}
    assert all(o.tobytes() in known for o in obs)
    stay = np.full(16, grid.STAY)
    for t in range(grid.MAX_STEPS):
        obs, reward, done, infos = env.step(stay)
    assert done.all() and all(i["TimeLimit.truncated"] for i in infos)
    assert all(o.tobytes() in known for o in obs)  # reset again, to standard starts only


def test_vecenv_draws_only_weighted_starts():
    starts = grid.arrange_starts()
    env = ArrangeVecEnv(starts, n_envs=32, seed=0)
    weights = np.zeros(len(starts))
    weights[[5, 17]] = 1.0
    env.set_weights(weights)
    obs = env.reset()
    allowed = {grid.observation_of(grid.state_from_options(starts[i])).tobytes() for i in (5, 17)}
    assert {o.tobytes() for o in obs} <= allowed
    with pytest.raises(ValueError, match="no start"):
        env.set_weights(np.zeros(len(starts)))

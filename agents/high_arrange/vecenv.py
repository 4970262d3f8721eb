"""A batch of N grid worlds stepped together in numpy: the same rules as `runtime.tasks.stacking.grid.transition`.

Training from reward needs millions of env steps; the pure-Python `transition` (with its
observation) runs ~34k steps/s here, this batch copy ~0.4M as a 64-world VecEnv, 2.3M with 4,096
worlds (medians of 5 interleaved rounds on the shared 2-core machine). It is still the black-box world of the issue: `reset` draws
standard starts only (which ones is the training script's curriculum), `step` applies the rules
and pays the world's reward, and the parity test (tests/test_high_arrange_vecenv.py) steps it
against `grid.transition` on random action sequences from random starts.

A state is kept as what the observation shows: the resting-cube occupancy of the 27 cells (flat
index 9r + 3c + h, the C order of `[r, c, h]`), the EE cell, whether it holds a cube (the held cube
sits in the EE cell and is left out of the cubes channel), the goal-cell mask and the step count.
Cube identity changes neither observation, reward nor termination, so it is not kept.

Imports numpy, gymnasium and SB3's VecEnv base only: no planner, no transition tables.
"""
from __future__ import annotations

from typing import Any, Iterable

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from agentpkg.runtime.tasks.stacking import grid

CELLS = [(r, c, h) for r in range(3) for c in range(3) for h in range(3)]


def _move_table() -> np.ndarray:
    """target[cell, action]: the flat cell a move action reaches, -1 outside the grid or not a move."""
    target = np.full((27, grid.N_ACTIONS), -1, dtype=np.int64)
    for p, (r, c, h) in enumerate(CELLS):
        for a, (dr, dc, dh) in enumerate(grid.MOVES):
            q = (r + dr, c + dc, h + dh)
            if all(0 <= x < 3 for x in q):
                target[p, a + 2] = 9 * q[0] + 3 * q[1] + q[2]
    return target


MOVE_TARGET = _move_table()


def flat(cell: Iterable[int]) -> int:
    r, c, h = (int(x) for x in cell)
    return 9 * r + 3 * c + h


def start_arrays(starts: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(occupancy [S,27] bool, goal mask [S,27] bool, ee [S] int) of reset-option dicts.

    Goes through `grid.state_from_options`, so the starts are validated by the world's own rules
    and both `goal_cells` and the tower shorthand `goal` are accepted.
    """
    occ = np.zeros((len(starts), 27), dtype=bool)
    goal = np.zeros((len(starts), 27), dtype=bool)
    ee = np.zeros(len(starts), dtype=np.int64)
    for i, options in enumerate(starts):
        state = grid.state_from_options(options)
        occ[i, [flat(c) for c in state.cubes]] = True
        goal[i, [flat(c) for c in state.goal_cells]] = True
        ee[i] = flat(state.ee)
    return occ, goal, ee


class BatchGrid:
    """N worlds as arrays; `step(actions)` applies the rules to all of them at once."""

    def __init__(self, n: int):
        self.n = n
        self.occ = np.zeros((n, 27), dtype=bool)
        self.goal = np.zeros((n, 27), dtype=bool)
        self.ee = np.zeros(n, dtype=np.int64)
        self.holding = np.zeros(n, dtype=bool)
        self.t = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)

    def set(self, idx: np.ndarray, occ: np.ndarray, goal: np.ndarray, ee: np.ndarray) -> None:
        self.occ[idx], self.goal[idx], self.ee[idx] = occ, goal, ee
        self.holding[idx] = False
        self.t[idx] = 0

    def potential(self) -> np.ndarray:
        """Resting cubes in goal cells: the world's placement-bonus potential."""
        return (self.occ & self.goal).sum(axis=1)

    def observation(self) -> np.ndarray:
        obs = np.zeros((self.n, 3, 27), dtype=np.float32)
        obs[:, 0] = self.occ
        obs[self._rows, 1, self.ee] = 1.0
        obs[:, 2] = self.goal
        return obs.reshape(self.n, 3, 3, 3, 3)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply one action per world: returns (reward [N] float32, success [N] bool)."""
        a = np.asarray(actions, dtype=np.int64).reshape(self.n)
        rows, ee, occ = self._rows, self.ee, self.occ
        before = self.potential()
        reward = np.full(self.n, grid.STEP_COST, dtype=np.float64)
        h = ee % 3
        # Grasp: empty-handed, on a resting cube, nothing resting on it.
        above_free = np.where(h < 2, ~occ[rows, np.minimum(ee + 1, 26)], True)
        grasp = (a == grid.GRASP) & ~self.holding & occ[rows, ee] & above_free
        occ[rows[grasp], ee[grasp]] = False
        # Release: the cube drops to the lowest free cell of the EE's column (stacks are contiguous).
        release = (a == grid.RELEASE) & self.holding
        column = ee - h
        floor = occ[rows, column].astype(np.int64) + occ[rows, column + 1] + occ[rows, column + 2]
        occ[rows[release], (column + floor)[release]] = True
        reward[release & (floor < h)] += grid.AIR_PENALTY
        self.holding = (self.holding | grasp) & ~release
        # Moves: inside the grid; holding, not into a cell with a resting cube.
        target = MOVE_TARGET[ee, a]
        ok = (target >= 0) & ~(self.holding & occ[rows, np.maximum(target, 0)])
        self.ee = np.where(ok, target, ee)
        placed = self.potential() - before
        success = ~self.holding & ((occ & self.goal).sum(axis=1) == grid.N_CUBES)
        reward += grid.PLACE_BONUS * placed + grid.SUCCESS_BONUS * success
        self.t += 1
        return reward.astype(np.float32), success


class ArrangeVecEnv(VecEnv):
    """SB3 VecEnv over `BatchGrid`: auto-resets finished worlds to a standard start drawn with the
    current `weights` (uniform unless a curriculum sets them), truncates at `grid.MAX_STEPS`."""

    def __init__(self, starts: list[dict[str, Any]], n_envs: int = 64, seed: int = 0,
                 max_steps: int = grid.MAX_STEPS):
        space = spaces.Box(0.0, 1.0, shape=(3, 3, 3, 3), dtype=np.float32)
        self.render_mode = None  # read by VecEnv.__init__; there is nothing to render
        super().__init__(n_envs, space, spaces.Discrete(grid.N_ACTIONS))
        self.start_occ, self.start_goal, self.start_ee = start_arrays(starts)
        self.n_starts = len(starts)
        self.weights = np.full(self.n_starts, 1.0 / self.n_starts)
        self.world = BatchGrid(n_envs)
        self.max_steps = max_steps
        self.rng = np.random.default_rng(seed)
        self.episodes = 0
        self._actions: np.ndarray | None = None

    def set_weights(self, weights: np.ndarray) -> None:
        """Which standard starts resets draw (a curriculum over starts); normalised here."""
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (self.n_starts,) or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
            raise ValueError(f"start weights must be {self.n_starts} finite non-negative numbers, not all 0: "
                             "with no start to draw, reset has nothing to do")
        self.weights = w / w.sum()

    def _draw(self, idx: np.ndarray) -> None:
        pick = self.rng.choice(self.n_starts, size=len(idx), p=self.weights)
        self.world.set(idx, self.start_occ[pick], self.start_goal[pick], self.start_ee[pick])
        self.episodes += len(idx)

    def reset(self) -> np.ndarray:
        self._draw(np.arange(self.num_envs))
        return self.world.observation()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        reward, success = self.world.step(self._actions)
        truncated = ~success & (self.world.t >= self.max_steps)
        done = success | truncated
        obs = self.world.observation()
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        finished = np.flatnonzero(done)
        for i in finished:
            infos[i] = {"terminal_observation": obs[i].copy(), "TimeLimit.truncated": bool(truncated[i]),
                        "is_success": bool(success[i])}
        if len(finished):
            self._draw(finished)
            obs[finished] = self.world.observation()[finished]
        return obs, reward, done, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def seed(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)
        return [seed] * self.num_envs


def greedy_rollout(q_fn, occ: np.ndarray, goal: np.ndarray, ee: np.ndarray,
                   max_steps: int = grid.MAX_STEPS, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Greedy argmax episodes from the given starts in lockstep: (success [S] bool, length [S] int).

    length counts the steps taken until success (max_steps when not solved)."""
    solved = np.zeros(len(occ), dtype=bool)
    lengths = np.full(len(occ), max_steps, dtype=np.int64)
    for lo in range(0, len(occ), chunk):
        hi = min(lo + chunk, len(occ))
        world = BatchGrid(hi - lo)
        world.set(np.arange(hi - lo), occ[lo:hi], goal[lo:hi], ee[lo:hi])
        active = np.ones(hi - lo, dtype=bool)
        for t in range(max_steps):
            actions = np.argmax(q_fn(world.observation()), axis=1)
            _, success = world.step(actions)
            new = success & active
            solved[lo:hi] |= new
            lengths[lo:hi][new] = t + 1
            active &= ~success
            if not active.any():
                break
            # Solved worlds keep stepping (cheaper than compacting); only their first success counts.
    return solved, lengths

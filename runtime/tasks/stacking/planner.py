"""Exact breadth-first planner for the grid world, and `PlannerPolicy`, a logic node with its ports.

The planner enumerates every valid world state up to cube identity (5,580 of them: which cells
hold resting cubes, where the EE is, whether it holds a cube), steps each one through every action
with `runtime.tasks.stacking.grid.transition` (the same rules the env uses), then runs one backward BFS per
goal: the 165 goals of the arrange task (`grid.arrange_goals()`; the first 9 are the towers). The
transition table does not depend on the goal, so it is built once. That gives the exact number of
steps to success from any state, hence the shortest plan from any start in microseconds. It is the test oracle of the env, the yardstick of plan
quality, and can stand in for the learned high level (`PlannerPolicy.act(obs) -> action`).

By default plans never release a cube in the air: the env penalises it and a dropped cube may
topple in the physics world. `GridPlanner(allow_air_release=True)` plans with the unrestricted
rules. Cubes are interchangeable for success, so forgetting their identity loses nothing, and the
canonical state is exactly what the observation shows.

Imports only numpy and runtime.tasks.stacking.grid.
"""
from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np

from agentpkg.runtime.tasks.stacking import grid

Key = tuple[tuple[grid.Cell, ...], grid.Cell, bool]  # (resting cube cells sorted, ee, holding)
GOALS: list[grid.Goal] = grid.arrange_goals()
GOAL_INDEX = {goal: g for g, goal in enumerate(GOALS)}
# The tower goals by table cell (gr, gc), in the same order as GOALS[:9]: TOWERS[g] is GOALS[g]'s column.
TOWERS: list[tuple[int, int]] = list(grid.TABLE)


def canonical(state: grid.GridState) -> Key:
    """The state up to cube identity: what the observation shows."""
    return (tuple(sorted(state.resting())), state.ee, state.held != -1)


def state_of(key: Key, goal: grid.Goal) -> grid.GridState:
    """A GridState for a canonical key; the held cube, if any, gets the last index."""
    resting, ee, holding = key
    cubes = tuple(resting) + ((ee,) if holding else ())
    return grid.GridState(cubes=cubes, ee=ee, held=len(resting) if holding else -1,  # type: ignore[arg-type]
                          goal_cells=grid.goal_of(goal))


def decode_observation(obs: np.ndarray) -> tuple[Key, grid.Goal]:
    """Infer (canonical state, goal cells) from a (3,3,3,3) observation.

    Two cubes in the cubes channel means the third is held at the EE's cell (the env leaves the held
    cube out of that channel); three means the EE is empty.
    """
    obs = np.asarray(obs)
    if obs.shape != (3, grid.SIZE, grid.SIZE, grid.SIZE):
        raise ValueError(f"observation must have shape (3, 3, 3, 3), got {obs.shape}")
    cubes = tuple(sorted(tuple(int(x) for x in cell) for cell in np.argwhere(obs[0] > 0.5)))
    ee_cells = np.argwhere(obs[1] > 0.5)
    goal = tuple(sorted(tuple(int(x) for x in cell) for cell in np.argwhere(obs[2] > 0.5)))
    if len(ee_cells) != 1 or goal not in GOAL_INDEX or len(cubes) not in (2, 3):
        raise ValueError(
            f"observation is not a grid-world state: {len(cubes)} cubes, {len(ee_cells)} EE cells, "
            f"goal cells {[list(c) for c in goal]} (need 2 or 3 cubes, 1 EE cell and three goal cells "
            "forming a stable arrangement)"
        )
    ee = tuple(int(x) for x in ee_cells[0])
    return (cubes, ee, len(cubes) == 2), goal  # type: ignore[return-value]


def _columns(n_cubes: int) -> list[tuple[grid.Cell, ...]]:
    """Every way to stack n cubes into contiguous columns of height <= 3, as sorted cells."""
    layouts = []
    for heights in itertools.product(range(grid.SIZE + 1), repeat=grid.SIZE * grid.SIZE):
        if sum(heights) == n_cubes:
            cells = [(col // 3, col % 3, h) for col, height in enumerate(heights) for h in range(height)]
            layouts.append(tuple(sorted(cells)))
    return layouts


class GridPlanner:
    """Distance-to-success tables over all grid-world states, one per goal (`GOALS`, 165)."""

    def __init__(self, allow_air_release: bool = False):
        self.allow_air_release = allow_air_release
        cells = [(r, c, h) for r in range(3) for c in range(3) for h in range(3)]
        keys: list[Key] = [(layout, ee, False) for layout in _columns(3) for ee in cells]
        keys += [(layout, ee, True) for layout in _columns(2) for ee in cells if ee not in layout]
        self.keys = keys
        self.index = {key: i for i, key in enumerate(keys)}
        n = len(keys)
        # Transitions do not depend on the goal (only rewards do), so one table serves all goals.
        self.next = np.zeros((n, grid.N_ACTIONS), dtype=np.int64)
        self.air = np.zeros((n, grid.N_ACTIONS), dtype=bool)
        for i, key in enumerate(keys):
            state = state_of(key, GOALS[0])
            for a in range(grid.N_ACTIONS):
                nxt, _, _, info = grid.transition(state, a)
                self.next[i, a] = self.index[canonical(nxt)]
                self.air[i, a] = info["event"] == "air_release"
        # Resting cubes in goal cells and success, per goal: the pieces of the reward.
        cell_index = {cell: j for j, cell in enumerate(cells)}
        occupied = np.zeros((n, len(cells)), dtype=np.int64)
        for i, (resting, _, _) in enumerate(keys):
            occupied[i, [cell_index[cell] for cell in resting]] = 1
        goal_mask = np.zeros((len(cells), len(GOALS)), dtype=np.int64)
        for g, goal in enumerate(GOALS):
            goal_mask[[cell_index[cell] for cell in goal], g] = 1
        self.in_goal = occupied @ goal_mask  # (states, goals)
        holding = np.array([key[2] for key in keys])
        self.success = (self.in_goal == 3) & ~holding[:, None]
        self.allowed = np.ones_like(self.air) if allow_air_release else ~self.air
        self.dist = self._bfs()  # (goals, states)

    def _bfs(self) -> np.ndarray:
        """Steps to success for every goal and state (backward BFS over allowed edges); -1 if unreachable.

        All 165 searches run at once, one bit per goal: a state joins layer k + 1 of a goal when some
        allowed action leads into that goal's layer k. One pass per layer is ~29 gathers of
        (states, 21 bytes): 0.27 s here where 165 separate searches took 2.1 s (docs/tasks.md).
        """
        n, n_goals = len(self.keys), len(GOALS)
        dist = np.where(self.success.T, 0, -1).astype(np.int64)
        reached = np.packbits(self.success, axis=1)  # (states, bytes): bit g set once goal g's distance is known
        frontier = reached.copy()
        successor = np.where(self.allowed, self.next, n)  # a forbidden edge leads to an all-zero row
        k = 0
        while True:
            padded = np.vstack([frontier, np.zeros((1, frontier.shape[1]), dtype=np.uint8)])
            frontier = np.bitwise_or.reduce(padded[successor], axis=1) & ~reached
            if not frontier.any():
                return dist
            k += 1
            dist[np.unpackbits(frontier, axis=1, count=n_goals).astype(bool).T] = k
            reached |= frontier

    def distance(self, state: grid.GridState) -> int:
        """Length of the shortest plan from `state` (0 at success)."""
        return int(self.dist[GOAL_INDEX[state.goal_cells], self.index[canonical(state)]])

    def best_action(self, key: Key, goal: grid.Goal) -> int:
        """The lowest-index action on a shortest plan from this state (goal: cells or a tower's (gr, gc))."""
        g, i = GOAL_INDEX[grid.goal_of(goal)], self.index[key]
        d = self.dist[g, i]
        if d <= 0:
            return grid.STAY  # at success nothing is left to do; d < 0 cannot happen (all reach it)
        for a in range(grid.N_ACTIONS):
            if self.allowed[i, a] and self.dist[g, self.next[i, a]] == d - 1:
                return a
        raise AssertionError("BFS tables are inconsistent")  # cannot happen: d came from a successor

    def plan(self, state: grid.GridState) -> list[int]:
        """The shortest action sequence from `state` to success."""
        actions = []
        while not grid.is_success(state):
            a = self.best_action(canonical(state), state.goal_cells)
            actions.append(a)
            state, _, _, _ = grid.transition(state, a)
        return actions


def optimum_summary(starts: list[dict], allow_air_release: bool = False) -> dict:
    """Shortest-plan lengths over a list of starts (`reset(options=...)` dicts, e.g.
    `grid.arrange_starts()` or `grid.standard_starts()`): count, total, mean, min, max, overall and
    per goal shape. Cards and docs quote it so nobody copies these numbers by hand."""
    planner = shared_planner(allow_air_release)
    lengths: dict[str, list[int]] = {}
    for start in starts:
        state = grid.state_from_options(start)
        lengths.setdefault(grid.goal_shape(state.goal_cells), []).append(planner.distance(state))

    def stats(values: list[int]) -> dict:
        return {"starts": len(values), "total": int(sum(values)), "mean": round(sum(values) / len(values), 3),
                "min": int(min(values)), "max": int(max(values))}

    every = [d for values in lengths.values() for d in values]
    return {**stats(every), "by_shape": {shape: stats(lengths[shape]) for shape in grid.SHAPES if shape in lengths}}


@lru_cache(maxsize=2)
def shared_planner(allow_air_release: bool = False) -> GridPlanner:
    """One planner per process: building the tables takes 1-3 s (mostly stepping every state through
    every action; the 165 searches take a fraction of a second)."""
    return GridPlanner(allow_air_release)


class PlannerPolicy:
    """Logic node with the learned high level's ports: occupancy obs (3,3,3,3) -> action index.

    Works from the observation alone (see `decode_observation`), so it can replace the DQN in a stack.
    """

    def __init__(self, allow_air_release: bool = False):
        self.planner = shared_planner(allow_air_release)

    def act(self, observation: np.ndarray) -> int:
        key, goal = decode_observation(observation)
        return self.planner.best_action(key, goal)

"""The discrete 3x3x3 cube world of the high level, shared by training, planner and runtime.

The rules live in one pure function, `transition(state, action)`, so the Gymnasium envs, the
breadth-first planner (`runtime.tasks.stacking.planner`) and the runtime's physics stack all use the same
rules. The envs only add the observation, the 50-step truncation and start-state sampling.

Cells are `(r, c, h)` with r, c, h in {0, 1, 2}; h = 0 is the table. The observation is float32
`[channel, r, c, h]` with channels cubes, end_effector, goal. The cubes channel LEAVES OUT the held
cube: a held cube shows only as the end-effector, which keeps "holding at a cell" and "just
released there" apart. The card `agents/high_stacking/README.md` documents the rules.

A goal is a sorted triple of cells the cubes must fill, any stable arrangement (every cube above
the table rests on a cube): a tower (9 goals), a column of two plus one cube on the table (72) or
three cubes on the table (84), 165 in all (`arrange_goals()`). The tower task (`standard_starts()`,
`GridStackEnv`) is the special case of the arrange task (`arrange_starts()`, `GridArrangeEnv`).

Imports only numpy, gymnasium and the goal kinds' names (`manifests.goals`).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agentpkg.manifests.goals import GOAL_KINDS

Cell = tuple[int, int, int]
Goal = tuple[Cell, Cell, Cell]  # sorted

SIZE = 3
N_CUBES = 3
HOME: Cell = (1, 1, 2)
MAX_STEPS = 50
CHANNELS = ("cubes", "end_effector", "goal")
SHAPES = GOAL_KINDS  # the goal kinds a high-level manifest may declare (manifests/goals.py)

GRASP = 0
RELEASE = 1
N_ACTIONS = 29
MOVES: tuple[tuple[int, int, int], ...] = tuple(itertools.product((-1, 0, 1), repeat=3))
STAY = 2 + 9 * 1 + 3 * 1 + 1  # == 15, the (0, 0, 0) move

# Rewards. Sparse: a small step cost so shorter plans score higher; a bonus whenever a cube comes to
# rest in a goal cell and the same amount back when one is lifted out of it (a potential, so
# picking a cube up and putting it back cannot farm bonuses); a penalty for letting a cube fall; a
# success bonus that dominates everything else.
STEP_COST = -0.05
PLACE_BONUS = 1.0
AIR_PENALTY = -1.0
SUCCESS_BONUS = 10.0

TABLE: list[tuple[int, int]] = [(r, c) for r in range(SIZE) for c in range(SIZE)]


def move_index(dr: int, dc: int, dh: int) -> int:
    """Action index of the move by (dr, dc, dh), each in {-1, 0, 1}."""
    return 2 + 9 * (dr + 1) + 3 * (dc + 1) + (dh + 1)


def action_labels() -> list[str]:
    """The 29 action names, index order: grasp, release, move(dr,dc,dh)..."""
    return ["grasp", "release"] + [f"move({dr},{dc},{dh})" for dr, dc, dh in MOVES]


@dataclass(frozen=True)
class GridState:
    """A full world state. `cubes[i]` is cube i's cell; a held cube's cell is the EE's cell."""

    cubes: tuple[Cell, Cell, Cell]
    ee: Cell
    held: int  # index of the held cube, -1 when the EE is empty
    goal_cells: Goal  # the sorted cells the cubes must fill

    def resting(self) -> list[Cell]:
        """Cells of the cubes that are not held (what the cubes channel shows)."""
        return [cell for i, cell in enumerate(self.cubes) if i != self.held]


def _inside(cell: Cell) -> bool:
    return all(0 <= x < SIZE for x in cell)


def tower_cells(goal: tuple[int, int]) -> Goal:
    """The three cells of the tower on table cell (gr, gc)."""
    return tuple((int(goal[0]), int(goal[1]), h) for h in range(SIZE))  # type: ignore[return-value]


def is_stable(cells) -> bool:
    """Every cell above the table has a cell of the set right under it."""
    return all(cell[2] == 0 or (cell[0], cell[1], cell[2] - 1) in cells for cell in cells)


def goal_shape(cells) -> str:
    """"tower", "column" (two stacked plus one on the table) or "table" (three on the table)."""
    top = max(int(cell[2]) for cell in cells)
    return SHAPES[2 - top]


@lru_cache(maxsize=1)
def _goals() -> tuple[Goal, ...]:
    towers = [tower_cells(t) for t in TABLE]
    columns = [tuple(sorted([(*col, 0), (*col, 1), (*other, 0)])) for col in TABLE for other in TABLE if other != col]
    tables = [tuple((*t, 0) for t in triple) for triple in itertools.combinations(TABLE, N_CUBES)]
    return tuple(towers + columns + tables)  # type: ignore[arg-type]


def arrange_goals() -> list[Goal]:
    """The 165 stable goals, fixed order: 9 towers, 72 column-of-two-plus-one, 84 three-on-table."""
    return list(_goals())


def goal_from_cells(value: Any) -> Goal:
    """Validate goal cells [[r,c,h] x3]: three distinct in-grid cells forming a stable arrangement."""
    try:
        cells = [tuple(int(x) for x in cell) for cell in value]
    except (TypeError, ValueError):
        raise ValueError(f"goal_cells {value!r} must be three [r, c, h] cells") from None
    if len(cells) != N_CUBES or any(len(cell) != 3 for cell in cells):
        raise ValueError(f"goal_cells {value!r} must be three [r, c, h] cells")
    for cell in cells:
        if not _inside(cell):  # type: ignore[arg-type]
            raise ValueError(f"goal cell {list(cell)} is not a cell of the 3x3x3 grid (r, c, h in 0..2)")
    if len(set(cells)) != N_CUBES:
        raise ValueError(f"goal_cells {value!r} repeat a cell: the three goal cells must be distinct")
    for cell in cells:
        if cell[2] > 0 and (cell[0], cell[1], cell[2] - 1) not in cells:
            raise ValueError(f"goal cell {list(cell)} floats: a goal cell above the table needs a goal "
                             "cell right under it (a tower, a column of two plus one, or three on the table)")
    return tuple(sorted(cells))  # type: ignore[return-value]


def goal_of(goal: Any) -> Goal:
    """Goal cells from either form: a tower's table cell (gr, gc) or three [r, c, h] cells."""
    items = list(goal)
    if len(items) == 2 and all(np.ndim(x) == 0 for x in items):
        return tower_cells(tuple(int(x) for x in items))  # type: ignore[arg-type]
    return goal_from_cells(items)


def _in_goal(state: GridState) -> int:
    """Number of resting cubes in goal cells: the potential behind the placement bonus.

    For a tower this is the number of resting cubes in the goal column (cubes stack contiguously).
    """
    return sum(1 for cell in state.resting() if cell in state.goal_cells)


def is_success(state: GridState) -> bool:
    """The resting cubes fill the goal cells and the EE holds none."""
    return state.held == -1 and tuple(sorted(state.cubes)) == state.goal_cells


def transition(state: GridState, action: int) -> tuple[GridState, float, bool, dict[str, Any]]:
    """Apply one action: returns (next state, reward, terminated, info).

    info["event"] is one of "grasp", "release", "air_release", "move", "noop"; a no-op still pays
    the step cost and returns the same state.
    """
    if not 0 <= int(action) < N_ACTIONS:
        raise ValueError(f"action {action!r} is outside 0..{N_ACTIONS - 1}")
    action = int(action)
    cubes = list(state.cubes)
    ee, held, event = state.ee, state.held, "noop"
    reward = STEP_COST
    if action == GRASP:
        if held == -1:
            above = (ee[0], ee[1], ee[2] + 1)
            for i, cell in enumerate(cubes):
                if cell == ee and above not in cubes:
                    held, event = i, "grasp"
                    break
    elif action == RELEASE:
        if held != -1:
            others = [cell for i, cell in enumerate(cubes) if i != held]
            # Stacks are contiguous, so the lowest free cell of a column is its cube count.
            floor = sum(1 for cell in others if cell[:2] == ee[:2])
            cubes[held] = (ee[0], ee[1], floor)
            event = "air_release" if floor < ee[2] else "release"
            if event == "air_release":
                reward += AIR_PENALTY
            held = -1
    else:
        dr, dc, dh = MOVES[action - 2]
        target = (ee[0] + dr, ee[1] + dc, ee[2] + dh)
        if _inside(target):
            if held == -1:
                ee, event = target, "move"
            elif not any(cell == target for i, cell in enumerate(cubes) if i != held):
                ee, event = target, "move"
                cubes[held] = target
    nxt = GridState(cubes=tuple(cubes), ee=ee, held=held, goal_cells=state.goal_cells)  # type: ignore[arg-type]
    placed = _in_goal(nxt) - _in_goal(state)
    reward += PLACE_BONUS * placed
    terminated = is_success(nxt)
    if terminated:
        reward += SUCCESS_BONUS
    return nxt, reward, terminated, {"event": event, "placed": placed, "success": terminated}


def build_observation(cubes: list[Cell] | tuple[Cell, ...], ee: Cell, held: int, goal: Any) -> np.ndarray:
    """The float32 (3, 3, 3, 3) observation `[channel, r, c, h]`; the held cube is left out.

    `goal` is the goal cells, or a tower's table cell (gr, gc) as shorthand.
    """
    obs = np.zeros((3, SIZE, SIZE, SIZE), dtype=np.float32)
    for i, cell in enumerate(cubes):
        if i != held:
            obs[(0, *cell)] = 1.0
    obs[(1, *ee)] = 1.0
    for cell in goal_of(goal):
        obs[(2, *cell)] = 1.0
    return obs


def goal_grid(goal: Any) -> np.ndarray:
    """The float32 (3, 3, 3) grid `[r, c, h]` of a goal's cells: the observation's goal channel alone."""
    out = np.zeros((SIZE, SIZE, SIZE), dtype=np.float32)
    for cell in goal_of(goal):
        out[cell] = 1.0
    return out


def goal_of_grid(values: Any) -> Goal:
    """The goal cells marked (> 0.5) in a (3, 3, 3) grid, validated as `goal_from_cells` does."""
    marked = np.argwhere(np.asarray(values, dtype=float).reshape(SIZE, SIZE, SIZE) > 0.5)
    if len(marked) != N_CUBES:
        raise ValueError(f"a goal grid marks three cells, not {len(marked)}")
    return goal_from_cells(marked.tolist())


def observation_of(state: GridState) -> np.ndarray:
    return build_observation(state.cubes, state.ee, state.held, state.goal_cells)


def standard_starts() -> list[dict[str, Any]]:
    """The 84 x 9 = 756 tower starts: three distinct table cells, a goal column, EE at home.

    Each entry is a `reset(options=...)` dict, in a fixed order (cube triples, then goals).
    """
    return [
        {"cubes": [list(a) for a in triple], "goal": list(goal), "ee": list(HOME)}
        for triple in itertools.combinations(TABLE, N_CUBES)
        for goal in TABLE
    ]


def arrange_starts() -> list[dict[str, Any]]:
    """The 13,776 arrange starts: 84 table placements x 165 goals, less the 84 already solved.

    Each entry is a `reset(options=...)` dict (`cubes`, `goal_cells`, `ee` at home), fixed order
    (cube triples, then goals in `arrange_goals()` order).
    """
    starts = []
    for triple in itertools.combinations(TABLE, N_CUBES):
        placed = tuple((*t, 0) for t in triple)
        for goal in _goals():
            if goal != placed:
                starts.append({"cubes": [list(a) for a in triple], "goal_cells": [list(c) for c in goal],
                               "ee": list(HOME)})
    return starts


def any_starts() -> list[dict[str, Any]]:
    """The 27,060 starts from every stable placement: the 165 stable arrangements (stacked ones too:
    where a goal sequence's later phases start) x the 164 other goals, EE at home, fixed order."""
    return [{"cubes": [list(c) for c in placed], "goal_cells": [list(c) for c in goal], "ee": list(HOME)}
            for placed in _goals() for goal in _goals() if goal != placed]


def _cell(value: Any, what: str) -> Cell:
    cell = tuple(int(x) for x in value)
    if len(cell) == 2:
        cell = (*cell, 0)
    if len(cell) != 3 or not _inside(cell):  # type: ignore[arg-type]
        raise ValueError(f"{what} {list(value)!r} is not a cell of the 3x3x3 grid")
    return cell  # type: ignore[return-value]


def state_from_options(options: dict[str, Any]) -> GridState:
    """Validate a `reset(options=...)` start: cubes [[r,c] or [r,c,h]] x3, goal_cells [[r,c,h]] x3
    or the tower shorthand goal [gr,gc], ee [r,c,h]."""
    has_cells, has_goal = options.get("goal_cells") is not None, options.get("goal") is not None
    if "cubes" not in options or not (has_cells or has_goal):
        raise ValueError("a start needs 'cubes' (three [r, c] or [r, c, h] cells) and 'goal_cells' "
                         "(three [r, c, h] cells) or 'goal' ([gr, gc], a tower)")
    cubes = tuple(_cell(c, "cube") for c in options["cubes"])
    if len(cubes) != N_CUBES or len(set(cubes)) != N_CUBES:
        raise ValueError(f"a start needs three cubes in distinct cells, got {options['cubes']!r}")
    for cell in cubes:
        if cell[2] > 0 and (cell[0], cell[1], cell[2] - 1) not in cubes:
            raise ValueError(f"cube at {list(cell)} floats: a cube above the table must rest on another")
    if has_goal:
        column = tuple(int(x) for x in options["goal"])
        if len(column) != 2 or not all(0 <= x < SIZE for x in column):
            raise ValueError(f"goal {options['goal']!r} is not a table cell [gr, gc]")
        goal = tower_cells(column)  # type: ignore[arg-type]
    if has_cells:
        cells = goal_from_cells(options["goal_cells"])
        if has_goal and cells != goal:  # both given (a report's trial): they must agree
            raise ValueError(f"goal {options['goal']!r} and goal_cells {options['goal_cells']!r} disagree")
        goal = cells
    ee = _cell(options.get("ee", HOME), "ee")
    return GridState(cubes=cubes, ee=ee, held=-1, goal_cells=goal)  # type: ignore[arg-type]


class GridStackEnv(gym.Env):
    """Gymnasium env over `transition`: obs float32 (3,3,3,3), 29 discrete actions, 50-step limit.

    `reset()` samples one of the standard starts: the 756 tower starts (`starts="tower"`, the
    default) or the 13,776 arrange starts (`starts="arrange"`); `reset(options={...})` replays an
    exact start (see `state_from_options`). info carries the event of the step and the full state.
    """

    metadata = {"render_modes": []}

    def __init__(self, max_steps: int = MAX_STEPS, starts: str = "tower"):
        if starts not in ("tower", "arrange"):
            raise ValueError(f"starts {starts!r} is not 'tower' or 'arrange'")
        self.observation_space = spaces.Box(0.0, 1.0, shape=(3, SIZE, SIZE, SIZE), dtype=np.float32)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.max_steps = max_steps
        self._starts = standard_starts() if starts == "tower" else arrange_starts()
        self.state: GridState | None = None
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options:
            self.state = state_from_options(options)
        else:
            start = self._starts[int(self.np_random.integers(len(self._starts)))]
            self.state = state_from_options(start)
        self.steps = 0
        return observation_of(self.state), {"state": self.state}

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        self.state, reward, terminated, info = transition(self.state, int(action))
        self.steps += 1
        truncated = not terminated and self.steps >= self.max_steps
        info["state"] = self.state
        return observation_of(self.state), float(reward), terminated, truncated, info


class GridArrangeEnv(GridStackEnv):
    """The arrange task: `GridStackEnv` whose `reset()` draws from the 13,776 `arrange_starts()`."""

    def __init__(self, max_steps: int = MAX_STEPS):
        super().__init__(max_steps=max_steps, starts="arrange")

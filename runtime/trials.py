"""Episode starts: from a trials file, or drawn reproducibly from a seed.

A trial puts the three cubes on distinct table cells [r, c] and names the goal cells [r, c, h] x3
(any stable arrangement; `goal = [r, c]` is a tower's shorthand); r runs along the robot's +x (away
from its base), c along +y (see `manifests.stack.WorkspaceSpec`).

`random_trials` draws goals of every shape: the shape uniformly (tower, column, table), then a goal
uniformly among that shape's goals, then the cubes uniformly among the 84 table placements that do
not already solve it. So each shape gets a third of the episodes, where drawing uniformly over the
165 goals would give towers only 5%.
"""
from __future__ import annotations

import numpy as np

from manifests.errors import ConfigError, did_you_mean
from manifests.stack import load_trials
from runtime.nodes.base import Episode, Trial
from runtime.worlds import grid

TABLE = grid.TABLE
_BY_SHAPE = {shape: [g for g in grid.arrange_goals() if grid.goal_shape(g) == shape] for shape in grid.SHAPES}


def random_trials(n: int, seed: int, shapes: tuple[str, ...] = grid.SHAPES) -> list[Trial]:
    rng = np.random.default_rng(seed)
    trials = []
    for _ in range(n):
        goals = _BY_SHAPE[shapes[int(rng.integers(len(shapes)))]]
        goal = goals[int(rng.integers(len(goals)))]
        while True:  # at most 1 in 84 placements solves a table goal: redraw it
            cells = sorted(int(i) for i in rng.choice(len(TABLE), size=3, replace=False))
            cubes = tuple(TABLE[i] for i in cells)
            if tuple((*c, 0) for c in cubes) != goal:
                break
        trials.append(Trial(cubes=cubes, goal_cells=goal))
    return trials


def parse_shapes(text: str) -> tuple[str, ...]:
    """`--shapes tower,column`: the goal shapes `random_trials` draws from, validated."""
    shapes = tuple(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
    for shape in shapes:
        if shape not in grid.SHAPES:
            raise ConfigError(f"--shapes: unknown goal shape '{shape[:40]}'{did_you_mean(shape[:40], grid.SHAPES)}; "
                              f"known: {', '.join(grid.SHAPES)}")
    if not shapes:
        raise ConfigError(f"--shapes: name at least one goal shape ({', '.join(grid.SHAPES)})")
    return shapes


def trials_from_file(path) -> list[Trial]:
    return [Trial(cubes=tuple(tuple(c) for c in t.cubes), goal=None if t.goal is None else tuple(t.goal),
                  goal_cells=None if t.goal_cells is None else tuple(tuple(c) for c in t.goal_cells))
            for t in load_trials(path)]


def episodes(trials: list[Trial], seed: int) -> list[Episode]:
    # each episode's own seed (noise in perception, physics jitter) follows from the run's seed
    return [Episode(index=i, trial=t, seed=seed * 100_003 + i) for i, t in enumerate(trials)]

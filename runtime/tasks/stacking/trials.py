"""The stacking task's episode starts: from a trials file, or drawn reproducibly from a seed.

A trial puts the three cubes on distinct table cells [r, c] and names the goal cells [r, c, h] x3
(any stable arrangement; `goal = [r, c]` is a tower's shorthand); r runs along the robot's +x (away
from its base), c along +y (see `runtime.tasks.stacking.schema.WorkspaceSpec`).

`random_trials` draws goals of every shape: the shape uniformly (tower, column, table), then a goal
uniformly among that shape's goals, then the cubes uniformly among the 84 table placements that do
not already solve it. So each shape gets a third of the episodes, where drawing uniformly over the
165 goals would give towers only 5%.

`trials_from_report` reads a run report's trials with the trials file's own model (`TrialSpec`,
at most `MAX_TRIALS`), so a report is checked exactly as a `--trials` file is.
"""
from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

import agentpkg.runtime.tasks.stacking.grid as grid
from agentpkg.manifests.base import validate_or_raise
from agentpkg.manifests.errors import ConfigError, StackError, did_you_mean
from agentpkg.manifests.stack import MAX_TRIALS, at_most
from agentpkg.runtime.tasks.stacking.schema import TrialSpec, load_trials
from agentpkg.runtime.tasks.stacking.trial import Trial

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
    return [trial_of(t) for t in load_trials(path)]


class _ReportEpisode(BaseModel):
    """A report's episode as `--from-report` reads it: its trial, nothing else (the rest is results)."""

    model_config = ConfigDict(extra="ignore")
    trial: TrialSpec

    @field_validator("trial", mode="before")
    @classmethod
    def _without_derived(cls, trial: Any) -> Any:
        # `Trial.to_dict` adds the goal's shape, and a tower's `goal` beside its goal_cells: both follow
        # from goal_cells, which the episode is run from
        if isinstance(trial, dict) and "goal_cells" in trial:
            return {key: value for key, value in trial.items() if key not in ("shape", "goal")}
        return {key: value for key, value in trial.items() if key != "shape"} if isinstance(trial, dict) else trial


class _ReportEpisodes(BaseModel):
    model_config = ConfigDict(extra="ignore")
    episodes: Annotated[list[_ReportEpisode], at_most(MAX_TRIALS, "episodes", "a report may run again, as a "
                                                      "trials file may hold")] = Field(min_length=1, max_length=MAX_TRIALS)


def trials_from_report(report: dict, source: str) -> list[Trial]:
    """The trials of a run report's episodes, validated as a trials file's are, or a `StackError`."""
    checked = validate_or_raise(_ReportEpisodes, report, source, "run report", StackError)
    return [trial_of(episode.trial) for episode in checked.episodes]


def trial_of(spec: TrialSpec) -> Trial:
    return Trial(cubes=tuple(tuple(c) for c in spec.cubes), goal=None if spec.goal is None else tuple(spec.goal),
                 goal_cells=None if spec.goal_cells is None else tuple(tuple(c) for c in spec.goal_cells))

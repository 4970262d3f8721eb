"""The stacking task's episode starts: from a trials file, or drawn reproducibly from a seed.

A trial puts the three cubes on distinct table cells [r, c] and names the goal cells [r, c, h] x3
(any stable arrangement; `goal = [r, c]` is a tower's shorthand); r runs along the robot's +x (away
from its base), c along +y (see `runtime.tasks.stacking.schema.WorkspaceSpec`).

`random_trials` draws goals of every shape: the shape uniformly (tower, column, table), then a goal
uniformly among that shape's goals, then the cubes uniformly among the 84 table placements that do
not already solve it. So each shape gets a third of the episodes, where drawing uniformly over the
165 goals would give towers only 5%. A `--shapes` entry may be a sequence, `tower>table>back`: the
trial draws a goal of each shape in turn (`Trial.then`), each different from the one before, where
`back` is the sequence's first goal again (docs/tasks.md, "Goal sequences").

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
from agentpkg.runtime.tasks.stacking.schema import MAX_PHASES, TrialSpec, load_trials
from agentpkg.runtime.tasks.stacking.trial import Trial

TABLE = grid.TABLE
_BY_SHAPE = {shape: [g for g in grid.arrange_goals() if grid.goal_shape(g) == shape] for shape in grid.SHAPES}
THEN = ">"  # between the phases of a sequence entry of --shapes
BACK = "back"  # a sequence's phase whose goal is its first goal again


def phase_shapes(entry: str) -> tuple[str, ...]:
    """The goal shape of each phase of a `--shapes` entry: "tower>table>back" -> tower, table, tower."""
    parts = entry.split(THEN)
    return tuple(parts[0] if part == BACK else part for part in parts)


def _draw(rng: np.random.Generator, shape: str, unlike: tuple[grid.Goal, ...] = ()) -> grid.Goal:
    goals = _BY_SHAPE[shape]
    while True:  # a phase's goal must differ from its neighbours' (9 towers: 1 redraw in 4 at most)
        goal = goals[int(rng.integers(len(goals)))]
        if goal not in unlike:
            return goal


def random_trials(n: int, seed: int, shapes: tuple[str, ...] = grid.SHAPES) -> list[Trial]:
    """`n` trials; each draws one of `shapes` (`parse_shapes`' entries) uniformly, then its goals."""
    rng = np.random.default_rng(seed)
    trials = []
    for _ in range(n):
        phases = shapes[int(rng.integers(len(shapes)))].split(THEN)
        goal = _draw(rng, phases[0])
        while True:  # at most 1 in 84 placements solves a table goal: redraw it
            cells = sorted(int(i) for i in rng.choice(len(TABLE), size=3, replace=False))
            cubes = tuple(TABLE[i] for i in cells)
            if tuple((*c, 0) for c in cubes) != goal:
                break
        then: list[grid.Goal] = []
        for i, phase in enumerate(phases[1:], start=1):  # after the cubes: a plain shape draws as it always did
            before = then[-1] if then else goal
            # a phase right before a `back` must differ from the first goal too, which comes next
            unlike = (before, goal) if phases[i + 1:i + 2] == [BACK] else (before,)
            then.append(goal if phase == BACK else _draw(rng, phase, unlike))
        trials.append(Trial(cubes=cubes, goal_cells=goal, then=tuple(then)))
    return trials


def parse_shapes(text: str) -> tuple[str, ...]:
    """`--shapes tower,column` or `--shapes 'tower>table>back'`: what `random_trials` draws from, validated.

    Each comma-separated entry is a goal shape or a sequence of them joined by `>`, at most
    `MAX_PHASES` long, where `back` (not first, nor right after the first) repeats the first goal."""
    shapes = tuple(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
    for entry in shapes:
        phases = [phase.strip() for phase in entry.split(THEN)]
        if len(phases) > MAX_PHASES:
            raise ConfigError(f"--shapes: '{entry[:60]}' has {len(phases)} phases; a sequence has at most {MAX_PHASES}")
        for i, shape in enumerate(phases):
            if shape == BACK and i >= 2:
                continue
            if shape == BACK:
                raise ConfigError(f"--shapes: '{entry[:60]}': `{BACK}` repeats the sequence's first goal, so it "
                                  "comes third or later (`tower>table>back`), never first or second")
            if shape not in grid.SHAPES:
                known = (*grid.SHAPES, BACK) if len(phases) > 1 else grid.SHAPES
                raise ConfigError(f"--shapes: unknown goal shape '{shape[:40]}'{did_you_mean(shape[:40], known)}; "
                                  f"known: {', '.join(known)}" + (f" (in '{entry[:60]}')" if len(phases) > 1 else ""))
    if not shapes:
        raise ConfigError(f"--shapes: name at least one goal shape ({', '.join(grid.SHAPES)}), or a sequence "
                          "of them (tower>table>back)")
    return tuple(THEN.join(phase.strip() for phase in entry.split(THEN)) for entry in shapes)


def trials_from_file(path) -> list[Trial]:
    return [trial_of(t) for t in load_trials(path)]


class _ReportEpisode(BaseModel):
    """A report's episode as `--from-report` reads it: its trial, nothing else (the rest is results)."""

    model_config = ConfigDict(extra="ignore")
    trial: TrialSpec

    @field_validator("trial", mode="before")
    @classmethod
    def _without_derived(cls, trial: Any) -> Any:
        # `Trial.to_dict` adds the goals' shapes, and a tower's `goal` beside its goal_cells: they follow
        # from goal_cells and then, which the episode is run from
        if isinstance(trial, dict) and "goal_cells" in trial:
            return {key: value for key, value in trial.items() if key not in ("shape", "shapes", "goal")}
        return {key: value for key, value in trial.items() if key not in ("shape", "shapes")} \
            if isinstance(trial, dict) else trial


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
                 goal_cells=None if spec.goal_cells is None else tuple(tuple(c) for c in spec.goal_cells),
                 then=tuple(tuple(tuple(c) for c in goal) for goal in spec.then))

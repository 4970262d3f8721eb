"""The stacking task's trial: where the three cubes start and which three cells are the goal.

What `Episode.trial` holds in a stacking stack (the core passes it on unread): built from a trials
file's validated `TrialSpec`, drawn by `runtime.trials.random_trials`, or read back from a report
or a reset message by `from_dict`. A trial may name further goals after its first (`then`): the
episode is a sequence of phases, each goal to be built in turn (docs/tasks.md, "Goal sequences").
"""
from __future__ import annotations

from dataclasses import dataclass

import agentpkg.runtime.tasks.stacking.grid as grid
from agentpkg.runtime.tasks.stacking.schema import MAX_PHASES


@dataclass(frozen=True)
class Trial:
    """One episode's start: three table cells [r, c] for the cubes and the three goal cells [r, c, h].

    The goal cells form any stable arrangement (`runtime.tasks.stacking.grid.arrange_goals()`); `goal=(gr, gc)`
    is the shorthand for the tower on that table cell. After construction `goal_cells` is always the
    sorted triple and `goal` is the tower's column for a tower goal, None otherwise. `then`: the goals
    of the later phases, each stable and different from the one before it (sorted triples after
    construction); `goals` is every phase's goal in order.
    """

    cubes: tuple[tuple[int, int], ...]
    goal: tuple[int, int] | None = None
    goal_cells: grid.Goal | None = None
    then: tuple[grid.Goal, ...] = ()

    def __post_init__(self):
        if self.goal_cells is None and self.goal is None:
            raise ValueError("a trial needs goal_cells (three [r, c, h] cells) or goal ([gr, gc], a tower)")
        cells = grid.goal_from_cells(self.goal_cells) if self.goal_cells is not None else grid.tower_cells(self.goal)
        if self.goal_cells is not None and self.goal is not None and grid.tower_cells(self.goal) != cells:
            raise ValueError(f"trial goal {list(self.goal)} and goal_cells {[list(c) for c in cells]} disagree")
        object.__setattr__(self, "goal_cells", cells)
        object.__setattr__(self, "goal", cells[0][:2] if grid.goal_shape(cells) == "tower" else None)
        object.__setattr__(self, "then", sequence_after(cells, self.then))

    @property
    def goals(self) -> tuple[grid.Goal, ...]:
        """Every phase's goal in order: `goal_cells`, then `then`."""
        return (self.goal_cells, *self.then)  # type: ignore[return-value]

    @property
    def shape(self) -> str:
        return grid.goal_shape(self.goal_cells)

    @property
    def shapes(self) -> tuple[str, ...]:
        """Every phase's goal shape in order."""
        return tuple(grid.goal_shape(goal) for goal in self.goals)

    def to_dict(self) -> dict:
        """The report's trial: cubes, goal cells and shape, and for a tower also its `goal` column; a
        sequence adds its later goals (`then`) and every phase's shape (`shapes`, "tower>table>tower")."""
        tower = {"goal": list(self.goal)} if self.goal is not None else {}
        later = {"then": [[list(c) for c in goal] for goal in self.then], "shapes": ">".join(self.shapes)} \
            if self.then else {}
        return {"cubes": [list(c) for c in self.cubes], **tower,
                "goal_cells": [list(c) for c in self.goal_cells], "shape": self.shape, **later}

    @classmethod
    def from_dict(cls, data: dict) -> Trial:
        """The inverse of `to_dict` (also accepts the tower shorthand `goal`)."""
        cubes = tuple(tuple(int(x) for x in c) for c in data["cubes"])
        then = tuple(tuple(tuple(int(x) for x in c) for c in goal) for goal in data.get("then") or ())
        if data.get("goal_cells") is not None:
            return cls(cubes=cubes, goal_cells=tuple(tuple(int(x) for x in c) for c in data["goal_cells"]),
                       then=then)  # type: ignore[arg-type]
        return cls(cubes=cubes, goal=tuple(int(x) for x in data["goal"]), then=then)  # type: ignore[arg-type]


def sequence_after(first: grid.Goal, then) -> tuple[grid.Goal, ...]:
    """The later goals validated (`grid.goal_from_cells`), each different from the one before it, at
    most `MAX_PHASES` goals in all: sorted triples, or a ValueError saying which."""
    goals = tuple(then)
    if len(goals) + 1 > MAX_PHASES:
        raise ValueError(f"a trial has at most {MAX_PHASES} goals (the first and {MAX_PHASES - 1} in `then`), "
                         f"not {len(goals) + 1}")
    checked, before = [], first
    for i, goal in enumerate(goals):
        try:
            cells = grid.goal_from_cells(goal)
        except ValueError as error:
            raise ValueError(f"then[{i}]: {error}") from None
        if cells == before:
            raise ValueError(f"then[{i}]: goal {[list(c) for c in cells]} is the goal before it: each phase's "
                             "goal must differ from the one before (the phase would be done as it begins)")
        checked.append(cells)
        before = cells
    return tuple(checked)

"""The stacking task's trial: where the three cubes start and which three cells are the goal.

What `Episode.trial` holds in a stacking stack (the core passes it on unread): built from a trials
file's validated `TrialSpec`, drawn by `runtime.trials.random_trials`, or read back from a report
or a reset message by `from_dict`.
"""
from __future__ import annotations

from dataclasses import dataclass

import agentpkg.runtime.tasks.stacking.grid as grid


@dataclass(frozen=True)
class Trial:
    """One episode's start: three table cells [r, c] for the cubes and the three goal cells [r, c, h].

    The goal cells form any stable arrangement (`runtime.tasks.stacking.grid.arrange_goals()`); `goal=(gr, gc)`
    is the shorthand for the tower on that table cell. After construction `goal_cells` is always the
    sorted triple and `goal` is the tower's column for a tower goal, None otherwise.
    """

    cubes: tuple[tuple[int, int], ...]
    goal: tuple[int, int] | None = None
    goal_cells: grid.Goal | None = None

    def __post_init__(self):
        if self.goal_cells is None and self.goal is None:
            raise ValueError("a trial needs goal_cells (three [r, c, h] cells) or goal ([gr, gc], a tower)")
        cells = grid.goal_from_cells(self.goal_cells) if self.goal_cells is not None else grid.tower_cells(self.goal)
        if self.goal_cells is not None and self.goal is not None and grid.tower_cells(self.goal) != cells:
            raise ValueError(f"trial goal {list(self.goal)} and goal_cells {[list(c) for c in cells]} disagree")
        object.__setattr__(self, "goal_cells", cells)
        object.__setattr__(self, "goal", cells[0][:2] if grid.goal_shape(cells) == "tower" else None)

    @property
    def shape(self) -> str:
        return grid.goal_shape(self.goal_cells)

    def to_dict(self) -> dict:
        """The report's trial: cubes, goal cells and shape, and for a tower also its `goal` column."""
        tower = {"goal": list(self.goal)} if self.goal is not None else {}
        return {"cubes": [list(c) for c in self.cubes], **tower,
                "goal_cells": [list(c) for c in self.goal_cells], "shape": self.shape}

    @classmethod
    def from_dict(cls, data: dict) -> Trial:
        """The inverse of `to_dict` (also accepts the tower shorthand `goal`)."""
        cubes = tuple(tuple(int(x) for x in c) for c in data["cubes"])
        if data.get("goal_cells") is not None:
            return cls(cubes=cubes, goal_cells=tuple(tuple(int(x) for x in c) for c in data["goal_cells"]))
        return cls(cubes=cubes, goal=tuple(int(x) for x in data["goal"]))

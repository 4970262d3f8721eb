"""The stacking task's tables, as pydantic models: the stack's `[workspace]` and a trials file's `[[trial]]`.

Pure data (it imports only `manifests`): the stack file holds the workspace as an opaque table and
the trials file its trials as opaque tables, and this task validates both (`runtime.tasks`).
Errors read like the stack file's: file, field, what is wrong.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, model_validator

from agentpkg.manifests.base import StrictModel, validate_or_raise
from agentpkg.manifests.errors import StackError
from agentpkg.manifests.stack import MAX_TRIALS, at_most
from agentpkg.manifests.toml_safe import load_toml_file

MAX_PHASES = 8  # goals in one trial, the first and its `then`s (docs/tasks.md, "Goal sequences")
MAX_WORKSPACE_M = 100.0  # table coordinates, pitch, cube size and heights, in metres (docs/manifest.md, "Limits")
Metres = Annotated[float, Field(ge=-MAX_WORKSPACE_M, le=MAX_WORKSPACE_M)]


class WorkspaceSpec(StrictModel):
    """The 3x3x3 stacking grid on the table, in the robot's base_link frame.

    Cell (r, c, h) has its centre at x = center[0] + (r - 1) * pitch, y = center[1] + (c - 1) *
    pitch, z = (h + 0.5) * cube_size: r runs along +x (away from the base), c along +y, h up.
    """

    center: tuple[Metres, Metres] = (0.5, 0.0)
    pitch: float = Field(default=0.1, gt=0, le=MAX_WORKSPACE_M)
    cube_size: float = Field(default=0.05, gt=0, le=MAX_WORKSPACE_M)
    travel_height: float = Field(default=0.25, gt=0, le=MAX_WORKSPACE_M, description="TCP height for traverses (m)")

    @model_validator(mode="after")
    def _cubes_fit(self) -> WorkspaceSpec:
        if self.pitch < self.cube_size * 1.2:
            raise ValueError(f"pitch {self.pitch} m leaves no gap between {self.cube_size} m cubes (use >= 1.2x)")
        if self.travel_height < 3.5 * self.cube_size:
            raise ValueError(f"travel_height {self.travel_height} m does not clear a 3-cube tower")
        return self

    def cell_position(self, r: int, c: int, h: int) -> tuple[float, float, float]:
        return (self.center[0] + (r - 1) * self.pitch, self.center[1] + (c - 1) * self.pitch,
                (h + 0.5) * self.cube_size)


GoalCells = Annotated[list[tuple[int, int, int]], Field(min_length=3, max_length=3)]


def goal_problem(goal: list[tuple[int, int, int]], whole: str, cell: str) -> str | None:
    """What makes three [r, c, h] cells no goal (outside the grid, repeated, floating), or None;
    `whole` and `cell` name the goal and one of its cells in the message."""
    for at in goal:
        if not all(0 <= v <= 2 for v in at):
            return f"{cell} {list(at)} is outside the 3x3x3 grid (r, c and h in 0..2)"
    if len(set(goal)) != 3:
        return f"{whole} {[list(c) for c in goal]} must be three distinct cells"
    for r, c, h in goal:
        if h > 0 and (r, c, h - 1) not in goal:
            return (f"{cell} {[r, c, h]} floats: a goal cell above the table needs a goal cell right "
                    "under it (a tower, a column of two plus one, or three on the table)")
    return None


class TrialSpec(StrictModel):
    """One trial: three cubes on distinct table cells and the goal, either `goal_cells` (three [r, c, h]
    cells forming a stable arrangement: a tower, a column of two plus one, or three on the table) or
    the tower shorthand `goal = [r, c]`; `then`, the goals of later phases, each different from the one
    before (at most `MAX_PHASES` goals in all). The same check as `runtime.tasks.stacking.grid.goal_from_cells`,
    said as a trials file's field problems."""

    cubes: list[tuple[int, int]] = Field(min_length=3, max_length=3)
    goal: tuple[int, int] | None = None
    goal_cells: GoalCells | None = None
    then: Annotated[list[GoalCells], at_most(MAX_PHASES - 1, "goals in `then`", f"a trial may hold (at most "
                                             f"{MAX_PHASES} phases in all)")] = Field(default_factory=list)

    @model_validator(mode="after")
    def _on_the_table(self) -> TrialSpec:
        cells = [tuple(c) for c in self.cubes]
        for cell in [*cells, *([tuple(self.goal)] if self.goal is not None else [])]:
            if not all(0 <= v <= 2 for v in cell):
                raise ValueError(f"cell {list(cell)} is outside the 3x3 table (r and c in 0..2)")
        if len(set(cells)) != 3:
            raise ValueError(f"cubes {self.cubes} must be on three distinct cells")
        if (self.goal is None) == (self.goal_cells is None):
            raise ValueError("a trial needs exactly one of goal_cells = [[r, c, h], [r, c, h], [r, c, h]] "
                             "or goal = [r, c] (a tower)")
        if self.goal_cells is not None:
            goal = [tuple(c) for c in self.goal_cells]
            problem = goal_problem(goal, "goal_cells", "goal cell")
            if problem is not None:
                raise ValueError(problem)
            if sorted(goal) == sorted((r, c, 0) for r, c in cells):
                raise ValueError(f"goal_cells {[list(c) for c in goal]} are where the cubes start: "
                                 "the trial would be solved before it begins")
        before = sorted(tuple(c) for c in self.goal_cells) if self.goal_cells is not None else \
            [(*self.goal, h) for h in range(3)]  # type: ignore[misc]
        for i, later in enumerate(self.then):
            goal = [tuple(c) for c in later]
            problem = goal_problem(goal, f"then[{i}]", f"then[{i}]: goal cell")
            if problem is not None:
                raise ValueError(problem)
            if sorted(goal) == before:
                raise ValueError(f"then[{i}] {[list(c) for c in sorted(goal)]} is the goal before it: each "
                                 "phase's goal must differ from the one before (the phase would be done as it begins)")
            before = sorted(goal)
        return self


class TrialsFile(StrictModel):
    trial: Annotated[list[TrialSpec], at_most(MAX_TRIALS, "trials", "a trials file may hold")] = \
        Field(min_length=1, max_length=MAX_TRIALS)


def load_trials(path: str | Path) -> list[TrialSpec]:
    path = Path(path)
    if not path.is_file():
        raise StackError(f"{path}: no such trials file")
    data, _ = load_toml_file(path, "trials file", StackError)
    return validate_or_raise(TrialsFile, data, str(path), "trials file", StackError).trial

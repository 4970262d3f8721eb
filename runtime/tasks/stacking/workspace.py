"""Where an arm does the stacking task: a robot file's `[workspace]` table and what it gives the arm.

A robot description (`robot.toml`, `runtime.robots.description`) carries its task's table without
reading it: the task registered for it (`runtime.tasks`, this one unless the table says `task =`)
validates it (`RobotWorkspace`) and makes the object the robot model holds (`Workspace`). The
object gives the core what any task's workspace must: the points the arm must reach gripper-down
(`goals`, the robot check), the region the task puts goals in (`task_box`, the reach evaluation)
and that region with a margin (`goal_box`, where reach agents are trained and declared valid).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from agentpkg.manifests.base import StrictModel
from agentpkg.runtime.robots.description import Length


class RobotWorkspace(StrictModel):
    """`[workspace]` of a robot file: the 3x3 stacking grid in base_link."""

    task: Literal["stacking"] = "stacking"
    center: tuple[Length, Length]
    pitch: Annotated[float, Field(gt=0, le=2.0, allow_inf_nan=False)]
    cube_size: Annotated[float, Field(gt=0, le=0.5, allow_inf_nan=False)] = 0.05
    levels: Annotated[int, Field(ge=1, le=10)] = 3
    lift_clearance: Annotated[float, Field(ge=0, le=2.0, allow_inf_nan=False)] = 0.1

    @model_validator(mode="after")
    def _cubes_fit(self) -> RobotWorkspace:
        if self.pitch < self.cube_size * 1.2:
            raise ValueError(f"pitch {self.pitch:g} m leaves no gap between {self.cube_size:g} m cubes (use >= 1.2x)")
        return self


@dataclass(frozen=True)
class Workspace:
    """The 3x3 stacking grid in base_link: cell centres at centre + (i-1, j-1) * pitch, i, j in 0..2.

    Cube centres on level k (0-based) are at z = (k + 0.5) * cube_size; the highest TCP goal the
    task uses is the top of a 3-cube stack plus `lift_clearance`.
    """

    center: tuple[float, float]
    pitch: float
    cube_size: float = 0.05
    levels: int = 3
    lift_clearance: float = 0.1

    @classmethod
    def of(cls, table: RobotWorkspace) -> Workspace:
        return cls(center=(table.center[0], table.center[1]), pitch=table.pitch, cube_size=table.cube_size,
                   levels=table.levels, lift_clearance=table.lift_clearance)

    def cell_position(self, i: int, j: int, level: int = 0) -> np.ndarray:
        return np.array([
            self.center[0] + (i - 1) * self.pitch,
            self.center[1] + (j - 1) * self.pitch,
            (level + 0.5) * self.cube_size,
        ])

    @property
    def z_max(self) -> float:
        return self.levels * self.cube_size + self.lift_clearance

    def goals(self) -> list[tuple[str, np.ndarray]]:
        """Every cube centre of every cell and level, and the lift height above each cell."""
        goals = []
        for i in range(3):
            for j in range(3):
                for k in range(self.levels):
                    goals.append((f"cell ({i}, {j}) level {k}", self.cell_position(i, j, k)))
                top = self.cell_position(i, j, 0)
                top[2] = self.z_max
                goals.append((f"cell ({i}, {j}) lift height", top))
        return goals

    def task_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The region TCP goals of the stacking task fall in: cell centres ± half a cube, cube-centre
        height on the table up to the lift height."""
        half = self.pitch + self.cube_size / 2
        low = np.array([self.center[0] - half, self.center[1] - half, self.cube_size / 2])
        high = np.array([self.center[0] + half, self.center[1] + half, self.z_max])
        return low, high

    def goal_box(self, margin: float = 0.05, z_margin: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """The task's box and a little beyond: where reach agents are trained and declared valid."""
        low, high = self.task_box()
        return low - np.array([margin, margin, 0.0]), high + np.array([margin, margin, z_margin])

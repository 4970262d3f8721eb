"""A task from outside the project, for tests/test_robot_workspace.py: where an arm does it is a box.

Registered like an installed package's task (an `agentpkg.tasks` entry point); its robot files say
`[workspace] task = "boxes"` with the box's corners. What a stack would need of it (its stack
table, trials) is the stacking task's: the tests only load robot files with it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import model_validator

from agentpkg.manifests.base import StrictModel
from agentpkg.runtime.robots.description import Length
from agentpkg.runtime.tasks.stacking import TASK as STACKING


class BoxTable(StrictModel):
    task: Literal["boxes"]
    low: tuple[Length, Length, Length]
    high: tuple[Length, Length, Length]

    @model_validator(mode="after")
    def _ordered(self) -> BoxTable:
        if any(lo >= hi for lo, hi in zip(self.low, self.high)):
            raise ValueError("low must be below high on every axis")
        return self


@dataclass(frozen=True)
class Box:
    low: np.ndarray
    high: np.ndarray

    @classmethod
    def of(cls, table: BoxTable) -> Box:
        return cls(np.array(table.low), np.array(table.high))

    def goals(self) -> list[tuple[str, np.ndarray]]:
        return [("box centre", (self.low + self.high) / 2)]

    def task_box(self) -> tuple[np.ndarray, np.ndarray]:
        return self.low, self.high

    def goal_box(self, margin: float = 0.05, z_margin: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        return self.low - [margin, margin, 0.0], self.high + [margin, margin, z_margin]


TASK = dataclasses.replace(STACKING, name="boxes", summary="reach into a box", robot_workspace=BoxTable,
                           workspace_from_robot=Box.of)

"""The task sequencer: a logic node that hands the stack one goal of the trial's sequence at a time.

At reset it takes the trial's goals (`Trial.goals`: the first and its `then`s) and publishes the
first on `goal_cells`, with `phase` 0. It reads `done` (perception's, with `goal_input = true`:
the cubes fill the goal it was given, nothing held, the gripper open) and moves to the next phase
once `done` has been 1 for `settle_s` without a break, and only if it has seen `done` = 0 since the
last switch: perception's `done` for the old goal may still arrive after a switch, and a phase
whose goal is built the moment it begins cannot happen (a trial's goals differ from their
predecessors). After the last phase it holds that goal; the world's judge ends the episode.

Set `settle_s` above the world's own `settle_s` (docs/tasks.md, "Goal sequences"): the judge must see
each phase's goal standing still for its settle time before the next goal moves a cube.
It steps at its node's `rate_hz` (the stack file's) and publishes both outputs at every step, so a
lost message costs one period.
"""
from __future__ import annotations

import numpy as np

from agentpkg.manifests.ports import Port
from agentpkg.runtime.nodes.base import Episode, Node, NodeContext
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.high_ports import DONE, GOAL_CELLS
from agentpkg.runtime.tasks.stacking.schema import MAX_PHASES
from agentpkg.runtime.worlds.scene import params_with_defaults

DEFAULTS = {"settle_s": 1.0}
PHASE = Port(name="phase", role="observation", type="index", shape=[1], dtype="int64", unit="1", n=MAX_PHASES,
             range=(0.0, float(MAX_PHASES - 1)), description="the phase whose goal goal_cells holds: 0 first")


class TaskSequencer(Node):
    def __init__(self, context: NodeContext):
        super().__init__(context)
        self.params = params_with_defaults(context.name, context.params, DEFAULTS)
        self.inputs = {"done": DONE}
        self.outputs = {"goal_cells": GOAL_CELLS, "phase": PHASE}
        self.goals: tuple[grid.Goal, ...] = ()
        self.phase = 0
        self._done_since: float | None = None
        self._seen_not_done = False

    def reset(self, episode: Episode) -> dict[str, np.ndarray]:
        self.goals = episode.trial.goals
        self.phase = 0
        self._done_since, self._seen_not_done = None, False
        return self._outputs()

    def _outputs(self) -> dict[str, np.ndarray]:
        return {"goal_cells": grid.goal_grid(self.goals[self.phase]), "phase": np.array([self.phase], dtype=np.int64)}

    def step(self, t: float, inputs: dict[str, np.ndarray], new: frozenset[str]) -> dict[str, np.ndarray]:
        done = "done" in inputs and float(np.asarray(inputs["done"]).reshape(-1)[0]) >= 0.5
        if not done:
            self._done_since, self._seen_not_done = None, True
        elif self._seen_not_done and self.phase < len(self.goals) - 1:
            if self._done_since is None:
                self._done_since = t
            if t - self._done_since >= self.params["settle_s"] - 1e-9:
                self.phase += 1
                self._done_since, self._seen_not_done = None, False
        return self._outputs()


def make(context: NodeContext) -> TaskSequencer:
    return TaskSequencer(context)

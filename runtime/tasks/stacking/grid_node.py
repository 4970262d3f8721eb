"""The discrete grid world as a stack world: the high level alone, on the exact rules.

Outputs `occupancy` and `step_done` (after reset and after every action), and `goal_cells` (the
trial's first goal, at reset); input `action`. One tick is one decision opportunity; the episode
ends on success or after `max_steps` (50) actions. A trial with a goal sequence (`Trial.then`) is
played phase by phase: the action that builds a phase's goal brings in the next phase's (its
occupancy shows the new goal), each phase with its own `max_steps`, and the episode succeeds when
the last is built.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from agentpkg.runtime.nodes.base import Episode, NodeContext, WorldNode
from agentpkg.runtime.registry_nodes import WorldInfo
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.high_ports import ACTION, GOAL_CELLS, OCCUPANCY, STEP_DONE

_DONE = np.ones(1, dtype=np.float32)


class GridWorld(WorldNode):
    def __init__(self, context: NodeContext):
        super().__init__(context)
        self.inputs = {"action": ACTION}
        self.outputs = {"occupancy": OCCUPANCY, "step_done": STEP_DONE, "goal_cells": GOAL_CELLS}
        self.max_steps = int(context.params.get("max_steps", grid.MAX_STEPS))
        self.state: grid.GridState | None = None
        self.goals: tuple[grid.Goal, ...] = ()
        self.phase = 0
        self.actions = 0

    def reset(self, episode: Episode):
        trial = episode.trial
        self.state = grid.state_from_options({"cubes": [list(c) for c in trial.cubes],
                                              "goal_cells": [list(c) for c in trial.goal_cells]})
        self.goals, self.phase = trial.goals, 0
        self.actions = 0
        return {"occupancy": grid.observation_of(self.state), "step_done": _DONE,
                "goal_cells": grid.goal_grid(trial.goal_cells)}

    def step(self, t, inputs, new):
        if "action" not in new:
            return {}
        self.state, _, _, _ = grid.transition(self.state, int(np.asarray(inputs["action"]).reshape(-1)[0]))
        self.actions += 1
        if grid.is_success(self.state) and self.phase < len(self.goals) - 1:
            self.phase += 1
            self.state = dataclasses.replace(self.state, goal_cells=self.goals[self.phase])
            self.actions = 0
        return {"occupancy": grid.observation_of(self.state), "step_done": _DONE}

    def status(self):
        if grid.is_success(self.state):
            return True, None
        if self.actions >= self.max_steps:
            reason = f"episode step limit {self.max_steps} reached without filling the goal cells"
            if len(self.goals) > 1:
                shape = grid.goal_shape(self.goals[self.phase])
                reason = f"phase {self.phase + 1} of {len(self.goals)} ({shape}) not done: {reason}"
            return False, reason
        return None


def make(context: NodeContext) -> GridWorld:
    return GridWorld(context)


WORLD = WorldInfo(make)  # cells, not bodies: nothing to drop, weigh or push

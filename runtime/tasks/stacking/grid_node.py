"""The discrete grid world as a stack world: the high level alone, on the exact rules.

Outputs `occupancy` and `step_done` (after reset and after every action); input `action`. One tick
is one decision opportunity; the episode ends on success or after `max_steps` (50) actions.
"""
from __future__ import annotations

import numpy as np

from agentpkg.runtime.nodes.base import Episode, NodeContext, WorldNode
from agentpkg.runtime.registry_nodes import WorldInfo
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.high_ports import ACTION, OCCUPANCY, STEP_DONE

_DONE = np.ones(1, dtype=np.float32)


class GridWorld(WorldNode):
    def __init__(self, context: NodeContext):
        super().__init__(context)
        self.inputs = {"action": ACTION}
        self.outputs = {"occupancy": OCCUPANCY, "step_done": STEP_DONE}
        self.max_steps = int(context.params.get("max_steps", grid.MAX_STEPS))
        self.state: grid.GridState | None = None
        self.actions = 0

    def reset(self, episode: Episode):
        trial = episode.trial
        self.state = grid.state_from_options({"cubes": [list(c) for c in trial.cubes],
                                              "goal_cells": [list(c) for c in trial.goal_cells]})
        self.actions = 0
        return {"occupancy": grid.observation_of(self.state), "step_done": _DONE}

    def step(self, t, inputs, new):
        if "action" not in new:
            return {}
        self.state, _, _, _ = grid.transition(self.state, int(np.asarray(inputs["action"]).reshape(-1)[0]))
        self.actions += 1
        return {"occupancy": grid.observation_of(self.state), "step_done": _DONE}

    def status(self):
        if grid.is_success(self.state):
            return True, None
        if self.actions >= self.max_steps:
            return False, f"episode step limit {self.max_steps} reached without filling the goal cells"
        return None


def make(context: NodeContext) -> GridWorld:
    return GridWorld(context)


WORLD = WorldInfo(make)  # cells, not bodies: nothing to drop, weigh or push

"""The breadth-first planner as a high-level logic node, with the DQN agent's ports.

It stands in for the learned high level the way the IK module stands in for the reach agent:
`logic = "planner"` in a stack, with no other change.
"""
from __future__ import annotations

import numpy as np

from agentpkg.runtime.nodes.base import Node, NodeContext
from agentpkg.runtime.tasks.stacking.high_ports import ACTION, OCCUPANCY
from agentpkg.runtime.tasks.stacking.planner import PlannerPolicy


class PlannerNode(Node):
    def __init__(self, context: NodeContext):
        super().__init__(context)
        self.inputs = {"occupancy": OCCUPANCY}
        self.outputs = {"action": ACTION}
        self._policy: PlannerPolicy | None = None

    def step(self, t, inputs, new):
        if self._policy is None:  # building the tables takes 1-3 s: not at `check` time
            self._policy = PlannerPolicy(bool(self.context.params.get("allow_air_release", False)))
        return {"action": np.array([self._policy.act(inputs["occupancy"])], dtype=np.int64)}


def make(context: NodeContext) -> PlannerNode:
    return PlannerNode(context)

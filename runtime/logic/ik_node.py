"""The IK module as a stack node (`logic = "ik"`): the reach agents' ports, an IK controller inside.

Swapping `agent = "low_reach_<robot>@^1"` for `logic = "ik"` changes nothing else in a stack: the
ports are the same (`runtime.robots.reach_policy.reach_ports`) and so are the wires.
"""
from __future__ import annotations

from agentpkg.manifests.errors import StackError
from agentpkg.manifests.ports import Port
from agentpkg.manifests.problems import Where
from agentpkg.runtime.logic.ik import IKController, ik_ports
from agentpkg.runtime.nodes.base import Node, NodeContext


class IKNode(Node):
    def __init__(self, context: NodeContext):
        super().__init__(context)
        if not context.robot:
            raise StackError(f"nodes.{context.name}: the ik node needs a world with a robot",
                             where=Where(node=context.name))
        ports = [Port(**p) for p in ik_ports(context.robot)]
        self.inputs = {p.name: p for p in ports if p.role != "action"}
        self.action = next(p for p in ports if p.role == "action")
        self.outputs = {self.action.name: self.action}
        options = {k: context.params[k] for k in ("gain", "speed_fraction", "iterations") if k in context.params}
        self.controller = IKController(context.robot, **options)

    def reset(self, episode):
        self.controller.reset()
        return {}

    def step(self, t, inputs, new):
        if len(inputs) < len(self.inputs):
            return {}  # no goal or state yet
        return {self.action.name: self.controller.act(inputs)}


def make(context: NodeContext) -> IKNode:
    return IKNode(context)

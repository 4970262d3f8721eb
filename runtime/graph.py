"""Building a stack's nodes and wires from a stack file and its resolved agents.

`build_stack` makes every node (cheaply: no simulator starts, no ONNX session opens) so that
`runtime check` can read their ports, and `runtime run` can then reset and step them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from manifests.stack import WORLD, StackFile
from runtime.nodes.agent_node import AgentNode, ResolvedAgent
from runtime.nodes.base import Node, NodeContext, WorldNode
from runtime.registry_nodes import NODE_GROUP, WORLD_GROUP, make_node


@dataclass
class BuiltStack:
    stack: StackFile
    world: WorldNode
    nodes: dict[str, Node]  # in stack-file order, the world excluded
    agents: dict[str, ResolvedAgent] = field(default_factory=dict)  # node name -> agent

    def node(self, name: str) -> Node:
        return self.world if name == WORLD else self.nodes[name]

    def all_nodes(self) -> dict[str, Node]:
        return {WORLD: self.world, **self.nodes}

    def close(self) -> None:
        for node in self.all_nodes().values():
            node.close()


def sensor_hz(stack: StackFile) -> float:
    """The world publishes its state as often as its fastest periodic consumer needs it."""
    if stack.world.sensor_hz:
        return stack.world.sensor_hz
    rates = [n.rate_hz for n in stack.nodes.values() if n.rate_hz]
    return max(rates) if rates else stack.world.physics_hz


def build_stack(stack: StackFile, agents: dict[str, ResolvedAgent], gui: bool = False) -> BuiltStack:
    def context(name: str, params: dict, rate_hz: float | None) -> NodeContext:
        return NodeContext(name=name, params=dict(params), rate_hz=rate_hz, physics_hz=stack.world.physics_hz,
                           robot=stack.world.robot, workspace=stack.workspace, gui=gui)

    world_params = {"sensor_hz": sensor_hz(stack), **stack.episode, **stack.world.params}
    world = make_node(WORLD_GROUP, stack.world.kind, context(WORLD, world_params, None), "world.kind")
    nodes: dict[str, Node] = {}
    for name, spec in stack.nodes.items():
        ctx = context(name, spec.params, spec.rate_hz)
        if spec.agent:
            nodes[name] = AgentNode(ctx, agents[name])
        else:
            nodes[name] = make_node(NODE_GROUP, spec.logic, ctx, f"nodes.{name}.logic")
    return BuiltStack(stack=stack, world=world, nodes=nodes, agents=dict(agents))

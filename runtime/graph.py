"""Building a stack's nodes and wires from a stack file and its resolved agents.

`build_stack` makes every node (cheaply: no simulator starts, no ONNX session opens) so that
`runtime check` can read their ports, and `runtime run` can then reset and step them. Given a
`problems` list, it builds every node it can and records why each other one could not be built,
so one refusal names all of them (`runtime.session.load`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from agentpkg.manifests.errors import AgentpkgError
from agentpkg.manifests.stack import WORLD, StackFile
from agentpkg.runtime.nodes.agent_node import AgentNode, ResolvedAgent
from agentpkg.runtime.nodes.base import Node, NodeContext, WorldNode
from agentpkg.runtime.registry_nodes import NODE_GROUP, WORLD_GROUP, make_node
from agentpkg.runtime.tasks import task_of


@dataclass
class BuiltStack:
    stack: StackFile
    world: WorldNode | None  # None only in a stack being checked whose world could not be built
    nodes: dict[str, Node]  # in stack-file order, the world excluded
    agents: dict[str, ResolvedAgent] = field(default_factory=dict)  # node name -> agent (built nodes only)

    def node(self, name: str) -> Node:
        return self.world if name == WORLD else self.nodes[name]

    def all_nodes(self) -> dict[str, Node]:
        return {**({WORLD: self.world} if self.world is not None else {}), **self.nodes}

    def close(self) -> None:
        for node in self.all_nodes().values():
            node.close()


def sensor_hz(stack: StackFile) -> float:
    """The world publishes its state as often as its fastest periodic consumer needs it."""
    if stack.world.sensor_hz:
        return stack.world.sensor_hz
    rates = [n.rate_hz for n in stack.nodes.values() if n.rate_hz]
    return max(rates) if rates else stack.world.physics_hz


def build_stack(stack: StackFile, agents: dict[str, ResolvedAgent], gui: bool = False,
                problems: list[tuple[str, AgentpkgError]] | None = None) -> BuiltStack:
    """Every node of the stack. With `problems`, a node that cannot be built is left out and
    `(node, error)` appended instead of raising; so is an agent node whose agent is not in `agents`
    (its resolution already failed and was reported). The nodes get the workspace table as the stack's
    task validated it; with `problems`, a table the task refuses (the stack file's stage says why:
    `runtime.session.load`) gives them the task's defaults instead."""
    def context(name: str, params: dict, rate_hz: float | None) -> NodeContext:
        return NodeContext(name=name, params=dict(params), rate_hz=rate_hz, physics_hz=stack.world.physics_hz,
                           robot=stack.world.robot, workspace=workspace, gui=gui)

    def build(name: str, make):
        if problems is None:
            return make()
        try:
            return make()
        except AgentpkgError as error:
            problems.append((name, error))
            return None

    task = task_of(stack)
    try:
        workspace = task.workspace_of(stack, f"stack '{stack.name}'")
    except AgentpkgError:
        if problems is None:
            raise
        workspace = task.workspace()
    world_params = {"sensor_hz": sensor_hz(stack), **stack.episode, **stack.world.params}
    world = build(WORLD, lambda: make_node(WORLD_GROUP, stack.world.kind, context(WORLD, world_params, None),
                                           "world.kind"))
    nodes: dict[str, Node] = {}
    for name, spec in stack.nodes.items():
        ctx = context(name, spec.params, spec.rate_hz)
        if spec.agent:
            if name in agents or problems is None:
                node = build(name, lambda: AgentNode(ctx, agents[name]))
            else:
                node = None
        else:
            node = build(name, lambda: make_node(NODE_GROUP, spec.logic, ctx, f"nodes.{name}.logic"))
        if node is not None:
            nodes[name] = node
    return BuiltStack(stack=stack, world=world, nodes=nodes, agents={n: a for n, a in agents.items() if n in nodes})

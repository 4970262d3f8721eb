"""Finding node implementations: worlds and logic nodes are Python entry points, not packages.

Logic nodes are code, so they never come from the registry: they are callables that agentpkg ships
or that a pip-installed package exposes under the entry-point group `agentpkg.nodes` (worlds under
`agentpkg.worlds`). A stack names them (`logic = "ik"`, `kind = "pybullet"`); each entry point is a
factory `make(context: NodeContext) -> Node`.
"""
from __future__ import annotations

from importlib.metadata import entry_points
from typing import Callable

from manifests.errors import StackError, did_you_mean
from manifests.problems import Where
from runtime.nodes.base import Node, NodeContext

NODE_GROUP = "agentpkg.nodes"
WORLD_GROUP = "agentpkg.worlds"


def _factories(group: str) -> dict[str, Callable[[NodeContext], Node]]:
    return {ep.name: ep for ep in entry_points(group=group)}


def make_node(group: str, name: str, context: NodeContext, where: str) -> Node:
    factories = _factories(group)
    if name not in factories:
        raise StackError(
            f"{where}: no {'world' if group == WORLD_GROUP else 'logic node'} named '{name}'"
            f"{did_you_mean(name, factories)}",
            hint=f"Known: {', '.join(sorted(factories))}. Packages add more under the entry-point group '{group}'.",
            where=Where(node=context.name),
        )
    return factories[name].load()(context)


def known(group: str) -> list[str]:
    return sorted(_factories(group))

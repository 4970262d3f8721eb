"""Finding node implementations: worlds and logic nodes are Python entry points, not packages.

Logic nodes are code, so they never come from the registry: they are callables that agentpkg ships
or that a pip-installed package exposes under the entry-point group `agentpkg.nodes` (worlds under
`agentpkg.worlds`). A stack names them (`logic = "ik"`, `kind = "pybullet"`); each entry point is a
factory `make(context: NodeContext) -> Node`. A world's may be a `WorldInfo`, a factory that also
says what the world supports (`world_info`), so a command asks it rather than its kind's name.
"""
from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Callable

from agentpkg.manifests.errors import StackError, did_you_mean
from agentpkg.manifests.problems import Where
from agentpkg.runtime.nodes.base import Node, NodeContext

NODE_GROUP = "agentpkg.nodes"
WORLD_GROUP = "agentpkg.worlds"


@dataclass(frozen=True)
class WorldInfo:
    """A world kind's entry point: its factory, and what the world supports.

    `perturbations`: the perturbations (keys of `runtime.perturb.STANDARD`) the world itself applies
    to its bodies (a drop, a cube's mass, friction, a push); those on messages (noise, latency) are
    the scheduler's and run with any world. A plain factory under the group supports none.
    """

    make: Callable[[NodeContext], Node]
    perturbations: frozenset[str] = frozenset()

    def __call__(self, context: NodeContext) -> Node:
        return self.make(context)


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


def world_info(kind: str) -> WorldInfo:
    """What the world registered as `kind` supports (nothing beyond stepping for a plain factory)."""
    factories = _factories(WORLD_GROUP)
    if kind not in factories:
        raise StackError(f"world: no world named '{kind}'{did_you_mean(kind, factories)}",
                         hint=f"Known: {', '.join(sorted(factories))}. Packages add more under the entry-point "
                              f"group '{WORLD_GROUP}'.")
    found = factories[kind].load()
    return found if isinstance(found, WorldInfo) else WorldInfo(found)


def known(group: str) -> list[str]:
    return sorted(_factories(group))

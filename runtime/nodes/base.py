"""The node interface every part of a stack implements: worlds, perception, logic and agents.

A node declares typed input and output ports (`manifests.ports.Port`) and has an explicit step:
`step(t, inputs, new) -> outputs`. `inputs` holds the latest value on every wired input that has
had a message (an input nobody has published to yet is absent), `new` the names of inputs that
received a message since the node's last step, and the returned dict holds
only the outputs the node publishes now (a message each). A node knows nothing of the transport:
the in-process scheduler and the one-process-per-node transport run the same classes.

Rates live in the stack file, never in a node: the scheduler calls `step` when the node is due
(its `rate_hz`) or, for event-driven nodes, when its trigger input receives a truthy message.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from manifests.ports import Port
from manifests.stack import WorkspaceSpec


class EpisodeFailure(Exception):
    """Raised by a node's step to end the episode cleanly with `reason` (the run goes on)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Trial:
    """One episode's start: three table cells [r, c] for the cubes and the goal column [r, c]."""

    cubes: tuple[tuple[int, int], ...]
    goal: tuple[int, int]

    def to_dict(self) -> dict:
        return {"cubes": [list(c) for c in self.cubes], "goal": list(self.goal)}


@dataclass
class Episode:
    index: int
    trial: Trial
    seed: int


@dataclass
class NodeContext:
    """What a node is told about its place in the stack when it is built."""

    name: str
    params: dict[str, Any] = field(default_factory=dict)
    rate_hz: float | None = None
    physics_hz: float = 240.0
    robot: str | None = None
    workspace: WorkspaceSpec | None = None
    gui: bool = False


class Node:
    """Base class: subclasses set `inputs` / `outputs` in `__init__` and implement `step`."""

    inputs: dict[str, Port]
    outputs: dict[str, Port]

    def __init__(self, context: NodeContext):
        self.context = context
        self.inputs = {}
        self.outputs = {}

    @property
    def name(self) -> str:
        return self.context.name

    def reset(self, episode: Episode) -> dict[str, np.ndarray]:
        """Prepares for an episode; returns the outputs to publish before the first step."""
        return {}

    def step(self, t: float, inputs: dict[str, np.ndarray], new: frozenset[str]) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def close(self) -> None:
        """Releases resources (simulator connections, sessions)."""


class WorldNode(Node):
    """A world steps the simulation once per scheduler tick and judges the episode."""

    def status(self) -> tuple[bool, str | None] | None:
        """None while the episode runs; (success, failure reason) once it is over."""
        raise NotImplementedError

    def completing(self) -> bool:
        """True while the task looks done and the world is waiting out its settle time.

        The scheduler asks event-driven decision nodes (the high level) for no new decisions then,
        as in training, where the episode ends at the goal state and the policy never acts on it.
        A PyBullet world returns True while the tower stands complete and the gripper is open.
        """
        return False

    @property
    def tick_hz(self) -> float:
        """Ticks per simulated second (the physics rate)."""
        return self.context.physics_hz

    def frame(self) -> np.ndarray | None:
        """An RGB image of the scene for GIFs, or None if the world has no camera."""
        return None

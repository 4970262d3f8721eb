"""The node interface every part of a stack implements: worlds, perception, logic and agents.

A node declares typed input and output ports (`manifests.ports.Port`) and has an explicit step:
`step(t, inputs, new) -> outputs`. `inputs` holds the latest value on every wired input that has
had a message (an input nobody has published to yet is absent), `new` the names of inputs that
received a message since the node's last step, and the returned dict holds
only the outputs the node publishes now (a message each). A node knows nothing of the transport:
the in-process scheduler and the one-process-per-node transport run the same classes.

Rates live in the stack file, never in a node: the scheduler calls `step` when the node is due
(its `rate_hz`) or, for event-driven nodes, when its trigger input receives a truthy message.

Nothing here knows the task: an episode's `trial` and a node's `workspace` are the stack's task's
objects (`runtime.tasks`), validated by the task and passed on unread.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agentpkg.manifests.ports import Port


class Packed(dict):
    """Outputs that are all float32 views of one `buffer`, in this dict's order: the bus checks the
    whole buffer against the ports' bounds in one pass (a publish of 7 ports, one check). `layout`,
    when the publisher has one, is the same object at every publish: the bus finds its check by it."""

    __slots__ = ("buffer", "layout")

    def __init__(self, buffer: np.ndarray, parts: dict[str, np.ndarray], layout: "Layout | None" = None):
        super().__init__(parts)
        self.buffer = buffer
        self.layout = layout


class Layout:
    """Ports laid end to end in one buffer, in order: `pack(buffer)` gives a `Packed` of their views."""

    def __init__(self, shapes: dict[str, tuple[int, ...]]):
        self.parts, offset = [], 0
        for name, shape in shapes.items():
            size = int(np.prod(shape))
            self.parts.append((name, offset, offset + size, tuple(shape) if len(shape) > 1 else None))
            offset += size
        self.size = offset

    def pack(self, buffer: np.ndarray) -> Packed:
        return Packed(buffer, {name: buffer[a:b] if shape is None else buffer[a:b].reshape(shape)
                               for name, a, b, shape in self.parts}, self)


class EpisodeFailure(Exception):
    """Raised by a node's step to end the episode cleanly with `reason` (the run goes on)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass
class Episode:
    """One episode: its number in the run, its trial (the task's object: `runtime.tasks.TaskInfo`;
    it has `to_dict()`, its report form) and its own seed."""

    index: int
    trial: Any
    seed: int


@dataclass
class NodeContext:
    """What a node is told about its place in the stack when it is built."""

    name: str
    params: dict[str, Any] = field(default_factory=dict)
    rate_hz: float | None = None
    physics_hz: float = 240.0
    robot: str | None = None
    workspace: Any = None  # the task's validated workspace table (`TaskInfo.workspace_of`), None: its defaults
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


VELOCITY_TYPES = ("joint_velocities",)  # the port types `WorldNode.safe_stop` zeroes


class WorldNode(Node):
    """A world steps the simulation once per scheduler tick and judges the episode."""

    def status(self) -> tuple[bool, str | None] | None:
        """None while the episode runs; (success, failure reason) once it is over."""
        raise NotImplementedError

    def advance(self, tick: int, hz: float, inputs: dict[str, np.ndarray], new: frozenset[str],
                ticks: int) -> tuple[int, dict[str, np.ndarray]]:
        """Up to `ticks` steps on the same inputs (`new` counts for the first only), stopping after the
        first that publishes or ends the episode: (steps taken, what that step published). The
        scheduler calls it for a run of quiet ticks when nothing watches single ticks; a world may
        override it to step without a Python round trip per tick, with the same result."""
        for done in range(1, ticks + 1):
            out = self.step((tick + done - 1) / hz, inputs, new)
            new = frozenset()
            if out or self.status() is not None:
                return done, out
        return ticks, {}

    def safe_stop(self, t: float, inputs: dict[str, np.ndarray]) -> bool:
        """Holds the robot still after a failure elsewhere in the stack; True if it had a robot to stop.

        A transport calls it instead of stopping anything itself (the Zenoh coordinator, when a node
        dies mid-run). The default steps once with zero on every joint-velocity input and the other
        `inputs` (the latest ones) as they were, so nothing else changes: the gripper stays as it was
        commanded, nothing opens. A world whose robot stops otherwise (a brake) overrides it.
        """
        velocity = [port for port, spec in self.inputs.items() if spec.type in VELOCITY_TYPES]
        if not velocity:
            return False
        held = dict(inputs)
        for port in velocity:
            spec = self.inputs[port]
            held[port] = np.zeros(spec.shape, dtype=spec.dtype)
        self.step(t, held, frozenset(velocity))
        return True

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

"""The stack file (`stack.toml`), its lock file and trial files, as pydantic models.

A stack names the world (PyBullet with a robot, or the discrete grid), the nodes (registry agents
with version requirements, or logic nodes by entry-point name), their rates and parameters, the
shared workspace numbers, and the wires between ports (`from = "middle.target"`, `to =
"low.goal"`). Errors read like the manifest's: file, field, what is wrong, did you mean.
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from manifests.base import StrictModel, validate_or_raise
from manifests.errors import StackError, did_you_mean
from manifests.semver import Requirement

WORLD = "world"


class WorkspaceSpec(StrictModel):
    """The 3x3x3 stacking grid on the table, in the robot's base_link frame.

    Cell (r, c, h) has its centre at x = center[0] + (r - 1) * pitch, y = center[1] + (c - 1) *
    pitch, z = (h + 0.5) * cube_size: r runs along +x (away from the base), c along +y, h up.
    """

    center: tuple[float, float] = (0.5, 0.0)
    pitch: float = Field(default=0.1, gt=0)
    cube_size: float = Field(default=0.05, gt=0)
    travel_height: float = Field(default=0.25, gt=0, description="TCP height for traverses (m)")

    @model_validator(mode="after")
    def _cubes_fit(self) -> "WorkspaceSpec":
        if self.pitch < self.cube_size * 1.2:
            raise ValueError(f"pitch {self.pitch} m leaves no gap between {self.cube_size} m cubes (use >= 1.2x)")
        if self.travel_height < 3.5 * self.cube_size:
            raise ValueError(f"travel_height {self.travel_height} m does not clear a 3-cube tower")
        return self

    def cell_position(self, r: int, c: int, h: int) -> tuple[float, float, float]:
        return (self.center[0] + (r - 1) * self.pitch, self.center[1] + (c - 1) * self.pitch,
                (h + 0.5) * self.cube_size)


class WorldSpec(StrictModel):
    kind: Literal["pybullet", "grid"]
    robot: str | None = None
    physics_hz: float = Field(default=240.0, gt=0)
    sensor_hz: float | None = Field(default=None, gt=0, description="state published this often (default: fastest node)")
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _robot_for_physics(self) -> "WorldSpec":
        if self.kind == "pybullet" and not self.robot:
            raise ValueError("a pybullet world needs a robot (robot = \"panda\" or \"ur5e\")")
        return self


class NodeSpec(StrictModel):
    agent: str | None = Field(default=None, description="a registry requirement, e.g. high_stacking@^1")
    logic: str | None = Field(default=None, description="a logic node's entry-point name, e.g. ik")
    rate_hz: float | None = Field(default=None, gt=0)
    trigger: str | None = Field(default=None, description="event-driven: run when this output says 1")
    params: dict[str, Any] = Field(default_factory=dict)
    host: str | None = Field(default=None, description="placement for multi-process runs")
    endpoint: str | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> "NodeSpec":
        if (self.agent is None) == (self.logic is None):
            raise ValueError("give exactly one of agent = \"name@req\" or logic = \"entry_point\"")
        if self.agent is not None:
            Requirement.parse(self.agent)
        if self.rate_hz is None and self.trigger is None:
            raise ValueError("give rate_hz (periodic) or trigger = \"node.port\" (event-driven)")
        if self.trigger is not None and "." not in self.trigger:
            raise ValueError(f"trigger '{self.trigger}' must be 'node.port'")
        return self

    @property
    def requirement(self) -> Requirement | None:
        return Requirement.parse(self.agent) if self.agent else None


class Wire(StrictModel):
    from_: str = Field(alias="from")
    to: str

    @field_validator("from_", "to")
    @classmethod
    def _node_dot_port(cls, value: str) -> str:
        node, dot, port = value.partition(".")
        if not dot or not node or not port:
            raise ValueError(f"'{value}' must be 'node.port'")
        return value

    @property
    def src(self) -> tuple[str, str]:
        node, _, port = self.from_.partition(".")
        return node, port

    @property
    def dst(self) -> tuple[str, str]:
        node, _, port = self.to.partition(".")
        return node, port


class StackFile(StrictModel):
    name: str
    description: str = ""
    world: WorldSpec
    workspace: WorkspaceSpec = Field(default_factory=WorkspaceSpec)
    nodes: dict[str, NodeSpec] = Field(min_length=1)
    wires: list[Wire] = Field(min_length=1)
    episode: dict[str, Any] = Field(default_factory=dict, description="time_limit_s, settle_s, ...")

    @model_validator(mode="after")
    def _names(self) -> "StackFile":
        if WORLD in self.nodes:
            raise ValueError(f"'{WORLD}' is the world's name; give the node another name")
        known = [WORLD, *self.nodes]
        problems = []
        for i, wire in enumerate(self.wires):
            for end, (node, _) in (("from", wire.src), ("to", wire.dst)):
                if node not in known:
                    problems.append(f"wires[{i}].{end}: no node named '{node}'{did_you_mean(node, known)}")
        for name, node in self.nodes.items():
            if node.trigger and node.trigger.partition(".")[0] not in known:
                trigger_node = node.trigger.partition(".")[0]
                problems.append(f"nodes.{name}.trigger: no node named '{trigger_node}'{did_you_mean(trigger_node, known)}")
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def agent_nodes(self) -> dict[str, NodeSpec]:
        return {n: s for n, s in self.nodes.items() if s.agent}


def load_stack(path: str | Path) -> tuple[StackFile, str]:
    """The parsed stack and its text (the lock records a digest of the text)."""
    path = Path(path)
    if not path.is_file():
        raise StackError(f"{path}: no such stack file", hint="Give a stack.toml; see examples/ for some.")
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise StackError(f"{path}: not valid TOML: {error}") from None
    return validate_or_raise(StackFile, data, str(path), "stack file", StackError), text


class LockedAgent(StrictModel):
    requirement: str
    version: str
    sha256: str


class LockFile(StrictModel):
    """`stack.lock`: the exact version and archive sha256 of every agent a stack uses."""

    stack_sha256: str
    agents: dict[str, LockedAgent] = Field(default_factory=dict)


class TrialSpec(StrictModel):
    cubes: list[tuple[int, int]] = Field(min_length=3, max_length=3)
    goal: tuple[int, int]

    @model_validator(mode="after")
    def _on_the_table(self) -> "TrialSpec":
        cells = [tuple(c) for c in self.cubes]
        for cell in [*cells, tuple(self.goal)]:
            if not all(0 <= v <= 2 for v in cell):
                raise ValueError(f"cell {list(cell)} is outside the 3x3 table (r and c in 0..2)")
        if len(set(cells)) != 3:
            raise ValueError(f"cubes {self.cubes} must be on three distinct cells")
        return self


class TrialsFile(StrictModel):
    trial: list[TrialSpec] = Field(min_length=1)


def load_trials(path: str | Path) -> list[TrialSpec]:
    path = Path(path)
    if not path.is_file():
        raise StackError(f"{path}: no such trials file")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise StackError(f"{path}: not valid TOML: {error}") from None
    return validate_or_raise(TrialsFile, data, str(path), "trials file", StackError).trial

"""Inputs a ROS 2 driver does not publish but the robot file determines: computed in the node.

A ROS 2 arm publishes its joints (`sensor_msgs/JointState`); the reach observation also holds the
TCP position and z axis and the time since the last observation, which the physics world publishes
for a robot (`runtime.worlds.pybullet_world.ROBOT_STATE`, from `RobotSim.observe`). Each of those
has an entry here, a registry like the message table (`register_computed`): the port name the world
publishes it under, its type, the input ports it is computed from and how. `runtime ros2 node`
computes an agent's input when an entry has its name and type (and frame), the ports it needs are
the agent's inputs, and no `--remap` names it; otherwise the input is subscribed like any other.
A new derived input (a wrist camera pose, a TCP velocity) is a new entry, not a branch in the node.

Values are in the ports' own units (the manifest's), converted through SI for the kinematics.
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agentpkg.runtime.ros2.messages import TO_SI

if TYPE_CHECKING:
    from agentpkg.manifests.ports import Port
    from agentpkg.runtime.robots.models import RobotModel


class Sources:
    """What one step's computed inputs are computed from: the robot, the ports' values, the clock.

    Forward kinematics runs at most once per step, however many inputs read it."""

    def __init__(self, model: RobotModel | None, values: dict[str, np.ndarray], ports: dict[str, Port],
                 dt_s: float):
        self.model = model
        self.values = values
        self.ports = ports
        self.dt_s = dt_s

    def si(self, name: str) -> np.ndarray:
        """An input's value in SI (rad, m, s), float64."""
        return np.asarray(self.values[name], dtype=np.float64).reshape(-1) * TO_SI.get(self.ports[name].unit, 1.0)

    @functools.cached_property
    def tcp(self) -> tuple[np.ndarray, np.ndarray]:
        """The TCP position (m) and rotation in base_link for the joint positions, by the robot file's FK."""
        assert self.model is not None  # an entry that needs the robot is planned only with one (plan.py)
        return self.model.fk(self.si("joint_positions"))


@dataclass(frozen=True)
class ComputedInput:
    """One derived input: the world's port `name` of `port_type`, computed from `needs` by `compute`."""

    name: str
    port_type: str
    source: str  # for the start-up line: "forward kinematics", "the node clock"
    compute: Callable[[Sources], np.ndarray]  # SI values; the node converts to the port's unit and dtype
    needs: tuple[str, ...] = ()  # input ports (by name and type, see `NEEDS`) it is computed from
    frame: str | None = None  # the frame it is in; a port in another frame is not this input
    needs_robot: bool = False


# The inputs an entry may need, by the name and type the world publishes them under.
NEEDS = {"joint_positions": "joint_positions"}

COMPUTED: dict[str, ComputedInput] = {}


def register_computed(entry: ComputedInput) -> None:
    """Adds (or replaces) the entry for `entry.name`."""
    COMPUTED[entry.name] = entry


def computed_for(port: Port, inputs: dict[str, Port], model: RobotModel | None) -> ComputedInput | None:
    """The entry that computes `port`, or None when it is to be subscribed: no entry of its name and
    type, another frame, a needed input the agent lacks, or no robot for an entry that needs one."""
    entry = COMPUTED.get(port.name)
    if entry is None or entry.port_type != port.type or port.role != "observation":
        return None
    if entry.frame is not None and port.frame not in (None, entry.frame):
        return None
    if entry.needs_robot and model is None:
        return None
    for need in entry.needs:
        if need not in inputs or inputs[need].type != NEEDS[need]:
            return None
    return entry


def value_of(entry: ComputedInput, port: Port, sources: Sources) -> np.ndarray:
    """The entry's value as `port` holds it: its unit, dtype and shape."""
    si = np.asarray(entry.compute(sources), dtype=np.float64)
    return (si / TO_SI.get(port.unit, 1.0)).astype(port.dtype).reshape(port.shape)


for _entry in [
    ComputedInput("tcp_position", "position3d", "forward kinematics", lambda s: s.tcp[0],
                  needs=("joint_positions",), frame="base_link", needs_robot=True),
    ComputedInput("tcp_z_axis", "direction3d", "forward kinematics", lambda s: s.tcp[1][:, 2],
                  needs=("joint_positions",), frame="base_link", needs_robot=True),
    ComputedInput("dt", "duration", "the node clock", lambda s: np.array([s.dt_s])),
]:
    register_computed(_entry)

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
import math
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
        return tcp_pose(self.model, self.si("joint_positions"))


Matrix = tuple[float, ...]  # 3x3, row-major
Vector = tuple[float, ...]  # 3


def _mul(a: Matrix, b: Matrix) -> Matrix:
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8], a[3] * b[0] + a[4] * b[3] + a[5] * b[6],
            a[3] * b[1] + a[4] * b[4] + a[5] * b[7], a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


def _moved(p: Vector, r: Matrix, v: Vector, scale: float = 1.0) -> Vector:
    """p + scale * r v."""
    return (p[0] + scale * (r[0] * v[0] + r[1] * v[1] + r[2] * v[2]),
            p[1] + scale * (r[3] * v[0] + r[4] * v[1] + r[5] * v[2]),
            p[2] + scale * (r[6] * v[0] + r[7] * v[1] + r[8] * v[2]))


def _rotation(axis: Vector, angle: float) -> Matrix:
    """Rodrigues' rotation about a unit axis (kinematics._axis_angle's formula, written out)."""
    x, y, z = axis
    s, c = math.sin(angle), math.cos(angle)
    t = 1.0 - c
    return (c + x * x * t, x * y * t - z * s, x * z * t + y * s,
            y * x * t + z * s, c + y * y * t, y * z * t - x * s,
            z * x * t - y * s, z * y * t + x * s, c + z * z * t)


class OnePoseFK:
    """`RobotModel.fk` for one configuration in plain floats, a sixth of its cost: the batched FK spends
    most of a step broadcasting one sample (as the IK module found, runtime/logic/ik.py). Fixed joints
    are folded into the next joint's origin once; each moving joint is then its origin and its motion.
    tests/test_ros2_node.py checks it against `RobotModel.fk` on every shipped robot."""

    def __init__(self, model: RobotModel):
        def parts(transform: np.ndarray) -> tuple[Matrix, Vector]:
            return tuple(transform[:3, :3].reshape(-1).tolist()), tuple(transform[:3, 3].tolist())

        self.joints: list[tuple[Matrix, Vector, Vector, bool]] = []
        fixed = np.eye(4)
        for joint in model.chain.joints:
            fixed = fixed @ joint.origin
            if joint.moves:
                rotation, offset = parts(fixed)
                self.joints.append((rotation, offset, tuple(np.asarray(joint.axis, float).tolist()),
                                    joint.kind == "prismatic"))
                fixed = np.eye(4)
        tip = np.eye(4)
        tip[:3, 3] = model.tcp_offset
        self.tip = parts(fixed @ tip)

    def __call__(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r: Matrix = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        p: Vector = (0.0, 0.0, 0.0)
        for (rotation, offset, axis, prismatic), value in zip(self.joints, q.tolist()):
            p, r = _moved(p, r, offset), _mul(r, rotation)
            if prismatic:
                p = _moved(p, r, axis, value)
            else:
                r = _mul(r, _rotation(axis, value))
        p, r = _moved(p, r, self.tip[1]), _mul(r, self.tip[0])
        return np.array(p), np.array(r).reshape(3, 3)


@functools.lru_cache(maxsize=16)
def _one_pose_fk(model: RobotModel) -> OnePoseFK:
    return OnePoseFK(model)


def tcp_pose(model: RobotModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The TCP position (m) and rotation in base_link for one configuration `q` (rad)."""
    return _one_pose_fk(model)(q)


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

"""What the runtime, the training simulation and the IK module know about an arm.

A `RobotModel` (the URDF, the arm joints in order, limits, the TCP, the gripper joints and widths,
the ready configuration with the gripper pointing down, where the base sits on the table and the
workspace of its task, made by the task from the file's `[workspace]`) is built from a robot description, `robot.toml` beside a URDF
(`runtime.robots.description`, docs/robots.md): no arm is written in Python. Link lengths are
never repeated here: FK comes from the URDF (`RobotModel.chain`).

Where arms are found by name or path: `runtime.robots.lookup.get_robot`.

Frames: every position is in the robot's `base_link` frame. The table top is the plane z = 0 of
that frame (the base stands on the table), so a cube resting on the table has its centre at
z = cube_size / 2.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agentpkg.runtime.robots.kinematics import KinematicChain

SHIPPED_DIR = Path(__file__).parent / "descriptions"
ROBOT_FILE = "robot.toml"


@dataclass(frozen=True, eq=False)  # compared and hashed by identity: get_robot caches one per file
class RobotModel:
    name: str
    urdf: Path
    arm_joints: tuple[str, ...]
    tcp_link: str
    lower: np.ndarray
    upper: np.ndarray
    velocity_limits: np.ndarray  # rad/s
    effort_limits: np.ndarray  # Nm, used as the velocity motors' maximum force
    ready: np.ndarray  # gripper pointing down
    finger_joints: tuple[str, ...]
    finger_open: float  # joint value of each finger when open
    finger_closed: float
    gripper_width_open: float  # m between the pads
    gripper_width_closed: float
    finger_force: float
    workspace: Any  # its task's, from robot.toml's [workspace] (runtime.tasks: goals(), task_box(), goal_box())
    # Where base_link sits in the world whose z = 0 is the table top.
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    notes: str = ""
    extra: dict = field(default_factory=dict)
    tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, in tcp_link's frame
    description: str = ""
    source: Path | None = None  # the robot.toml it was built from
    sha256: str = ""  # of robot.toml's text
    urdf_sha256: str = ""

    @property
    def dof(self) -> int:
        return len(self.arm_joints)

    @property
    def has_gripper(self) -> bool:
        return bool(self.finger_joints)

    @functools.cached_property
    def chain(self) -> KinematicChain:
        return KinematicChain(self.urdf, self.tcp_link, list(self.arm_joints), tip_offset=self.tcp_offset)

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position [..., 3] and rotation [..., 3, 3] in base_link."""
        return self.chain.forward(q)

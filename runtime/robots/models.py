"""The robot registry: what the runtime, the training simulation and the IK module know about each arm.

One `RobotModel` per robot name ('panda', 'ur5e'): the URDF, the arm joints in order, limits, the
TCP link, the gripper joints and widths, the ready configuration (gripper pointing down), where
the base sits on the table and the stacking workspace. Link lengths are never repeated here: FK
comes from the URDF (`RobotModel.chain`).

Frames: every position is in the robot's `base_link` frame. The table top is the plane z = 0 of
that frame (the base stands on the table), so a cube resting on the table has its centre at
z = cube_size / 2.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manifests.errors import NotFound, did_you_mean
from runtime.robots.kinematics import KinematicChain

URDF_DIR = Path(__file__).parent / "urdf"


def _pybullet_data_path(relative: str) -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / relative


@dataclass(frozen=True)
class Workspace:
    """The 3x3 stacking grid in base_link: cell centres at centre + (i-1, j-1) * pitch, i, j in 0..2.

    Cube centres on level k (0-based) are at z = (k + 0.5) * cube_size; the highest TCP goal the
    task uses is the top of a 3-cube stack plus `lift_clearance`.
    """

    center: tuple[float, float]
    pitch: float
    cube_size: float = 0.05
    levels: int = 3
    lift_clearance: float = 0.1

    def cell_position(self, i: int, j: int, level: int = 0) -> np.ndarray:
        return np.array([
            self.center[0] + (i - 1) * self.pitch,
            self.center[1] + (j - 1) * self.pitch,
            (level + 0.5) * self.cube_size,
        ])

    @property
    def z_max(self) -> float:
        return self.levels * self.cube_size + self.lift_clearance

    def stacking_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The region TCP goals of the stacking task fall in: cell centres ± half a cube, cube-centre
        height on the table up to the lift height."""
        half = self.pitch + self.cube_size / 2
        low = np.array([self.center[0] - half, self.center[1] - half, self.cube_size / 2])
        high = np.array([self.center[0] + half, self.center[1] + half, self.z_max])
        return low, high

    def goal_box(self, margin: float = 0.05, z_margin: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """The stacking box and a little beyond: where reach agents are trained and declared valid."""
        low, high = self.stacking_box()
        return low - np.array([margin, margin, 0.0]), high + np.array([margin, margin, z_margin])


@dataclass(frozen=True)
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
    workspace: Workspace
    # Where base_link sits in the world whose z = 0 is the table top.
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    notes: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def dof(self) -> int:
        return len(self.arm_joints)

    @functools.cached_property
    def chain(self) -> KinematicChain:
        return KinematicChain(self.urdf, self.tcp_link, list(self.arm_joints))

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position [..., 3] and rotation [..., 3, 3] in base_link."""
        return self.chain.forward(q)


def _panda() -> RobotModel:
    return RobotModel(
        name="panda",
        urdf=_pybullet_data_path("franka_panda/panda.urdf"),
        arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
        tcp_link="panda_grasptarget",
        # Franka's official control limits (ROBOTS.md), a little inside the URDF's.
        lower=np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]),
        upper=np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]),
        velocity_limits=np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]),
        effort_limits=np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]),
        ready=np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
        finger_joints=("panda_finger_joint1", "panda_finger_joint2"),
        finger_open=0.04,
        finger_closed=0.0,
        gripper_width_open=0.08,
        gripper_width_closed=0.0,
        finger_force=20.0,
        workspace=Workspace(center=(0.5, 0.0), pitch=0.1),
        notes="pybullet_data's panda.urdf; fingers close along base y at the ready pose.",
    )


def _ur5e() -> RobotModel:
    chain = KinematicChain(URDF_DIR / "ur5e_2f85.urdf", "tcp", [
        "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
    ])
    moving = [j for j in chain.joints if j.moves]
    return RobotModel(
        name="ur5e",
        urdf=URDF_DIR / "ur5e_2f85.urdf",
        arm_joints=tuple(chain.active),
        tcp_link="tcp",
        lower=np.array([j.lower for j in moving]),
        upper=np.array([j.upper for j in moving]),
        velocity_limits=np.array([j.velocity for j in moving]),
        effort_limits=np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0]),
        ready=np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]),
        finger_joints=("robotiq_85_left_finger_joint", "robotiq_85_right_finger_joint"),
        finger_open=0.0425,
        finger_closed=0.0,
        gripper_width_open=0.086,
        gripper_width_closed=0.001,
        finger_force=60.0,
        workspace=Workspace(center=(0.5, 0.0), pitch=0.1),
        notes="our URDF from ROBOTS.md with a 2F-85-style gripper; TCP 0.15 m from tool0.",
    )


_FACTORIES = {"panda": _panda, "ur5e": _ur5e}


@functools.lru_cache(maxsize=None)
def get_robot(name: str) -> RobotModel:
    """The model registered under `name`; `NotFound` with a suggestion otherwise."""
    if name not in _FACTORIES:
        raise NotFound(
            f"Unknown robot '{name}'{did_you_mean(name, _FACTORIES)}.",
            hint=f"Known robots: {', '.join(sorted(_FACTORIES))}.",
        )
    return _FACTORIES[name]()


def robot_names() -> list[str]:
    return sorted(_FACTORIES)

"""A small PyBullet wrapper for one arm: load it at its base placement, reset, command joint
velocities, read the reach observation, open and close the gripper.

Used by the reach evaluation and by the runtime's world. The caller owns the PyBullet client (or
lets the wrapper open a private DIRECT one) and decides when to step; `step` advances physics at
240 Hz and keeps the simulated clock, so `observe()` reports the real time since the last
observation.

`visuals="none"` loads a copy of the robot file without its <visual> elements (`description_variant`):
PyBullet's DIRECT mode still loads every visual mesh for its software renderer, which is ~85% of
the Panda's load time, and visuals never touch the physics (a test proves the trajectories equal).
"""
from __future__ import annotations

import atexit
import contextlib
import copy
import functools
import os
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet_data

from agentpkg.runtime.robots.models import RobotModel


@contextlib.contextmanager
def _silenced(fd: int = 2):
    """pybullet's C code writes to the process's descriptors directly: its build-time banner to
    stderr at import, URDF warnings ("Bad inertia tensor ...") to stdout on load. Both would be
    noise in every command's output (and stdout may carry a JSON report), so the descriptor is
    pointed at /dev/null meanwhile."""
    (sys.stderr if fd == 2 else sys.stdout).flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


with _silenced(2):
    import pybullet as p


def connect(mode: int | None = None) -> int:
    """A new PyBullet client (DIRECT by default)."""
    return p.connect(p.DIRECT if mode is None else mode)


PHYSICS_HZ = 240.0
VISUALS = ("full", "none", "collision")
MIRROR_RGBA = "0.55 0.58 0.62 1"  # the robot's colour when its collision shapes stand in for its visuals


@functools.lru_cache(maxsize=None)
def _variants_folder() -> Path:
    folder = Path(tempfile.mkdtemp(prefix="agentpkg-urdf-"))
    atexit.register(shutil.rmtree, folder, True)
    return folder


@functools.lru_cache(maxsize=64)
def description_variant(urdf: Path, visuals: str) -> Path:
    """The robot file as PyBullet should load it: itself ("full"), or a copy (one per process and
    file) without visual elements ("none": the physics alone, for a fast load) or with its
    collision geometry as visuals ("collision": few triangles, for cheap pictures).

    The file was checked when its model was read (bounded, no DTD, meshes inside its folder), and
    mesh paths in the copy are made absolute, so the copy names exactly the same meshes.
    """
    if visuals == "full":
        return urdf
    if visuals not in VISUALS:
        raise ValueError(f"visuals must be one of {VISUALS}, not {visuals!r}")
    tree = ET.parse(urdf)
    for mesh in tree.iter("mesh"):
        name = mesh.get("filename", "")
        name = name[len("package://"):] if name.startswith("package://") else name
        mesh.set("filename", str(Path(name) if Path(name).is_absolute() else urdf.parent / name))
    for link in tree.getroot().iter("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
        if visuals == "collision":
            for collision in link.findall("collision"):
                visual = ET.SubElement(link, "visual")
                visual.extend(copy.deepcopy(part) for part in collision if part.tag in ("origin", "geometry"))
                ET.SubElement(ET.SubElement(visual, "material", name="mirror"), "color", rgba=MIRROR_RGBA)
    digest = abs(hash((str(urdf), visuals)))
    target = _variants_folder() / f"{urdf.stem}-{visuals}-{digest:x}.urdf"
    tree.write(target)
    return target


class RobotSim:
    def __init__(self, model: RobotModel, client: int | None = None, table: bool = True, gravity: float = -9.81,
                 visuals: str = "full"):
        self.model = model
        self.owns_client = client is None
        self.client = connect() if client is None else client
        c = self.client
        if self.owns_client:
            p.setGravity(0, 0, gravity, physicsClientId=c)
            p.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=c)
            if table:
                # The table top is the plane z = 0 of base_link (see models.py).
                p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
                self.table = p.loadURDF("plane.urdf", model.base_position, physicsClientId=c)
        with _silenced(1):
            self.body = p.loadURDF(str(description_variant(Path(model.urdf), visuals)), model.base_position, model.base_orientation, useFixedBase=True,
                                   flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        joints, links = {}, {}
        for j in range(p.getNumJoints(self.body, physicsClientId=c)):
            info = p.getJointInfo(self.body, j, physicsClientId=c)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
        self.arm = [joints[n] for n in model.arm_joints]
        self.fingers = [joints[n] for n in model.finger_joints]
        self.link_index = links
        self.tcp_index = links[model.tcp_link]
        # Not getBasePositionAndOrientation: PyBullet reports the base's centre of mass there.
        self._inv_base = p.invertTransform(model.base_position, model.base_orientation)
        # The world reads the TCP and commands the arm every control step: plain floats, computed once.
        self._zero_offset = not any(model.tcp_offset)
        self._limits = [float(v) for v in model.velocity_limits]
        self._forces = [float(v) for v in model.effort_limits]
        self.time = 0.0
        self._last_obs_time = 0.0
        self.reset(model.ready)

    def close(self) -> None:
        if self.owns_client and p.isConnected(self.client):
            p.disconnect(self.client)

    def reset(self, q: np.ndarray, gripper_open: bool = True) -> None:
        """Teleports the arm to q (at rest) and holds it there with zero velocity targets."""
        for j, value in zip(self.arm, q):
            p.resetJointState(self.body, j, float(value), 0.0, physicsClientId=self.client)
        width = self.model.finger_open if gripper_open else self.model.finger_closed
        for j in self.fingers:
            p.resetJointState(self.body, j, width, 0.0, physicsClientId=self.client)
        self.set_gripper(gripper_open)
        self.set_joint_velocity_targets(np.zeros(self.model.dof))
        self._last_obs_time = self.time

    def set_joint_velocity_targets(self, velocities: np.ndarray) -> None:
        """Velocity control clipped to the velocity limits, with the joints' rated torques as the motor force."""
        # min/max on floats: the same values as np.clip, without its per-call overhead on 7 numbers
        given = np.asarray(velocities, dtype=np.float64).tolist()
        v = [min(max(x, -limit), limit) for x, limit in zip(given, self._limits)]
        p.setJointMotorControlArray(self.body, self.arm, p.VELOCITY_CONTROL, targetVelocities=v,
                                    forces=self._forces, physicsClientId=self.client)

    def set_gripper(self, open_: bool) -> None:
        """Both fingers position-controlled (PyBullet ignores <mimic>, so each is commanded)."""
        if not self.fingers:
            return  # a reach-only arm (robot.toml without [gripper])
        target = self.model.finger_open if open_ else self.model.finger_closed
        p.setJointMotorControlArray(self.body, self.fingers, p.POSITION_CONTROL, targetPositions=[target] * len(self.fingers),
                                    forces=[self.model.finger_force] * len(self.fingers), physicsClientId=self.client)

    def open_gripper(self) -> None:
        self.set_gripper(True)

    def close_gripper(self) -> None:
        self.set_gripper(False)

    def gripper_width(self) -> float:
        """Distance between the pads (m), from the finger joint positions."""
        if not self.fingers:
            return 0.0
        q = [s[0] for s in p.getJointStates(self.body, self.fingers, physicsClientId=self.client)]
        m = self.model
        per = (m.gripper_width_open - m.gripper_width_closed) / (m.finger_open - m.finger_closed)
        return float(m.gripper_width_closed + per * (sum(q) / len(q) - m.finger_closed))

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
        self.time += n / PHYSICS_HZ

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        states = p.getJointStates(self.body, self.arm, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP position and rotation matrix in base_link (tcp_link's frame moved by the robot's TCP offset)."""
        pos, rot = self.link_pose(self.model.tcp_link)
        return pos + rot @ np.asarray(self.model.tcp_offset), rot

    def tcp_position_and_z(self) -> tuple[tuple[float, ...], tuple[float, float, float]]:
        """The TCP position and z axis in base_link as floats: `tcp_pose()`'s position and third
        column, the same numbers, without the arrays (the world publishes them at the sensor rate)."""
        if not self._zero_offset:
            pos, rot = self.tcp_pose()
            return tuple(pos.tolist()), tuple(rot[:, 2].tolist())
        state = p.getLinkState(self.body, self.tcp_index, computeForwardKinematics=True, physicsClientId=self.client)
        pos, orn = p.multiplyTransforms(*self._inv_base, state[4], state[5])
        m = p.getMatrixFromQuaternion(orn)  # row-major 3x3: the z axis is its last column
        return pos, (m[2], m[5], m[8])

    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """A link frame's position and rotation matrix in base_link."""
        state = p.getLinkState(self.body, self.link_index[link], computeForwardKinematics=True, physicsClientId=self.client)
        pos, orn = p.multiplyTransforms(*self._inv_base, state[4], state[5])
        return np.array(pos), np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)

    def observe(self) -> dict[str, np.ndarray]:
        """The reach observation (without the goal): float32 arrays keyed by port name."""
        q, qd = self.joint_state()
        pos, rot = self.tcp_pose()
        dt = self.time - self._last_obs_time
        self._last_obs_time = self.time
        return {
            "joint_positions": q.astype(np.float32),
            "joint_velocities": qd.astype(np.float32),
            "tcp_position": pos.astype(np.float32),
            "tcp_z_axis": rot[:, 2].astype(np.float32),
            "dt": np.array([dt], dtype=np.float32),
        }

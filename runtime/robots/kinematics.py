"""Batched forward kinematics read from a URDF: the serial chain from the root link to one link.

The training simulation, the IK module and the tests all compute the arm's kinematics from the
same URDF the physics engine loads, so that no link length is typed twice. Only what FK needs is
parsed (joint origins, axes, types, limits); numpy only, batched over a leading dimension. The walk
up from the tip is bounded on its own (a cycle or a chain over 64 joints is a ValueError), though
robot descriptions refuse such URDFs before it runs (`runtime.robots.urdf_tree`).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agentpkg.runtime.robots.urdf_tree import DEPTH_MAX


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _floats(text: str | None, default: str) -> np.ndarray:
    return np.array([float(v) for v in (text or default).split()])


class JointsMismatch(ValueError):
    """The URDF's movable joints between the root and the tip are not the ones asked for; `detail` says how."""

    def __init__(self, urdf_path, detail: str):
        super().__init__(f"{urdf_path}: {detail}")
        self.detail = detail


@dataclass(frozen=True)
class ChainJoint:
    name: str
    kind: str  # revolute | continuous | prismatic | fixed
    origin: np.ndarray  # 4x4, parent link frame -> joint frame at q = 0
    axis: np.ndarray  # unit 3-vector in the joint frame
    lower: float
    upper: float
    velocity: float

    @property
    def moves(self) -> bool:
        return self.kind != "fixed"


class KinematicChain:
    """The joints from the URDF root to `tip_link`, with batched FK over the `active` joints.

    `active` names the joints that take values (the arm joints, in order); any other movable
    joint on the path would be an error, because FK here has no value for it.
    """

    def __init__(self, urdf_path: str | Path, tip_link: str, active: list[str],
                 tip_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)):
        root = ET.parse(urdf_path).getroot()
        path, link = _path_to_root(urdf_path, root, tip_link)
        if not path and tip_link not in {link.get("name") for link in root.findall("link")}:
            raise ValueError(f"{urdf_path}: no link named {tip_link!r}")
        self.root_link = link
        self.tip_link = tip_link
        self.joints: list[ChainJoint] = [self._parse_joint(j) for j in reversed(path)]
        movable = [j.name for j in self.joints if j.moves]
        if movable != list(active):
            raise JointsMismatch(urdf_path, f"movable joints from {link} to {tip_link} are {movable}, expected {active}")
        self.active = list(active)
        self.dof = len(active)
        self._origins = np.stack([j.origin for j in self.joints])
        self._axes = np.stack([j.axis for j in self.joints])
        # a TCP given as an offset from a link (robot.toml's tcp.offset), in that link's frame
        self._tip = np.eye(4)
        self._tip[:3, 3] = tip_offset

    @staticmethod
    def _parse_joint(el: ET.Element) -> ChainJoint:
        origin = el.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, "0 0 0")
        rpy = _floats(origin.get("rpy") if origin is not None else None, "0 0 0")
        T = np.eye(4)
        T[:3, :3] = rpy_matrix(*rpy)
        T[:3, 3] = xyz
        axis_el = el.find("axis")
        axis = _floats(axis_el.get("xyz") if axis_el is not None else None, "1 0 0")
        norm = np.linalg.norm(axis)
        axis = axis / norm if norm > 0 else axis
        limit = el.find("limit")
        get = (lambda k, d: _number(limit.get(k, d))) if limit is not None else (lambda k, d: float(d))
        return ChainJoint(
            name=el.get("name"), kind=el.get("type"), origin=T, axis=axis,
            lower=get("lower", -np.inf), upper=get("upper", np.inf), velocity=get("velocity", np.inf),
        )

    def forward(self, q: np.ndarray, all_frames: bool = False):
        """Tip pose for joint values q [..., dof]: (position [..., 3], rotation [..., 3, 3]).

        With `all_frames`, also returns each movable joint's axis and origin in the root frame
        ([..., dof, 3] each), which is what the geometric Jacobian needs.
        """
        q = np.asarray(q, dtype=np.float64)
        batch = q.shape[:-1]
        T = np.broadcast_to(np.eye(4), batch + (4, 4)).copy()
        axes, points = [], []
        k = 0
        for joint, origin, axis in zip(self.joints, self._origins, self._axes):
            T = T @ origin
            if not joint.moves:
                continue
            qi = q[..., k]
            k += 1
            if all_frames:
                axes.append(T[..., :3, :3] @ axis)
                points.append(T[..., :3, 3].copy())
            M = np.broadcast_to(np.eye(4), batch + (4, 4)).copy()
            if joint.kind == "prismatic":
                M[..., :3, 3] = qi[..., None] * axis
            else:
                M[..., :3, :3] = _axis_angle(axis, qi)
            T = T @ M
        T = T @ self._tip
        if all_frames:
            return T[..., :3, 3], T[..., :3, :3], np.stack(axes, -2), np.stack(points, -2)
        return T[..., :3, 3], T[..., :3, :3]

    def jacobian(self, q: np.ndarray):
        """Geometric Jacobian of the tip [..., 6, dof] (linear rows first), tip position and rotation."""
        pos, rot, axes, points = self.forward(q, all_frames=True)
        lin = np.cross(axes, pos[..., None, :] - points)
        kinds = np.array([j.kind == "prismatic" for j in self.joints if j.moves])
        lin = np.where(kinds[:, None], axes, lin)
        ang = np.where(kinds[:, None], 0.0, axes)
        J = np.concatenate([np.swapaxes(lin, -1, -2), np.swapaxes(ang, -1, -2)], axis=-2)
        return J, pos, rot


def _path_to_root(urdf_path, root: ET.Element, tip_link: str) -> tuple[list[ET.Element], str]:
    """(the joints from `tip_link` up to the root link, tip first; the root link); a cycle, a link with two parents or a
    chain deeper than `urdf_tree.DEPTH_MAX` is a ValueError, never an endless walk."""
    by_child: dict[str, ET.Element] = {}
    for joint in root.findall("joint"):
        child = joint.find("child")
        name = child.get("link") if child is not None else None
        if name is None:
            continue
        if name in by_child:
            raise ValueError(f"{urdf_path}: link {name!r} has two parent joints ({by_child[name].get('name')} and "
                             f"{joint.get('name')})")
        by_child[name] = joint
    path: list[ET.Element] = []
    seen, link = {tip_link}, tip_link
    while link in by_child:
        joint = by_child[link]
        path.append(joint)
        if len(path) > DEPTH_MAX:
            raise ValueError(f"{urdf_path}: more than {DEPTH_MAX} joints between the root and {tip_link!r}")
        parent = joint.find("parent")
        link = parent.get("link") if parent is not None else None
        if link in seen:
            names = " -> ".join(str(j.get("name")) for j in reversed(path))
            raise ValueError(f"{urdf_path}: the joints {names} form a cycle (link {link!r} is its own ancestor)")
        seen.add(link)
    return path, link


def _number(text: str) -> float:
    """A URDF limit, nan where it does not parse (robot descriptions report those by name)."""
    try:
        return float(text)
    except ValueError:
        return float("nan")


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues' rotation about a fixed unit axis, batched over `angle`."""
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def ur_dh_forward(q: np.ndarray, a, d, alpha) -> tuple[np.ndarray, np.ndarray]:
    """Standard-DH FK (T = Rz(θ)·Tz(d)·Tx(a)·Rx(α)) for reference checks: flange pose in the DH base."""
    q = np.asarray(q, dtype=np.float64)
    T = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4)).copy()
    for i in range(q.shape[-1]):
        ct, st = np.cos(q[..., i]), np.sin(q[..., i])
        ca, sa = np.cos(alpha[i]), np.sin(alpha[i])
        A = np.zeros(q.shape[:-1] + (4, 4))
        A[..., 0, 0], A[..., 0, 1], A[..., 0, 2], A[..., 0, 3] = ct, -st * ca, st * sa, a[i] * ct
        A[..., 1, 0], A[..., 1, 1], A[..., 1, 2], A[..., 1, 3] = st, ct * ca, -ct * sa, a[i] * st
        A[..., 2, 1], A[..., 2, 2], A[..., 2, 3] = sa, ca, d[i]
        A[..., 3, 3] = 1.0
        T = T @ A
    return T[..., :3, 3], T[..., :3, :3]

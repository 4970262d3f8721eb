"""The static parts of the PyBullet stacking scene: table, floor, cubes, camera; and node params.

Frames: the robot's base_link stands on the table top, which is the plane z = 0 (models.py), so
world and base_link coincide for both robots; `to_base` / `to_world` keep the code honest if a
model ever places its base elsewhere.

Friction: PyBullet combines two bodies' lateral friction by multiplying them, so the per-body
numbers below are chosen for realistic PAIRS (docs/physics.md): wood on wood ~0.42, wood on the
laminated table ~0.46, rubber finger pad on wood ~0.9.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agentpkg.manifests.errors import ConfigError, did_you_mean
from agentpkg.manifests.problems import Problem, Where
from agentpkg.runtime.robots.sim import connect, description_variant, p  # pybullet without its build-time banner

TABLE_SIZE = (1.2, 1.0, 0.75)  # x, y, height (m); top at z = 0
TABLE_CENTER_XY = (0.3, 0.0)  # the base sits 0.3 m from the table's back edge
TABLE_FRICTION = 0.7
FINGER_FRICTION = 1.4
CUBE_DENSITY = 700.0  # kg/m^3, beech-like hardwood: a 5 cm cube weighs 87.5 g
CUBE_FRICTION = 0.65
CUBE_SPINNING_FRICTION = 0.001  # a touch of torsional friction keeps resting cubes from creeping
CUBE_COLORS = ((0.85, 0.2, 0.2, 1.0), (0.2, 0.7, 0.25, 1.0), (0.2, 0.35, 0.85, 1.0))

CAMERA = {"target": (0.35, 0.0, 0.2), "distance": 1.45, "yaw": 60.0, "pitch": -25.0, "fov": 50.0}


def params_with_defaults(node: str, given: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """The node's params: `defaults` updated by `given`; an unknown name is a ConfigError with a hint."""
    unknown = [k for k in given if k not in defaults]
    if unknown:
        problems = [Problem(Where(node=node, field=("params", k), label=f"{node}.params.{k}"),
                            f"unknown parameter{did_you_mean(k, defaults)}") for k in unknown]
        raise ConfigError(f"Node '{node}' got parameters it does not know.", problems=problems,
                          hint=f"Known parameters: {', '.join(sorted(defaults))}.", where=Where(node=node))
    merged = dict(defaults)
    for key, value in given.items():
        default = defaults[key]
        if isinstance(default, bool) and not isinstance(value, bool):
            raise ConfigError(f"{node}.params.{key} must be true or false, not {value!r}", where=Where(node=node))
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{node}.params.{key} must be a number, not {value!r}", where=Where(node=node))
            if value < 0:
                raise ConfigError(f"{node}.params.{key} must be >= 0, got {value}", where=Where(node=node))
        merged[key] = value
    return merged


class Frames:
    """base_link <-> world transforms for a robot base placement."""

    def __init__(self, base_position, base_orientation):
        self.base = (tuple(base_position), tuple(base_orientation))
        self.inv = p.invertTransform(*self.base)
        self.identity = np.allclose(base_position, 0.0) and np.allclose(base_orientation, (0, 0, 0, 1))

    def to_world(self, xyz) -> tuple[float, float, float]:
        return tuple(xyz) if self.identity else p.multiplyTransforms(*self.base, xyz, (0, 0, 0, 1))[0]

    def to_base(self, xyz) -> tuple[float, float, float]:
        return tuple(xyz) if self.identity else p.multiplyTransforms(*self.inv, xyz, (0, 0, 0, 1))[0]


def build_table(client: int, frames: Frames) -> int:
    """A static box whose top is base_link's z = 0, standing on a floor plane (so fallen cubes land)."""
    lx, ly, lz = TABLE_SIZE
    centre = frames.to_world((TABLE_CENTER_XY[0], TABLE_CENTER_XY[1], -lz / 2))
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[lx / 2, ly / 2, lz / 2], physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[lx / 2, ly / 2, lz / 2], rgbaColor=[0.75, 0.62, 0.45, 1],
                              physicsClientId=client)
    table = p.createMultiBody(0, col, vis, centre, frames.base[1], physicsClientId=client)
    p.changeDynamics(table, -1, lateralFriction=TABLE_FRICTION, restitution=0.0, physicsClientId=client)
    floor_col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
    p.createMultiBody(0, floor_col, -1, frames.to_world((0, 0, -lz)), physicsClientId=client)
    return table


def build_picture_table(client: int, frames: Frames) -> None:
    """The table and a floor for pictures only (no collision shapes): the floor a flat grey box rather
    than the physics' infinite plane, which PyBullet's renderer draws as a checkered quad across the
    whole view (4 of a frame's 7 ms at 200x150)."""
    lx, ly, lz = TABLE_SIZE
    table = p.createVisualShape(p.GEOM_BOX, halfExtents=[lx / 2, ly / 2, lz / 2], rgbaColor=[0.75, 0.62, 0.45, 1],
                                physicsClientId=client)
    p.createMultiBody(0, -1, table, frames.to_world((TABLE_CENTER_XY[0], TABLE_CENTER_XY[1], -lz / 2)),
                      frames.base[1], physicsClientId=client)
    floor = p.createVisualShape(p.GEOM_BOX, halfExtents=[1.5, 1.5, 0.005], rgbaColor=[0.8, 0.82, 0.86, 1],
                                physicsClientId=client)
    p.createMultiBody(0, -1, floor, frames.to_world((TABLE_CENTER_XY[0], TABLE_CENTER_XY[1], -lz - 0.005)),
                      frames.base[1], physicsClientId=client)


def build_cubes(client: int, size: float, mass: float, friction: float) -> list[int]:
    """Three dynamic cubes (placed later by `place_cubes`)."""
    half = size / 2
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=client)
    cubes = []
    for i, rgba in enumerate(CUBE_COLORS):
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[half] * 3, rgbaColor=rgba, physicsClientId=client)
        body = p.createMultiBody(mass, col, vis, [0.0, 0.3 * i, -1.0], physicsClientId=client)
        p.changeDynamics(body, -1, lateralFriction=friction, spinningFriction=CUBE_SPINNING_FRICTION,
                         rollingFriction=0.0, restitution=0.0, physicsClientId=client)
        cubes.append(body)
    return cubes


def cube_mass(size: float) -> float:
    return CUBE_DENSITY * size ** 3


def camera_matrices(width: int, height: int, frames: Frames) -> tuple[list[float], list[float]]:
    view = p.computeViewMatrixFromYawPitchRoll(frames.to_world(CAMERA["target"]), CAMERA["distance"], CAMERA["yaw"],
                                               CAMERA["pitch"], 0.0, 2)
    proj = p.computeProjectionMatrixFOV(CAMERA["fov"], width / height, 0.05, 5.0)
    return view, proj


def render(client: int, width: int, height: int, view, proj, gui: bool) -> np.ndarray:
    """RGB uint8 [height, width, 3] from the fixed camera (tiny renderer in DIRECT: no GPU needed)."""
    renderer = p.ER_BULLET_HARDWARE_OPENGL if gui else p.ER_TINY_RENDERER
    _, _, rgba, _, _ = p.getCameraImage(width, height, view, proj, renderer=renderer, physicsClientId=client)
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()


Pose = tuple[list[float], list[tuple]]  # every robot joint's position; each cube's (position, orientation)


class Mirror:
    """A look-alike of the scene in its own DIRECT client, only for pictures: the robot drawn with its
    collision shapes (a few hundred triangles where the Panda's visual meshes have ~100k), the table,
    a small floor and the cubes: a 200x150 frame in ~4 ms instead of ~40. `render(pose)` puts it in
    the physics world's pose and takes the camera image, so the physics world never loads visual meshes.
    """

    def __init__(self, model, cube_size: float, width: int, height: int):
        self.client = connect()
        c = self.client
        self.frames = Frames(model.base_position, model.base_orientation)
        self.body = p.loadURDF(str(description_variant(Path(model.urdf), "collision")), model.base_position,
                               model.base_orientation, useFixedBase=True, physicsClientId=c)
        self.joints = list(range(p.getNumJoints(self.body, physicsClientId=c)))
        build_picture_table(c, self.frames)
        self.cubes = build_cubes(c, cube_size, cube_mass(cube_size), CUBE_FRICTION)
        self.size = (width, height)
        self.camera = camera_matrices(width, height, self.frames)

    def render(self, pose: Pose) -> np.ndarray:
        q, cubes = pose
        c = self.client
        for j, value in zip(self.joints, q):
            p.resetJointState(self.body, j, value, physicsClientId=c)
        for body, (position, orientation) in zip(self.cubes, cubes):
            p.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=c)
        return render(c, *self.size, *self.camera, gui=False)

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)

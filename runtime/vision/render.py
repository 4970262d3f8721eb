"""`CameraRig`: the camera's colour and depth images of the physics world, rendered on the CPU.

Like the GIF's `scene.Mirror`, the rig is a picture-only PyBullet client of its own (DIRECT, no
collision world stepping): the robot drawn with its collision shapes, the table and floor, and the
three cubes as tagged meshes (runtime/vision/markers.py). `render(pose)` puts it in the physics
world's pose (every joint, every cube) and takes one `getCameraImage` with PyBullet's tiny
renderer through the camera's own K (runtime/vision/camera_file.py), so the arm hides what it
hides in the physics world. The depth buffer becomes metres along the optical axis, with the
camera file's noise (per pixel, growing with the square of the distance, as a stereo camera's).

`Look` is what the perturbations change (runtime/perturb.py): the light's direction and
brightness and the image noise; the default is a plain lit lab. `aim(camera)` mounts the rig's
camera elsewhere (a miscalibration perturbation moves it while the detector keeps the file's
pose). Depth noise and image noise draw from their own streams of the episode's seed, so adding
image noise leaves the depth noise as it was.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agentpkg.runtime.robots.sim import connect, description_variant, p
from agentpkg.runtime.vision import markers
from agentpkg.runtime.vision.camera_file import CameraModel
from agentpkg.runtime.worlds import scene


@dataclass(frozen=True)
class Look:
    """The scene's light and the sensor's noise: what lighting and image-noise perturbations change."""

    light_direction: tuple[float, float, float] = (0.6, -0.4, 1.0)
    brightness: float = 1.0  # the light's colour scale: 0.4 a dim room, 1.0 the default lab
    ambient: float = 0.6  # PyBullet's ambient coefficient
    image_noise: float = 0.0  # std of Gaussian pixel noise, in 0..255 levels


class CameraRig:
    """The camera's view of the scene, in the physics world's pose: `render(pose) -> (rgb, depth)`."""

    def __init__(self, model, cube_size: float, camera: CameraModel, look: Look | None = None, seed: int = 0):
        self.client = connect()
        c = self.client
        self.camera, self.look = camera, look or Look()
        self.frames = scene.Frames(model.base_position, model.base_orientation)
        self.body = p.loadURDF(str(description_variant(Path(model.urdf), "collision")), model.base_position,
                               model.base_orientation, useFixedBase=True, physicsClientId=c)
        self.joints = list(range(p.getNumJoints(self.body, physicsClientId=c)))
        scene.build_picture_table(c, self.frames)
        mesh, atlases = markers.assets(round(float(cube_size), 4), len(scene.CUBE_COLORS))
        self.cubes = []
        for atlas in atlases:
            shape = p.createVisualShape(p.GEOM_MESH, fileName=mesh, physicsClientId=c)
            body = p.createMultiBody(0, -1, shape, [0.0, 0.0, -1.0], physicsClientId=c)
            p.changeVisualShape(body, -1, textureUniqueId=p.loadTexture(atlas, physicsClientId=c),
                                rgbaColor=[1, 1, 1, 1], physicsClientId=c)
            self.cubes.append(body)
        self.aim(camera)
        self.rng = np.random.default_rng(seed)
        self.image_rng = np.random.default_rng([seed, 0x1A6E])

    def aim(self, camera: CameraModel) -> None:
        """Renders through `camera` from now on: its mounting pose and its K."""
        self.camera = camera
        self.view = camera.view_matrix(self.frames.to_world)
        self.projection = camera.projection_matrix()

    def seed(self, seed: int) -> None:
        """The noise streams of an episode (depth and image noise are reproducible per episode seed)."""
        self.rng = np.random.default_rng([seed, 0xCA3E])
        self.image_rng = np.random.default_rng([seed, 0x1A6E])

    def render(self, pose: scene.Pose) -> tuple[np.ndarray, np.ndarray]:
        """(colour uint8 [H, W, 3], depth float32 [H, W, 1] in metres) of the scene in `pose`."""
        q, cubes = pose
        c, cam, look = self.client, self.camera, self.look
        for j, value in zip(self.joints, q):
            p.resetJointState(self.body, j, value, physicsClientId=c)
        for body, (position, orientation) in zip(self.cubes, cubes):
            p.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=c)
        _, _, rgba, buffer, _ = p.getCameraImage(
            cam.width, cam.height, self.view, self.projection, renderer=p.ER_TINY_RENDERER,
            lightDirection=list(look.light_direction), lightColor=[look.brightness] * 3,
            lightAmbientCoeff=look.ambient, shadow=0, physicsClientId=c)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)[..., :3]
        if look.image_noise:
            noisy = rgb + self.image_rng.normal(0.0, look.image_noise, rgb.shape)
            rgb = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        else:
            rgb = rgb.copy()
        depth = cam.linear_depth(np.asarray(buffer).reshape(cam.height, cam.width, 1))
        if cam.depth_noise:
            depth = depth + (self.rng.normal(0.0, cam.depth_noise, depth.shape) * depth ** 2).astype(np.float32)
        return rgb, np.clip(depth, 0.0, cam.far).astype(np.float32)

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)

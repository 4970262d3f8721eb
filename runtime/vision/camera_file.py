"""A camera as a data file: intrinsics (ROS CameraInfo's pinhole model), mounting pose in base_link, rate.

    name = "realsense_d435"
    description = "..."
    rate_hz = 5.0                       # frames per second the world renders and publishes

    [intrinsics]                        # pixels; OpenCV's convention (pixel centres at whole numbers)
    width = 640
    height = 480
    fx = 465.6
    fy = 465.6
    cx = 319.5
    cy = 239.5
    distortion = [0.0, 0.0, 0.0, 0.0, 0.0]   # plumb_bob k1 k2 t1 t2 k3 (the renderer draws none)

    [pose]                              # the camera in base_link (REP 103: x forward, z up)
    position = [1.0, 0.0, 0.7]
    look_at = [0.5, 0.0, 0.0]
    up = [0.0, 0.0, 1.0]

    [depth]                             # the aligned depth image, float32 metres along the optical axis
    near_m = 0.1
    far_m = 3.0
    noise_m = 0.001                     # Gaussian per pixel, times (z / 1 m)^2 as a stereo camera's grows

`load_camera(NAME_OR_PATH)` finds a shipped camera by name (runtime/vision/cameras/NAME.toml) or
reads a path, and validates everything (sizes, finite and bounded numbers, a pose that looks
somewhere); a camera file is as untrusted as any manifest. `CameraModel` gives what the renderer
and the detector need: K, the rotation and position of the optical frame (x right, y down, z
forward) in base_link, and PyBullet's view and projection matrices built from K, so that a point
the renderer draws at pixel (u, v) is the point K projects there.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field, model_validator

from agentpkg.manifests.base import StrictModel, validate_or_raise
from agentpkg.manifests.errors import ConfigError, NotFound, did_you_mean
from agentpkg.manifests.identifiers import Text
from agentpkg.manifests.port_types import MAX_IMAGE_ELEMENTS
from agentpkg.manifests.toml_safe import load_toml_file

SHIPPED = Path(__file__).resolve().parent / "cameras"
MAX_CAMERA_BYTES = 64 * 1024
MAX_SIDE = 4096
Metres = Annotated[float, Field(ge=-10.0, le=10.0, allow_inf_nan=False)]
Point = tuple[Metres, Metres, Metres]


class Intrinsics(StrictModel):
    width: int = Field(ge=16, le=MAX_SIDE)
    height: int = Field(ge=16, le=MAX_SIDE)
    fx: float = Field(gt=1.0, le=1e5, allow_inf_nan=False)
    fy: float = Field(gt=1.0, le=1e5, allow_inf_nan=False)
    cx: float = Field(ge=0.0, le=MAX_SIDE, allow_inf_nan=False)
    cy: float = Field(ge=0.0, le=MAX_SIDE, allow_inf_nan=False)
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _fits(self) -> Intrinsics:
        if self.width * self.height * 3 > MAX_IMAGE_ELEMENTS:
            raise ValueError(f"{self.width} x {self.height} colour pixels are over an image port's "
                             f"{MAX_IMAGE_ELEMENTS:,} values")
        if not (self.cx < self.width and self.cy < self.height):
            raise ValueError(f"the principal point ({self.cx:g}, {self.cy:g}) lies outside the "
                             f"{self.width} x {self.height} image")
        if any(not math.isfinite(d) or abs(d) > 10 for d in self.distortion):
            raise ValueError(f"distortion coefficients are finite and small, not {list(self.distortion)}")
        hfov = math.degrees(2 * math.atan(self.width / 2 / self.fx))
        if not 10.0 <= hfov <= 150.0:
            raise ValueError(f"fx = {self.fx:g} gives a {hfov:.0f}° horizontal field of view for {self.width} "
                             "pixels; a camera's is 10° to 150° (is fx in pixels?)")
        return self


class Mounting(StrictModel):
    position: Point
    look_at: Point
    up: Point = (0.0, 0.0, 1.0)

    @model_validator(mode="after")
    def _looks_somewhere(self) -> Mounting:
        forward = np.subtract(self.look_at, self.position)
        if np.linalg.norm(forward) < 0.05:
            raise ValueError("look_at is within 5 cm of position: the camera looks nowhere")
        if np.linalg.norm(np.cross(forward / np.linalg.norm(forward), self.up)) < 0.05:
            raise ValueError("up is (nearly) along the viewing direction: the image's roll is undefined")
        return self


class Depth(StrictModel):
    near_m: float = Field(default=0.1, gt=0.0, le=10.0, allow_inf_nan=False)
    far_m: float = Field(default=3.0, gt=0.0, le=100.0, allow_inf_nan=False)
    noise_m: float = Field(default=0.0, ge=0.0, le=0.1, allow_inf_nan=False)

    @model_validator(mode="after")
    def _ordered(self) -> Depth:
        if self.far_m <= self.near_m:
            raise ValueError(f"far_m ({self.far_m:g}) must be beyond near_m ({self.near_m:g})")
        return self


class CameraFile(StrictModel):
    name: str = Field(pattern=r"^[a-z0-9][a-z0-9_-]{0,63}$")
    description: Text = ""
    rate_hz: float = Field(default=5.0, ge=0.1, le=120.0, allow_inf_nan=False)
    intrinsics: Intrinsics
    pose: Mounting
    depth: Depth = Depth()


class CameraModel:
    """A validated camera: K, the optical frame in base_link, the renderer's matrices."""

    def __init__(self, spec: CameraFile, source: str):
        self.spec, self.source, self.name = spec, source, spec.name
        i = spec.intrinsics
        self.width, self.height = i.width, i.height
        self.K = np.array([[i.fx, 0.0, i.cx], [0.0, i.fy, i.cy], [0.0, 0.0, 1.0]])
        self.distortion = np.asarray(i.distortion, dtype=float)
        self.position = np.asarray(spec.pose.position, dtype=float)
        forward = np.subtract(spec.pose.look_at, self.position)
        z = forward / np.linalg.norm(forward)
        x = np.cross(z, spec.pose.up)
        x /= np.linalg.norm(x)
        self.R = np.stack([x, np.cross(z, x), z], axis=1)  # columns: the optical frame's axes in base_link
        self.near, self.far, self.depth_noise = spec.depth.near_m, spec.depth.far_m, spec.depth.noise_m
        self.rate_hz = spec.rate_hz

    def moved(self, position, look_at) -> CameraModel:
        """The same camera mounted elsewhere (a miscalibration, or a calibration's estimate)."""
        pose = self.spec.pose.model_copy(update={"position": tuple(position), "look_at": tuple(look_at)})
        return CameraModel(self.spec.model_copy(update={"pose": Mounting.model_validate(pose.model_dump())}),
                           self.source)

    def to_base(self, points_camera: np.ndarray) -> np.ndarray:
        """Points [N, 3] in the optical frame -> base_link."""
        return np.asarray(points_camera, dtype=float) @ self.R.T + self.position

    def project(self, points_base: np.ndarray) -> np.ndarray:
        """Points [N, 3] in base_link -> pixels [N, 2] (OpenCV's convention), ignoring distortion."""
        camera = (np.asarray(points_base, dtype=float) - self.position) @ self.R
        uvw = camera @ self.K.T
        return uvw[:, :2] / uvw[:, 2:3]

    def view_matrix(self, to_world=None) -> list[float]:
        """PyBullet's view matrix (column-major): OpenGL's camera at the mounting, looking along +z optical."""
        from agentpkg.runtime.robots.sim import p

        eye, target = self.position, self.position + self.R[:, 2]
        up = -self.R[:, 1]
        if to_world is not None:
            eye, target = np.asarray(to_world(eye)), np.asarray(to_world(target))
        return list(p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist()))

    def projection_matrix(self) -> list[float]:
        """OpenGL's projection from K: pixel (u, v) of a drawn point is K's projection of it (pixel centres
        at whole numbers, as OpenCV counts), near and far from [depth]."""
        (fx, _, cx), (_, fy, cy) = self.K[0], self.K[1]
        w, h, n, f = self.width, self.height, self.near, self.far
        m = np.array([[2 * fx / w, 0.0, 1 - 2 * (cx + 0.5) / w, 0.0],
                      [0.0, 2 * fy / h, 2 * (cy + 0.5) / h - 1, 0.0],
                      [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
                      [0.0, 0.0, -1.0, 0.0]])
        return m.T.reshape(-1).tolist()

    def linear_depth(self, buffer: np.ndarray) -> np.ndarray:
        """PyBullet's depth buffer (0..1, non-linear) -> metres along the optical axis."""
        n, f = self.near, self.far
        return (f * n / (f - (f - n) * np.asarray(buffer, dtype=np.float64))).astype(np.float32)

    def colour_port(self, name: str = "rgb") -> dict:
        return {"name": name, "type": "image", "shape": [self.height, self.width, 3], "dtype": "uint8",
                "unit": "1", "encoding": "rgb8", "layout": "HWC", "frame": "camera_optical",
                "description": f"{self.name}'s colour image"}

    def depth_port(self, name: str = "depth") -> dict:
        return {"name": name, "type": "image", "shape": [self.height, self.width, 1], "dtype": "float32",
                "unit": "m", "encoding": "depth32f", "layout": "HWC", "frame": "camera_optical",
                "range": [0.0, float(self.far)], "description": f"{self.name}'s depth along its optical axis"}


def shipped_cameras() -> list[str]:
    return sorted(path.stem for path in SHIPPED.glob("*.toml"))


@functools.lru_cache(maxsize=32)
def load_camera(spec: str) -> CameraModel:
    """A camera by shipped name or by path (anything with a / or ending in .toml), validated."""
    if "/" in spec or spec.endswith(".toml"):
        path = Path(spec).expanduser()
    else:
        names = shipped_cameras()
        if spec not in names:
            raise NotFound(f"no camera named '{spec}'{did_you_mean(spec, names)}",
                           hint=f"Shipped cameras: {', '.join(names)}; or give a camera file's path.")
        path = SHIPPED / f"{spec}.toml"
    data, _ = load_toml_file(path, "camera file", ConfigError, max_bytes=MAX_CAMERA_BYTES)
    return CameraModel(validate_or_raise(CameraFile, data, str(path), "camera file", ConfigError), str(path))

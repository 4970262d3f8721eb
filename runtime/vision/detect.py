"""Cube centres from a colour (and depth) image: OpenCV's ArUco detector, IPPE square-marker poses, depth.

For each tag found (runtime/vision/markers.py names its cube and face):

1. OpenCV's `solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)` gives the tag's pose in the optical frame,
   both of IPPE's solutions. A 40 mm tag spans ~25 px at 0.8 m, where the pose's distance along
   the ray is uncertain by centimetres, and the two solutions' normals can swap.
2. With depth, the tag's face is measured: the depth pixels inside the tag (its corners pulled
   halfway to its centre) back-projected through K, their mean a point on the face and their
   plane's normal the face's. Of IPPE's two solutions the one whose normal agrees with it is
   kept; a tag whose depth point and pose lie more than 1 cm apart across the line of sight (a
   finger in front, depth pixels off the face) is dropped. Along the line of sight they may differ
   by centimetres (IPPE's distance to a small tag is that uncertain; the depth's is the one used).
   Without depth, the solution with the smaller reprojection error and its own position.
3. The cube's centre is the point on the face less half a cube along the face's outward normal,
   moved to base_link with the camera's extrinsics; a cube seen by several tags takes their median.

`CubeDetector(camera, cube_size).detect(rgb, depth) -> {cube: Sighting}`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agentpkg.runtime.vision import markers
from agentpkg.runtime.vision.camera_file import CameraModel

# a tag whose depth point and pose lie further apart across the line of sight is dropped. Along it they
# may disagree by centimetres: a 16-27 px tag's IPPE distance is that uncertain, and depth's is not
DEPTH_AGREEMENT_M = 0.01
_GRID = np.linspace(-1.0, 1.0, 5)


@dataclass
class Sighting:
    cube: int
    position: np.ndarray  # the centre in base_link, m
    tags: int  # how many of its tags were seen


class CubeDetector:
    def __init__(self, camera: CameraModel, cube_size: float, cubes: int = 3):
        import cv2

        self.cv2, self.camera, self.cubes, self.half = cv2, camera, cubes, cube_size / 2
        parameters = cv2.aruco.DetectorParameters()
        parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.detector = cv2.aruco.ArucoDetector(markers.dictionary(), parameters)
        s = cube_size * markers.TAG_FRACTION / 2
        self.tag = np.array([[-s, s, 0.0], [s, s, 0.0], [s, -s, 0.0], [-s, -s, 0.0]], dtype=np.float32)
        self.K_inv = np.linalg.inv(camera.K)

    def tags(self, rgb: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """(tag id, its four corners [4, 2] in pixels) for every tag of a cube in the image."""
        gray = self.cv2.cvtColor(np.ascontiguousarray(rgb), self.cv2.COLOR_RGB2GRAY)
        corners, ids, _ = self.detector.detectMarkers(gray)
        if ids is None:
            return []
        return [(int(i), c.reshape(4, 2)) for i, c in zip(ids.ravel(), corners)
                if markers.cube_of(int(i), self.cubes) is not None]

    def detect(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> dict[int, Sighting]:
        found: dict[int, list[np.ndarray]] = {}
        for tag, corners in self.tags(rgb):
            centre = self._centre(corners, depth)
            if centre is not None:
                found.setdefault(markers.cube_of(tag, self.cubes) or 0, []).append(centre)
        return {cube: Sighting(cube, self.camera.to_base(np.median(np.stack(c), axis=0)[None])[0], len(c))
                for cube, c in found.items()}

    def _centre(self, corners: np.ndarray, depth: np.ndarray | None) -> np.ndarray | None:
        """The cube's centre in the optical frame from one tag, or None where the tag cannot be trusted."""
        cv2, cam = self.cv2, self.camera
        count, rvecs, tvecs, errors = cv2.solvePnPGeneric(self.tag, corners.astype(np.float32), cam.K,
                                                          cam.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not count:
            return None
        normals = [cv2.Rodrigues(r)[0][:, 2] for r in rvecs]  # each solution's tag z axis: out of the face
        positions = [np.asarray(t, dtype=float).ravel() for t in tvecs]
        face = self._face(corners, depth) if depth is not None else None
        if face is None:
            best = int(np.argmin(np.ravel(errors)))
            return positions[best] - normals[best] * self.half
        point, normal = face
        best = int(np.argmax([float(n @ normal) for n in normals]))
        ray = point / np.linalg.norm(point)
        apart = positions[best] - point
        if np.linalg.norm(apart - (apart @ ray) * ray) > DEPTH_AGREEMENT_M:
            return None
        return point - normal * self.half

    def _face(self, corners: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(a point on the tag's face, its outward normal), both from depth pixels inside the tag."""
        image = np.asarray(depth).reshape(depth.shape[0], depth.shape[1])
        centre = corners.mean(axis=0)
        inner = centre + 0.5 * (corners - centre)
        # a 5 x 5 grid over the inner quad (bilinear in its corners)
        a, b = np.meshgrid((_GRID + 1) / 2, (_GRID + 1) / 2)
        top = inner[0] + (inner[1] - inner[0]) * a[..., None]
        bottom = inner[3] + (inner[2] - inner[3]) * a[..., None]
        pixels = (top + (bottom - top) * b[..., None]).reshape(-1, 2)
        cols = np.clip(np.rint(pixels[:, 0]).astype(int), 0, image.shape[1] - 1)
        rows = np.clip(np.rint(pixels[:, 1]).astype(int), 0, image.shape[0] - 1)
        z = image[rows, cols].astype(float)
        valid = np.isfinite(z) & (z > self.camera.near) & (z < self.camera.far * 0.999)
        if valid.sum() < 6:
            return None
        rays = np.column_stack([pixels[valid], np.ones(int(valid.sum()))]) @ self.K_inv.T
        points = rays * z[valid, None]
        mean = points.mean(axis=0)
        normal = np.linalg.svd(points - mean)[2][-1]
        if normal @ mean > 0:  # point it back at the camera: out of the face
            normal = -normal
        return mean, normal

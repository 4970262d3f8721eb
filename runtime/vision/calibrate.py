"""A camera's extrinsics (its pose in base_link) from a marker board lying on the table.

The board is an OpenCV ArUco GridBoard printed on an A4 sheet: 4 x 3 DICT_4X4_50 markers, 55 mm
with 14 mm gaps (262 x 193 mm), ids 20..31, clear of the cubes' 0..17 (runtime/vision/markers.py).
It lies face up on the table with its centre at a known point of base_link (`Board.centre`, the
workspace centre by default) and its rows along base_link's x: the marker with the first id at
the corner towards -x and +y. Its marker corners are then known points of base_link.

`estimate(camera, rgb, depth, board)` finds the markers in a colour image, measures the board's
pose in the optical frame (from the depth image's plane of the sheet and the corners' rays, or
OpenCV's planar PnP without depth) and turns it into the camera's pose in base_link. `render_board(rig, board)` draws the scene a
simulated camera sees for it: the board on the table in the rig's own PyBullet client
(runtime/vision/render.py), the arm in its ready pose, no cubes. `calibrated(camera, estimate)`
is the camera file with the estimated [pose] (position, the table point it looks at, and its
image's up, so that a roll is kept), which the camera_aruco node takes with
`params.calibration = "FILE"`; `camera_file_text` writes it in the camera file's TOML.
"""
from __future__ import annotations

import functools
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agentpkg.manifests.errors import ConfigError
from agentpkg.runtime.vision import markers
from agentpkg.runtime.vision.camera_file import CameraFile, CameraModel, Mounting

COLUMNS, ROWS = 4, 3
MARKER_M, GAP_M = 0.055, 0.014
FIRST_ID = 20  # the cubes carry 0 .. 6 * 3 - 1
SHEET_M = (0.297, 0.210)  # A4 landscape: x, y
PAPER_M = 0.0005  # the sheet's top above the table (and clear of its surface in the renderer's depth test)
PIXELS_PER_M = 4000  # the printed sheet's texture: 4 pixels per mm, a 220-pixel marker
MIN_MARKERS = 4  # fewer seen: no estimate (16 corners on a plane at least)


def grid_board():
    import cv2

    ids = np.arange(FIRST_ID, FIRST_ID + COLUMNS * ROWS)
    return cv2.aruco.GridBoard((COLUMNS, ROWS), MARKER_M, GAP_M, markers.dictionary(), ids)


BOARD_SIZE_M = (COLUMNS * MARKER_M + (COLUMNS - 1) * GAP_M, ROWS * MARKER_M + (ROWS - 1) * GAP_M)


@dataclass(frozen=True)
class Board:
    """Where the board lies: its centre on the table in base_link (m)."""

    centre: tuple[float, float] = (0.5, 0.0)

    def to_base(self, points_board: np.ndarray) -> np.ndarray:
        """OpenCV's board frame (origin at the first marker's outer corner, x along a row, y down the
        printed image, z into the sheet) -> base_link, for the sheet lying face up as the module says."""
        w, h = BOARD_SIZE_M
        origin = np.array([self.centre[0] - w / 2, self.centre[1] + h / 2, PAPER_M])
        return np.asarray(points_board, dtype=float) * [1.0, -1.0, -1.0] + origin

    def rotation(self) -> np.ndarray:
        """The board frame's axes in base_link (columns)."""
        return np.diag([1.0, -1.0, -1.0])


@dataclass
class Estimate:
    R: np.ndarray  # the optical frame's axes in base_link (columns), as CameraModel.R
    position: np.ndarray  # the optical centre in base_link, m
    markers: list[int]  # the board's marker ids seen
    reprojection_px: float  # RMS over the corners used

    def error(self, truth: CameraModel) -> tuple[float, float]:
        """(position error in mm, rotation error in degrees) against a camera's pose."""
        return pose_difference(self.R, self.position, truth.R, truth.position)


def pose_difference(R_a: np.ndarray, t_a: np.ndarray, R_b: np.ndarray, t_b: np.ndarray) -> tuple[float, float]:
    """(distance in mm, angle of the rotation between them in degrees)."""
    cos = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.linalg.norm(np.subtract(t_a, t_b)) * 1000.0), math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def board_tags(rgb: np.ndarray) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The board's markers in a colour image: (corners [1, 4, 2] each, their ids [N, 1]) as OpenCV gives them."""
    import cv2

    parameters = cv2.aruco.DetectorParameters()
    # AprilTag's edge fit: the corners' RMS off the solved pose 0.3 px, where sub-pixel refinement leaves 0.65
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
    detector = cv2.aruco.ArucoDetector(markers.dictionary(), parameters)
    gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return [], None
    keep = [i for i, marker in enumerate(ids.ravel()) if FIRST_ID <= marker < FIRST_ID + COLUMNS * ROWS]
    return [corners[i] for i in keep], (ids[keep] if keep else None)


def estimate(camera: CameraModel, rgb: np.ndarray, depth: np.ndarray | None = None, board: Board = Board()) -> Estimate:
    """The camera's pose in base_link from one colour image of the board (K and distortion from
    `camera`) and, where given, its aligned depth image; a ConfigError says how many of the board's
    markers were found when too few were.

    With depth, the sheet's plane is measured (the depth pixels inside the markers' hull, fitted
    with the outliers, an arm in front, trimmed away), each marker corner's pixel ray is cut with
    it, and the corners' 3D points are aligned with the board's (Kabsch): 1.2 to 1.7 mm and 0.05
    to 0.11° from the pose the shipped camera was rendered from (12 poses up to 4 cm and 3° off its
    file), where the planar PnP on the corners alone is up to 2.8 mm and 0.22° off (the view is
    oblique: a plane seen from afar pins its tilt worst). Without depth (a photo), that PnP: IPPE, refined by
    Levenberg-Marquardt.
    """
    import cv2

    corners, ids = board_tags(rgb)
    seen = sorted(int(i) for i in ids.ravel()) if ids is not None else []
    if len(seen) < MIN_MARKERS:
        raise ConfigError(f"calibration board not found: {len(seen)} of its {COLUMNS * ROWS} markers (ids "
                          f"{FIRST_ID}-{FIRST_ID + COLUMNS * ROWS - 1}) seen, {MIN_MARKERS} needed",
                          hint=f"Lay the board face up with its centre at {board.centre[0]:g}, {board.centre[1]:g} "
                               "(base_link) in the camera's view, unhidden by the arm (docs/perception.md, "
                               "Calibration).")
    objects, pixels = grid_board().matchImagePoints(corners, ids)
    objects, pixels = objects.reshape(-1, 3).astype(np.float64), pixels.reshape(-1, 2).astype(np.float64)
    found = _from_depth(camera, objects, pixels, depth) if depth is not None else None
    if found is None:
        count, rvecs, tvecs, errors = cv2.solvePnPGeneric(objects, pixels, camera.K, camera.distortion,
                                                          flags=cv2.SOLVEPNP_IPPE)
        best = int(np.argmin(np.ravel(errors)))
        rvec, tvec = cv2.solvePnPRefineLM(objects, pixels, camera.K, camera.distortion, rvecs[best], tvecs[best])
        found = cv2.Rodrigues(rvec)[0], np.ravel(tvec)
    R_cb, t = found
    projected = cv2.projectPoints(objects, cv2.Rodrigues(R_cb)[0], t, camera.K, camera.distortion)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((projected - pixels) ** 2, axis=1))))
    # optical <- board is (R_cb, t); base <- board is (A, origin): base <- optical is (A R_cb^T, origin - A R_cb^T t)
    R = board.rotation() @ R_cb.T
    origin = board.to_base(np.zeros((1, 3)))[0]
    return Estimate(R=R, position=origin - R @ t, markers=seen, reprojection_px=rms)


def _from_depth(camera: CameraModel, objects: np.ndarray, pixels: np.ndarray,
                depth: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(R, t) of the board in the optical frame from the sheet's depth plane and the corners' rays,
    or None where too little of the sheet has depth."""
    import cv2

    image = np.asarray(depth, dtype=np.float64).reshape(depth.shape[0], depth.shape[1])
    hull = cv2.convexHull(pixels.astype(np.float32)).reshape(-1, 2)
    mask = np.zeros(image.shape, np.uint8)
    cv2.fillConvexPoly(mask, np.rint(hull).astype(np.int32), 1)
    rows, cols = np.nonzero(cv2.erode(mask, np.ones((5, 5), np.uint8)))
    z = image[rows, cols]
    valid = np.isfinite(z) & (z > camera.near) & (z < camera.far * 0.999)
    if valid.sum() < 200:
        return None
    K_inv = np.linalg.inv(camera.K)
    points = (np.column_stack([cols[valid], rows[valid], np.ones(int(valid.sum()))]) @ K_inv.T) * z[valid, None]
    for _ in range(3):  # trim what is off the plane: an arm or a cube in front of the sheet
        mean = points.mean(axis=0)
        normal = np.linalg.svd(points - mean, full_matrices=False)[2][-1]
        off = np.abs((points - mean) @ normal)
        points = points[off <= 3.0 * off.std() + 1e-4]
    mean = points.mean(axis=0)
    normal = np.linalg.svd(points - mean, full_matrices=False)[2][-1]
    rays = np.column_stack([pixels, np.ones(len(pixels))]) @ K_inv.T
    corners = rays * (float(normal @ mean) / (rays @ normal))[:, None]
    # Kabsch: corners = R objects + t
    mo, mc = objects.mean(axis=0), corners.mean(axis=0)
    U, _, Vt = np.linalg.svd((objects - mo).T @ (corners - mc))
    flip = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ flip @ U.T
    return R, mc - R @ mo


def calibrated(camera: CameraModel, found: Estimate) -> CameraModel:
    """`camera` with the estimated pose: position, the point on the table (z = 0) its optical axis
    meets (1 m along it when it looks no lower than the horizon), and its image's up."""
    axis = found.R[:, 2]
    reach = -found.position[2] / axis[2] if axis[2] < -0.05 else 1.0
    look_at = found.position + axis * reach
    pose = Mounting(position=tuple(_rounded(found.position)), look_at=tuple(_rounded(look_at)),
                    up=tuple(_rounded(-found.R[:, 1])))
    return CameraModel(camera.spec.model_copy(update={"pose": pose}), camera.source)


def _rounded(values: np.ndarray) -> list[float]:
    return [round(float(v), 6) for v in values]


def camera_file_text(camera: CameraModel, note: str) -> str:
    """The camera file (runtime/vision/camera_file.py's TOML) of `camera`, with a comment first."""
    import tomli_w

    data = camera.spec.model_dump(mode="json")
    CameraFile.model_validate(data)  # what is written reads back
    comments = "".join(f"# {line}\n" for line in note.splitlines())
    return comments + tomli_w.dumps(data)


@functools.lru_cache(maxsize=1)
def board_assets() -> tuple[str, str]:
    """(the sheet's OBJ, its texture PNG), written once per process into a private cache folder."""
    import cv2

    folder = Path(tempfile.mkdtemp(prefix="agentpkg-board-"))
    sheet_w, sheet_h = (round(s * PIXELS_PER_M) for s in SHEET_M)
    board_w, board_h = (round(s * PIXELS_PER_M) for s in BOARD_SIZE_M)
    image = np.full((sheet_h, sheet_w), 255, np.uint8)
    left, top = (sheet_w - board_w) // 2, (sheet_h - board_h) // 2
    image[top:top + board_h, left:left + board_w] = grid_board().generateImage((board_w, board_h), marginSize=0,
                                                                               borderBits=1)
    texture = folder / "board.png"
    cv2.imwrite(str(texture), image)
    # the sheet in the board body's frame (base_link's axes at the sheet's centre): the image's top edge
    # towards +y, its right edge towards +x, texture v up the image as OBJ counts it
    hx, hy = SHEET_M[0] / 2, SHEET_M[1] / 2
    mesh = folder / "board.obj"
    mesh.write_text("\n".join([
        "# the calibration board: one textured quad, face up",
        f"v {-hx:.6f} {-hy:.6f} 0", f"v {hx:.6f} {-hy:.6f} 0", f"v {hx:.6f} {hy:.6f} 0", f"v {-hx:.6f} {hy:.6f} 0",
        "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", "vn 0 0 1",
        "f 1/1/1 2/2/1 3/3/1 4/4/1"]) + "\n", encoding="ascii")
    return str(mesh), str(texture)


def place_board(rig, board: Board) -> int:
    """The board as a body of the rig's PyBullet client, where `board` says (its id)."""
    from agentpkg.runtime.robots.sim import p

    c = rig.client
    mesh, texture = board_assets()
    shape = p.createVisualShape(p.GEOM_MESH, fileName=mesh, physicsClientId=c)
    position = rig.frames.to_world((board.centre[0], board.centre[1], PAPER_M))
    body = p.createMultiBody(0, -1, shape, position, rig.frames.base[1], physicsClientId=c)
    p.changeVisualShape(body, -1, textureUniqueId=p.loadTexture(texture, physicsClientId=c), rgbaColor=[1, 1, 1, 1],
                        physicsClientId=c)
    return body


def ready_joints(rig, model) -> list[float]:
    """Every joint of the rig's robot: the arm in its ready pose, the fingers open."""
    from agentpkg.runtime.robots.sim import p

    c = rig.client
    names = [p.getJointInfo(rig.body, j, physicsClientId=c)[1].decode() for j in rig.joints]
    q = [0.0] * len(names)
    for name, value in zip(model.arm_joints, model.ready):
        q[names.index(name)] = float(value)
    for name in model.finger_joints:
        q[names.index(name)] = float(model.finger_open)
    return q


def render_board(rig, model, board: Board = Board()) -> tuple[np.ndarray, np.ndarray]:
    """(colour, depth) the rig's camera sees of the board on the table, the arm ready, no cubes."""
    body = place_board(rig, board)
    try:
        hidden = ((0.0, 0.0, -1.0), (0.0, 0.0, 0.0, 1.0))  # under the floor
        return rig.render((ready_joints(rig, model), [hidden] * len(rig.cubes)))
    finally:
        from agentpkg.runtime.robots.sim import p

        p.removeBody(body, physicsClientId=rig.client)

"""The ArUco tags on the cubes and the textured cube mesh the camera's renderer draws.

Each cube carries a tag on each of its six faces, from OpenCV's DICT_4X4_50 (the common 4x4-bit
dictionary of printed tags): face f of cube i has id `6 i + f`, so any visible face names its cube.
A tag is 40 mm across its black border on a 50 mm face, leaving a 5 mm white margin as a printed
label would. The mesh is a cube of 24 vertices (four per face, so each face maps its own square of
a 3 x 2 texture atlas), written as an OBJ with its atlas PNG into a cache folder once per process:
PyBullet loads meshes and textures from files only.

`FACES` gives each face's outward normal and the axes its tag image is laid along (image right =
`u`, image up = `v`), so the face's tag is seen unmirrored from outside.
"""
from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np

DICTIONARY = "DICT_4X4_50"
FACES_PER_CUBE = 6
TAG_FRACTION = 0.8  # of the face: a 40 mm tag on a 50 mm cube
ATLAS_CELL = 256  # pixels per face in the texture atlas
# (outward normal, image-right axis, image-up axis) per face, in the cube's frame
FACES = (((0, 0, 1), (1, 0, 0), (0, 1, 0)), ((0, 0, -1), (1, 0, 0), (0, -1, 0)),
         ((1, 0, 0), (0, 1, 0), (0, 0, 1)), ((-1, 0, 0), (0, -1, 0), (0, 0, 1)),
         ((0, 1, 0), (-1, 0, 0), (0, 0, 1)), ((0, -1, 0), (1, 0, 0), (0, 0, 1)))


def marker_id(cube: int, face: int) -> int:
    return FACES_PER_CUBE * cube + face


def cube_of(marker: int, cubes: int) -> int | None:
    """The cube a tag id belongs to, or None for an id no cube carries."""
    cube = int(marker) // FACES_PER_CUBE
    return cube if 0 <= int(marker) and cube < cubes else None


def dictionary():
    import cv2

    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICTIONARY))


def atlas_image(cube: int) -> np.ndarray:
    """RGB uint8 [2 cell, 3 cell, 3]: face f's tag (white margin around it) in row f // 3, column f % 3."""
    import cv2

    cell = ATLAS_CELL
    image = np.full((2 * cell, 3 * cell), 255, np.uint8)
    side, margin = int(round(cell * TAG_FRACTION)), int(round(cell * (1 - TAG_FRACTION) / 2))
    for face in range(FACES_PER_CUBE):
        tag = cv2.aruco.generateImageMarker(dictionary(), marker_id(cube, face), side)
        row, col = divmod(face, 3)
        image[row * cell + margin:row * cell + margin + side, col * cell + margin:col * cell + margin + side] = tag
    return np.repeat(image[:, :, None], 3, axis=2)


def cube_obj(half: float) -> str:
    """The cube's OBJ text: four vertices per face with the face's atlas square as texture coordinates."""
    lines, faces = [], []
    for f, (n, u, v) in enumerate(FACES):
        n, u, v = (np.asarray(a, dtype=float) for a in (n, u, v))
        row, col = divmod(f, 3)
        u0, u1, v0, v1 = col / 3, (col + 1) / 3, 1 - (row + 1) / 2, 1 - row / 2
        for a, b, tu, tv in ((-1, -1, u0, v0), (1, -1, u1, v0), (1, 1, u1, v1), (-1, 1, u0, v1)):
            x = half * (n + a * u + b * v)
            lines += [f"v {x[0]:.6f} {x[1]:.6f} {x[2]:.6f}", f"vt {tu:.6f} {tv:.6f}"]
        lines.append(f"vn {n[0]:g} {n[1]:g} {n[2]:g}")
        k = 4 * f + 1
        faces.append(f"f {k}/{k}/{f + 1} {k + 1}/{k + 1}/{f + 1} {k + 2}/{k + 2}/{f + 1} {k + 3}/{k + 3}/{f + 1}")
    return "\n".join(["# a tagged cube: 24 vertices, one atlas square per face", *lines, *faces]) + "\n"


@functools.lru_cache(maxsize=8)
def assets(cube_size: float, cubes: int = 3) -> tuple[str, tuple[str, ...]]:
    """(the OBJ file, one atlas PNG per cube), written once per process into a private cache folder."""
    import cv2

    folder = Path(tempfile.mkdtemp(prefix="agentpkg-tags-"))
    mesh = folder / f"cube_{cube_size * 1000:.1f}mm.obj"
    mesh.write_text(cube_obj(cube_size / 2), encoding="ascii")
    atlases = []
    for cube in range(cubes):
        path = folder / f"atlas_{cube}.png"
        cv2.imwrite(str(path), atlas_image(cube)[:, :, ::-1])
        atlases.append(str(path))
    return str(mesh), tuple(atlases)

"""What the runtime, the training simulation and the IK module know about an arm, and where arms are found.

A `RobotModel` (the URDF, the arm joints in order, limits, the TCP, the gripper joints and widths,
the ready configuration with the gripper pointing down, where the base sits on the table and the
stacking workspace) is built from a robot description, `robot.toml` beside a URDF
(`runtime.robots.description`, docs/robots.md): no arm is written in Python. Link lengths are
never repeated here: FK comes from the URDF (`RobotModel.chain`).

`get_robot(NAME_OR_FILE)` finds a description, in this order:
1. by name in the shipped folder, `runtime/robots/descriptions/<name>/robot.toml` (a shipped name
   cannot be shadowed: an agent bound to it always means the same arm);
2. by name in the user folders: `--robots DIR` (or `AGENTPKG_ROBOTS`), then `$AGENTPKG_HOME/robots`,
   each as `<dir>/<name>/robot.toml`;
3. by path: anything with a `/` or ending in `.toml` is a robot file, or a folder holding one.

Frames: every position is in the robot's `base_link` frame. The table top is the plane z = 0 of
that frame (the base stands on the table), so a cube resting on the table has its centre at
z = cube_size / 2.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from manifests.errors import ManifestError, NotFound, did_you_mean
from manifests.identifiers import REFERENCE_RE, show
from runtime.robots.kinematics import KinematicChain

SHIPPED_DIR = Path(__file__).parent / "descriptions"
ROBOT_FILE = "robot.toml"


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
    workspace: Workspace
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


def is_path(spec: str) -> bool:
    """A robot spec with a `/` or ending in `.toml` is a path; anything else is a name."""
    return "/" in spec or "\\" in spec or spec.endswith(".toml")


def user_dirs(robots_dir: str | Path | None = None) -> list[Path]:
    """The user folders searched by name after the shipped one: `--robots`/`AGENTPKG_ROBOTS`, then `$AGENTPKG_HOME/robots`."""
    from client.settings import get_settings

    settings = get_settings()
    chosen = robots_dir or settings.robots
    return ([Path(chosen).expanduser()] if chosen else []) + [settings.home / "robots"]


class FoundRobot(NamedTuple):
    name: str
    path: Path  # its robot.toml
    where: str  # shipped | user | shadowed
    shadowed_by: Path | None = None  # for where = 'shadowed': the robot.toml the name means instead


def list_robots(robots_dir: str | Path | None = None) -> list[FoundRobot]:
    """Every robot found by name, the one a name means first; a robot whose name a folder searched
    earlier already has (the shipped one, or an earlier user folder's) is listed as 'shadowed', with
    the file that shadows it."""
    found, first, searched = [], {}, set()
    for where, folder in [("shipped", SHIPPED_DIR)] + [("user", d) for d in user_dirs(robots_dir)]:
        try:
            if folder.resolve() in searched:  # --robots naming $AGENTPKG_HOME/robots: one folder, listed once
                continue
            searched.add(folder.resolve())
            candidates = sorted(folder.iterdir()) if folder.is_dir() else []
        except OSError:
            continue
        for sub in candidates[:1000]:
            if (sub / ROBOT_FILE).is_file():
                if sub.name in first:
                    found.append(FoundRobot(sub.name, sub / ROBOT_FILE, "shadowed", first[sub.name]))
                else:
                    first[sub.name] = sub / ROBOT_FILE
                    found.append(FoundRobot(sub.name, sub / ROBOT_FILE, where))
    return found


def find_robot_file(spec: str, robots_dir: str | Path | None = None) -> tuple[Path, str | None]:
    """(the robot file `spec` names, the name it was found under, or None when given by path)."""
    if is_path(spec):
        path = Path(spec).expanduser()
        path = path / ROBOT_FILE if path.is_dir() else path
        if not path.is_file():
            raise NotFound(f"No robot file at {show(spec, 120)}.",
                           hint="Give a robot name (`runtime robot list`), a robot.toml, or a folder holding one.")
        return path, None
    if not REFERENCE_RE.match(spec):  # a name is one folder: never '..', never empty
        raise NotFound(f"'{show(spec)}' is neither a robot name nor a robot file.",
                       hint="A name is lowercase letters, digits, _ and - (`runtime robot list`); a path has a '/' "
                            "or ends in .toml.")
    for where, folder in [("shipped", SHIPPED_DIR)] + [("user", d) for d in user_dirs(robots_dir)]:
        path = folder / spec / ROBOT_FILE
        if path.is_file():
            return path, spec
    names = sorted({found.name for found in list_robots(robots_dir)})
    folders = ", ".join(str(d) for d in user_dirs(robots_dir))
    raise NotFound(
        f"Unknown robot '{show(spec)}'{did_you_mean(spec, names)}.",
        hint=f"Known robots: {', '.join(names) or 'none'}. A new arm is a folder <name>/robot.toml in {folders} "
             "(or give the file's path); see docs/robots.md.",
    )


@functools.lru_cache(maxsize=64)
def _load(path: str, stamp: tuple[int, int], expected: str | None) -> RobotModel:
    from runtime.robots.description import load_robot_file

    return load_robot_file(Path(path), expected_name=expected)


def get_robot(spec: str, robots_dir: str | Path | None = None) -> RobotModel:
    """The validated model a robot name or file names (see the module docstring for the order);
    `NotFound` with a suggestion, or one `ManifestError` listing every problem of its file.

    Cached per file and modification: the same file gives the same (identical) model."""
    path, expected = find_robot_file(spec, robots_dir)
    try:
        info = path.stat()
    except OSError as error:
        raise NotFound(f"Cannot read the robot file {show(path, 120)} ({error.strerror or error}).") from None
    model = _load(str(path.resolve()), (info.st_mtime_ns, info.st_size), expected)
    if not REFERENCE_RE.match(model.name):
        # an agent trained on it records this name, and manifests name robots by plain names only
        raise ManifestError(f"{show(path, 120)}: name '{show(model.name)}' is not a robot name: agents are bound to "
                            "a robot by its name, which is lowercase letters, digits, _ and - (no '.', '/' or "
                            "capitals)", hint="Rename it (and its folder), e.g. 'my_arm'.")
    shipped = SHIPPED_DIR / model.name / ROBOT_FILE
    if expected is None and shipped.is_file() and shipped.resolve() != path.resolve():
        # agents are bound to a robot by name: a file that borrows a shipped name would pass for that arm
        raise ManifestError(f"{show(path, 120)}: name '{show(model.name)}' is a shipped robot's name, and this is "
                            "not that robot's file", hint="Give your description its own name (and folder).")
    return model


def robot_names(robots_dir: str | Path | None = None) -> list[str]:
    """Every robot name found (shipped first wins), sorted."""
    return sorted({found.name for found in list_robots(robots_dir) if found.where != "shadowed"})

"""Finding robots by name or path: `get_robot` gives the validated, cached `RobotModel`
(runtime/robots/models.py) that `runtime/robots/description.py` builds from the file found.

`get_robot(NAME_OR_FILE)` finds a description, in this order:
1. by name in the shipped folder, `runtime/robots/descriptions/<name>/robot.toml` (a shipped name
   cannot be shadowed: an agent bound to it always means the same arm);
2. by name in the user folders: `--robots DIR` (or `AGENTPKG_ROBOTS`), then `$AGENTPKG_HOME/robots`,
   each as `<dir>/<name>/robot.toml`;
3. by path: anything with a `/` or ending in `.toml` is a robot file, or a folder holding one.

Names are plain (`[a-z0-9][a-z0-9_-]*`): a package names its robot, never a file.
"""
from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

from agentpkg.manifests.errors import ManifestError, NotFound, did_you_mean
from agentpkg.manifests.identifiers import REFERENCE_RE, show
from agentpkg.runtime.robots.description import load_robot_file
from agentpkg.runtime.robots.models import ROBOT_FILE, SHIPPED_DIR, RobotModel


def is_path(spec: str) -> bool:
    """A robot spec with a `/` or ending in `.toml` is a path; anything else is a name."""
    return "/" in spec or "\\" in spec or spec.endswith(".toml")


def user_dirs(robots_dir: str | Path | None = None) -> list[Path]:
    """The user folders searched by name after the shipped one: `--robots`/`AGENTPKG_ROBOTS`, then `$AGENTPKG_HOME/robots`."""
    from agentpkg.client.settings import get_settings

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

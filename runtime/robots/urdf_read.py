"""Reading a robot description's URDF as untrusted input: only the names and limits the checks need.

Bounded before parsing (8 MiB, no DOCTYPE or ENTITY declarations: entity expansion is how a few
kilobytes of XML become gigabytes), kept inside the robot's folder (or pybullet_data's, for
`urdf = "pybullet_data:..."`), and every mesh file it names must lie inside that folder too,
because PyBullet opens whatever a URDF names. Its joints must form one bounded tree
(`runtime.robots.urdf_tree`: at most 256 links and 256 joints, 64 deep, no cycles) before anything
walks them.
"""
from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from agentpkg.manifests.identifiers import check_file_path, show
from agentpkg.manifests.problems import Problem
from agentpkg.runtime.robots.urdf_tree import URDF, Edge, size_problems, tree_problems

PYBULLET_DATA = "pybullet_data:"
URDF_MAX_BYTES = 8 * 1024 * 1024


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    kind: str
    parent: str
    child: str
    limits: dict[str, float | None]  # lower, upper, velocity, effort: None when absent or unparsable
    unparsable: tuple[str, ...]


@dataclass(frozen=True)
class Urdf:
    path: Path
    sha256: str
    joints: dict[str, UrdfJoint]
    links: set[str]
    meshes: list[str]


def urdf_location(urdf: str, folder: Path) -> tuple[Path, Path]:
    """(the URDF's path, the folder it must stay inside): pybullet_data's folder or the robot's."""
    if urdf.startswith(PYBULLET_DATA):
        import pybullet_data

        root = Path(pybullet_data.getDataPath())
        return root / urdf.removeprefix(PYBULLET_DATA), root
    return folder / urdf, folder


def read_urdf(path: Path, inside: Path, problems: list[Problem]) -> Urdf | None:
    """The joints and links of the URDF at `path`, or None with the reasons added to `problems`."""
    try:
        real, root = path.resolve(), inside.resolve()
    except OSError as error:
        problems.append(Problem(URDF, f"cannot resolve {show(path, 120)} ({error.strerror or error})"))
        return None
    if not real.is_relative_to(root):
        problems.append(Problem(URDF, f"{show(path, 120)} leads outside the robot's folder {show(root, 120)} "
                        "(a link?): keep the URDF beside robot.toml"))
        return None
    if not real.is_file():
        problems.append(Problem(URDF, f"no file at {show(path, 120)}: put the URDF there or fix the path"))
        return None
    with real.open("rb") as handle:
        raw = handle.read(URDF_MAX_BYTES + 1)
    if len(raw) > URDF_MAX_BYTES:
        problems.append(Problem(URDF, f"{show(path.name)} is over {URDF_MAX_BYTES // (1024 * 1024)} MiB; refused"))
        return None
    if b"<!DOCTYPE" in raw or b"<!ENTITY" in raw:
        # entity expansion is how an XML file of a few kilobytes becomes gigabytes in memory
        problems.append(Problem(URDF, f"{show(path.name)} declares a DOCTYPE or ENTITY; URDFs need neither: remove it"))
        return None
    try:
        root_el = ET.fromstring(raw)
    except ET.ParseError as error:
        problems.append(Problem(URDF, f"{show(path.name)} is not valid XML ({error})"))
        return None
    joint_els, link_els = root_el.findall("joint"), root_el.findall("link")
    too_many = size_problems(path.name, len(link_els), len(joint_els))
    if too_many:
        problems += too_many
        return None
    edges = [Edge(el.get("name", ""), _link_of(el, "parent"), _link_of(el, "child")) for el in joint_els]
    broken = tree_problems(path.name, edges, [el.get("name", "") for el in link_els])
    if broken:
        problems += broken
        return None
    joints = {}
    for el, edge in zip(joint_els, edges):
        limit = el.find("limit")
        values, unparsable = {}, []
        for key in ("lower", "upper", "velocity", "effort"):
            text = limit.get(key) if limit is not None else None
            try:
                value = None if text is None else float(text)
            except ValueError:
                value = None
                unparsable.append(f"{key}=\"{show(text)}\"")
            values[key] = value if value is None or math.isfinite(value) else None
        joints[edge.name] = UrdfJoint(name=edge.name, kind=el.get("type", ""), parent=edge.parent, child=edge.child,
                                      limits=values, unparsable=tuple(unparsable))
    links = {el.get("name", "") for el in link_els}
    meshes = [m.get("filename", "") for m in root_el.iter("mesh")]
    return Urdf(path=path, sha256=hashlib.sha256(raw).hexdigest(), joints=joints, links=links, meshes=meshes)


def _link_of(joint: ET.Element, end: str) -> str:
    """The link a joint's <parent> or <child> names, "" where it names none."""
    found = joint.find(end)
    return found.get("link", "") if found is not None else ""


def mesh_problems(urdf: Urdf, inside: Path) -> list[Problem]:
    """Mesh files must be relative paths inside the robot's folder: PyBullet opens whatever is named."""
    problems = []
    for name in sorted(set(urdf.meshes)):
        # PyBullet reads package://x as x beside the URDF (pybullet_data's own URDFs use it)
        name = name.removeprefix("package://")
        try:
            check_file_path(name, "mesh file")
        except ValueError as error:
            problems.append(Problem(URDF, f"{error}"))
            continue
        if not (urdf.path.parent / name).resolve().is_relative_to(inside.resolve()):
            problems.append(Problem(URDF, f"mesh file '{show(name)}' leads outside the robot's folder"))
    return problems[:20]



"""A robot description's digest and canonical form: what an agent records of the robot it was trained on.

`description_digest(robot)` is the sha256 of `canonical_json(canonical_description(robot))`: the
robot file parsed and validated (defaults filled in, so writing a default out does not count) and
the URDF parsed to its elements and attributes (comments, whitespace, attribute order and the
spelling of numbers do not count: "2.580", "+2.58" and "2.58e0" are one number, rounded to 12
significant digits; an absent `<origin>` is the zero one, an absent `<axis>` of a moving joint is
"1 0 0"). The meshes' files themselves are not read: their names and scales are part of the form.

`description_changes(old, new)` compares two canonical forms and names what differs (a joint's
limit, a link's inertial, a robot.toml field), each change marked harmless or not: the harmless
ones (`HARMLESS`, docs/robots.md "Pinned descriptions") are what a stack may accept with a warning.
"""
from __future__ import annotations

import hashlib
import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.identifiers import show

CANONICAL_FORMAT = 1
SIGNIFICANT = 12  # digits a number keeps in the canonical form
XML_DEPTH_MAX = 24  # URDF elements nest 5 deep (robot/link/visual/geometry/mesh); deeper is refused
# attributes that are names or paths, never numbers, whatever they look like
_TEXT_ATTRIBUTES = {"name", "link", "joint", "filename", "type"}
_ZERO_ORIGIN = {"xyz": [0.0, 0.0, 0.0], "rpy": [0.0, 0.0, 0.0]}
# inertial values within this relative (or, near zero, absolute) difference are a harmless change
INERTIAL_RELATIVE = 0.1
INERTIAL_ABSOLUTE = 1e-3
# robot.toml fields that change no number the agent was trained with
HARMLESS_FIELDS = ("description", "notes", "urdf")
HARMLESS = ("robot.toml's description, notes and urdf (the file's name: the URDF's content is compared on its own); "
            "the URDF's visual and collision elements (meshes, shapes, colours), its materials, its robot name "
            "and its gazebo and transmission elements; inertial values (mass, inertia, the inertial origin) within "
            f"{INERTIAL_RELATIVE:.0%} of the trained-on ones ({INERTIAL_ABSOLUTE:g} near zero)")


def _number(value: float) -> float | str:
    if not math.isfinite(value):
        return str(value)  # canonical JSON has no nan or inf
    return float(f"{value:.{SIGNIFICANT}g}") + 0.0  # + 0.0: -0 is 0


def _attribute(key: str, text: str) -> Any:
    """A number or a list of numbers where the text is only numbers, else the text stripped."""
    text = text.strip()
    if key in _TEXT_ATTRIBUTES:
        return text
    try:
        numbers = [_number(float(part)) for part in text.split()]
    except ValueError:
        return " ".join(text.split())
    if not numbers:
        return ""
    return numbers[0] if len(numbers) == 1 and key not in ("xyz", "rpy", "rgba", "scale", "size") else numbers


def _element(el: ET.Element) -> dict:
    """An element as data: "@attribute" keys, a "#text" key when it holds text, and one key per child
    tag holding the list of those children in document order. An <origin> always has xyz and rpy."""
    form: dict[str, Any] = {f"@{key}": _attribute(key, value) for key, value in el.attrib.items()}
    if el.tag == "origin":
        for key, zero in _ZERO_ORIGIN.items():
            form.setdefault(f"@{key}", list(zero))
    text = (el.text or "").strip()
    if text:
        form["#text"] = " ".join(text.split())
    for child in el:
        if isinstance(child.tag, str):  # comments and processing instructions are not elements
            form.setdefault(child.tag, []).append(_element(child))
    return form


def _joint(el: ET.Element) -> dict:
    form = _element(el)
    form.pop("@name", None)
    form.setdefault("origin", [{"@" + k: list(v) for k, v in _ZERO_ORIGIN.items()}])
    if form.get("@type") != "fixed":
        form.setdefault("axis", [{"@xyz": [1.0, 0.0, 0.0]}])
    return form


def canonical_urdf(root: ET.Element) -> dict:
    """The URDF as data: links, joints and materials by name, any other top-level element by tag."""
    form: dict[str, Any] = {"name": root.get("name", ""), "links": {}, "joints": {}, "materials": {}, "other": {}}
    for el in root:
        if not isinstance(el.tag, str):
            continue
        if el.tag == "link":
            link = _element(el)
            link.pop("@name", None)
            form["links"][el.get("name", "")] = link
        elif el.tag == "joint":
            form["joints"][el.get("name", "")] = _joint(el)
        elif el.tag == "material":
            material = _element(el)
            material.pop("@name", None)
            form["materials"][el.get("name", "")] = material
        else:
            form["other"].setdefault(el.tag, []).append(_element(el))
    return form


def _numbers_normalised(data: Any) -> Any:
    if isinstance(data, bool) or data is None or isinstance(data, (int, str)):
        return data
    if isinstance(data, float):
        return _number(data)
    if isinstance(data, dict):
        return {str(k): _numbers_normalised(v) for k, v in data.items()}
    return [_numbers_normalised(v) for v in data]


def _urdf_root(path: Path) -> ET.Element:
    """The parsed URDF, read within the same bounds as `urdf_read.read_urdf` (the loaded model passed them)."""
    from agentpkg.runtime.robots.urdf_read import URDF_MAX_BYTES

    try:
        with Path(path).open("rb") as handle:
            raw = handle.read(URDF_MAX_BYTES + 1)
        if len(raw) > URDF_MAX_BYTES or b"<!DOCTYPE" in raw or b"<!ENTITY" in raw:
            raise ValueError("over the size limit, or declares a DOCTYPE or ENTITY")
        root = ET.fromstring(raw)
        elements = [(root, 0)]  # nesting bounded before `_element` recurses into it
        while elements:
            el, depth = elements.pop()
            if depth > XML_DEPTH_MAX:
                raise ValueError(f"elements nested over {XML_DEPTH_MAX} deep")
            elements.extend((child, depth + 1) for child in el)
        return root
    except (OSError, ValueError, ET.ParseError) as error:
        raise ManifestError(f"{show(path, 120)}: cannot read the URDF to pin the robot description ({error})",
                            hint="Run `runtime robot check` on the robot: it says what is wrong.") from None


def canonical_description(robot) -> dict:
    """The canonical form of a robot description: a `RobotModel`, a robot.toml path or its folder."""
    from agentpkg.manifests.base import validate_or_raise
    from agentpkg.manifests.stack import DEFAULT_TASK
    from agentpkg.manifests.toml_safe import load_toml_file
    from agentpkg.runtime.robots.description import ROBOT_FILE, robot_file_model, task_name
    from agentpkg.runtime.robots.urdf_read import urdf_location

    source = getattr(robot, "source", None)
    path = Path(source if source is not None else robot)
    if path.is_dir():
        path = path / ROBOT_FILE
    data, _ = load_toml_file(path, "robot file", ManifestError)
    spec = validate_or_raise(robot_file_model(task_name(data)), data, str(path), "robot file")
    urdf_path = getattr(robot, "urdf", None) or urdf_location(spec.urdf, path.parent)[0]
    form = spec.model_dump(mode="json")
    if form["workspace"].get("task") == DEFAULT_TASK:  # as written before a workspace named its task: same digest
        del form["workspace"]["task"]
    return {"format": CANONICAL_FORMAT, "robot": _numbers_normalised(form), "urdf": canonical_urdf(_urdf_root(urdf_path))}


FORM_DEPTH_MAX = 32


def _element_ok(el: Any, depth: int) -> bool:
    """An element as `_element` writes it: "@attribute" -> number, text or numbers; "#text" -> text;
    a child tag -> a list of elements."""
    if depth > FORM_DEPTH_MAX or not isinstance(el, dict):
        return False
    for key, value in el.items():
        if not isinstance(key, str):
            return False
        if key.startswith("@"):
            scalar = (int, float, str)
            if not (isinstance(value, scalar) or (isinstance(value, list) and all(isinstance(v, scalar) for v in value))):
                return False
        elif key == "#text":
            if not isinstance(value, str):
                return False
        elif not (isinstance(value, list) and all(_element_ok(child, depth + 1) for child in value)):
            return False
    return True


def _data_ok(data: Any, depth: int = 0) -> bool:
    if depth > FORM_DEPTH_MAX:
        return False
    if isinstance(data, dict):
        return all(isinstance(k, str) and _data_ok(v, depth + 1) for k, v in data.items())
    if isinstance(data, list):
        return all(_data_ok(v, depth + 1) for v in data)
    return data is None or isinstance(data, (bool, int, float, str))


def is_canonical_form(form: Any) -> bool:
    """True for data shaped as `canonical_description` writes it (a package's copy is read from outside)."""
    if not isinstance(form, dict) or form.get("format") != CANONICAL_FORMAT or set(form) != {"format", "robot", "urdf"}:
        return False
    urdf = form["urdf"]
    if not (isinstance(form["robot"], dict) and _data_ok(form["robot"]) and isinstance(urdf, dict)
            and set(urdf) == {"name", "links", "joints", "materials", "other"} and isinstance(urdf["name"], str)):
        return False
    named = [urdf[key] for key in ("links", "joints", "materials")]
    if not all(isinstance(group, dict) and all(isinstance(k, str) and _element_ok(v, 1) for k, v in group.items())
               for group in named):
        return False
    other = urdf["other"]
    return isinstance(other, dict) and all(isinstance(k, str) and isinstance(v, list) and
                                           all(_element_ok(e, 1) for e in v) for k, v in other.items())


def canonical_json(form: dict) -> str:
    """One text for one form: sorted keys, no spaces, no nan."""
    return json.dumps(form, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def form_digest(form: dict) -> str:
    return hashlib.sha256(canonical_json(form).encode("utf-8")).hexdigest()


def description_digest(robot) -> str:
    """sha256 hex of the canonical form of a robot description (a `RobotModel`, or a robot.toml / its folder)."""
    return form_digest(canonical_description(robot))


# ---- what changed between two canonical forms -------------------------------------------------------
@dataclass(frozen=True)
class Change:
    where: str  # "joint wrist_2_joint limit upper", "robot.toml arm.upper[4] (wrist_2_joint)"
    old: Any  # None: added
    new: Any  # None: removed
    unit: str = ""
    harmless: bool = False

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.old is None:
            return f"{self.where} added ({_shown(self.new)}{unit})" if not isinstance(self.new, dict) else \
                f"{self.where} added"
        if self.new is None:
            return f"{self.where} removed" + ("" if isinstance(self.old, dict) else f" (was {_shown(self.old)}{unit})")
        return f"{self.where} {_shown(self.old)} -> {_shown(self.new)}{unit}"


def _shown(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list) and all(isinstance(v, (int, float)) for v in value):
        return "[" + ", ".join(_shown(float(v)) for v in value) + "]"
    if isinstance(value, str):
        return f"'{show(value)}'"
    return show(json.dumps(value, sort_keys=True), 120)


def _leaves(data: Any, path: tuple) -> dict[tuple, Any]:
    """Flattened: path -> scalar or list of numbers. A list of one element drops its index."""
    if isinstance(data, dict):
        out: dict[tuple, Any] = {}
        for key, value in data.items():
            out.update(_leaves(value, path + (key,)))
        return out or {path: {}}
    if isinstance(data, list) and data and all(isinstance(v, dict) for v in data):
        if len(data) == 1:
            return _leaves(data[0], path)
        out = {}
        for i, value in enumerate(data):
            out.update(_leaves(value, path[:-1] + (f"{path[-1]}[{i}]",)))
        return out
    return {path: data}


def _changed_leaves(old: Any, new: Any):
    """(path, old value, new value) for each leaf that differs, in the old form's order, then the new's."""
    olds, news = _leaves(old, ()), _leaves(new, ())
    for path in list(olds) + [p for p in news if p not in olds]:
        a, b = olds.get(path), news.get(path)
        if a != b:
            yield path, a, b


def _path_text(path: tuple) -> str:
    return " ".join(str(part).lstrip("@") for part in path)


def _joint_unit(kind: str, path: tuple) -> str:
    last = str(path[-1]).lstrip("@") if path else ""
    angular = kind != "prismatic"
    if path[:1] == ("limit",) and last in ("lower", "upper"):
        return "rad" if angular else "m"
    if last == "velocity":
        return "rad/s" if angular else "m/s"
    if last == "effort":
        return "Nm" if angular else "N"
    return _geometry_unit(last)


def _geometry_unit(last: str) -> str:
    return {"xyz": "m", "rpy": "rad", "value": "kg", "radius": "m", "length": "m", "size": "m"}.get(last, "")


def _close(old: Any, new: Any) -> bool:
    olds, news = (old if isinstance(old, list) else [old]), (new if isinstance(new, list) else [new])
    if len(olds) != len(news) or not all(isinstance(v, (int, float)) for v in olds + news):
        return False
    return all(abs(a - b) <= max(INERTIAL_ABSOLUTE, INERTIAL_RELATIVE * abs(a)) for a, b in zip(olds, news))


def _element_changes(kind: str, name: str, old: dict | None, new: dict | None, label: str) -> list[Change]:
    if old is None or new is None:
        return [Change(f"{kind} {name}", old, new)]
    changes = []
    for path, a, b in _changed_leaves(old, new):
        head = str(path[0]) if path else ""
        if kind == "joint":
            unit, harmless = _joint_unit(str(old.get("@type", "")), path), False
        else:
            unit = _geometry_unit(str(path[-1]).lstrip("@")) if path else ""
            harmless = kind == "material" or head.startswith(("visual", "collision")) or \
                (head == "inertial" and a is not None and b is not None and _close(a, b))
        changes.append(Change(f"{kind} {name}{label} {_path_text(path)}".rstrip(), a, b, unit, harmless))
    return changes


def _robot_file_changes(old: dict, new: dict) -> list[Change]:
    arm = old.get("arm")
    joints = [str(j) for j in arm.get("joints") or []] if isinstance(arm, dict) and isinstance(arm.get("joints"), list) \
        else []
    changes = []
    for path, a, b in _changed_leaves(old, new):
        field = ".".join(str(p) for p in path)
        per_joint = path[:1] == ("arm",) and path[-1] in ("ready", "lower", "upper", "velocity", "effort")
        if per_joint and isinstance(a, list) and isinstance(b, list) and len(a) == len(b) == len(joints):
            unit = {"velocity": "rad/s", "effort": "Nm"}.get(str(path[-1]), "rad")
            changes += [Change(f"robot.toml {field}[{i}] ({show(joints[i])})", x, y, unit)
                        for i, (x, y) in enumerate(zip(a, b)) if x != y]
            continue
        changes.append(Change(f"robot.toml {field}", a, b, harmless=path[0] in HARMLESS_FIELDS))
    return changes


def description_changes(old: dict, new: dict) -> list[Change]:
    """What differs between two canonical forms, robot.toml first, then joints, links and the rest."""
    changes = _robot_file_changes(old.get("robot", {}), new.get("robot", {}))
    a, b = old.get("urdf", {}), new.get("urdf", {})
    if a.get("name") != b.get("name"):
        changes.append(Change("urdf robot name", a.get("name"), b.get("name"), harmless=True))
    for key, kind in (("joints", "joint"), ("links", "link"), ("materials", "material")):
        olds, news = a.get(key, {}), b.get(key, {})
        for name in list(olds) + [n for n in news if n not in olds]:
            if olds.get(name) != news.get(name):
                joint = olds.get(name) or news.get(name)
                label = ""
                if kind == "joint":
                    parent, child = (str((joint.get(t) or [{}])[0].get("@link", "?")) for t in ("parent", "child"))
                    label = f" ({show(parent)} -> {show(child)})"
                found = _element_changes(kind, show(name), olds.get(name), news.get(name), label)
                if kind == "material":
                    found = [Change(c.where, c.old, c.new, c.unit, True) for c in found]
                changes += found
    for tag in list(a.get("other", {})) + [t for t in b.get("other", {}) if t not in a.get("other", {})]:
        if a.get("other", {}).get(tag) != b.get("other", {}).get(tag):
            changes.append(Change(f"urdf <{show(tag)}> elements", len(a.get("other", {}).get(tag, [])),
                                  len(b.get("other", {}).get(tag, [])), "elements",
                                  harmless=tag in ("gazebo", "transmission")))
    return changes

"""Robots described as data: the `robot.toml` schema, its validation against the URDF, and the
`RobotModel` built from it.

A robot is a folder holding `robot.toml` beside its URDF (or pointing at one in pybullet_data).
Nothing about an arm is written in Python: the shipped arms are such folders under
`runtime/robots/descriptions/`, and a user adds one the same way (docs/robots.md).

```toml
format = 1                       # optional; the only format so far
name = "myarm"                   # identifier; a folder found by name must carry its own name
description = "My arm with a parallel gripper"
urdf = "myarm.urdf"              # relative to this file's folder (inside it), or
                                 # "pybullet_data:some/robot.urdf" for a URDF in pybullet_data

[arm]
joints = ["joint1", "joint2", ...]  # the movable joints root -> TCP, in order
ready = [0.0, -1.57, 1.57, ...]     # rad; the TCP must point down here
lower = [...]     # optional, rad, one per joint: where the URDF lacks or overstates them
upper = [...]     # (position overrides must lie inside the URDF's own limits)
velocity = [...]  # optional, rad/s (else the URDF's <limit velocity>)
effort = [...]    # optional, Nm (else the URDF's <limit effort>): the velocity motors' force

[tcp]
link = "tool0"                   # a URDF link
offset = [0.0, 0.0, 0.15]        # optional, m, in that link's frame (default 0)

[gripper]                        # optional: without it the arm is for reach only
joints = ["left_finger_joint", "right_finger_joint"]
open = 0.0425                    # each finger joint's value when open / closed (m or rad)
closed = 0.0
force = 60.0                     # N (Nm for revolute fingers), the finger motors' force
width_open = 0.086               # m between the pads
width_closed = 0.0               # optional, default 0

[base]                           # optional: where base_link sits on the table (z = 0 is the table top)
position = [0.0, 0.0, 0.0]       # m
rpy = [0.0, 0.0, 0.0]            # rad

[workspace]                      # where the arm does its task: the stacking task's 3x3 grid in base_link
center = [0.5, 0.0]              # m
pitch = 0.1                      # m between cell centres
cube_size = 0.05                 # optional, m
levels = 3                       # optional
lift_clearance = 0.1             # optional, m above a full tower
```

Validation lists every problem at once (`ManifestError.problems`): first the schema (unknown keys
with a suggestion, numbers finite and bounded by the table below, identifiers matched whole),
then the URDF (the path stays in the robot's folder and exists; joints and links exist, with
"did you mean"; limits that the URDF lacks or that do not parse; the arm joints are the movable
joints from the root to the TCP link), then the kinematics (the ready pose within the limits
with the tool pointing down; every cell and level of the workspace reachable gripper-down by IK,
naming the cells that are not). `description_checks.pybullet_fk_error` adds what only PyBullet can say (it loads
the URDF, knows the joints, gives the same FK); `runtime robot check` runs both.

| quantity | bound |
|---|---|
| joint angles (limits, ready, gripper values) | abs <= 4 pi rad |
| lengths (TCP offset, base, workspace, gripper widths) | abs <= 10 m |
| velocity limits | (0, 100] rad/s |
| effort limits, finger force | (0, 100000] Nm / N |
| arm joints | 1..64; gripper joints 1..4 |
| cube size | (0, 0.5] m; pitch (0, 2] m; levels 1..10; lift clearance [0, 2] m |
| robot.toml | 1 MiB, nesting 32 (toml_safe) |
| URDF | 8 MiB, no DOCTYPE / ENTITY declarations, at most 4096 joints and links; mesh files inside the robot's folder |
"""
from __future__ import annotations

import difflib
import functools
import hashlib
import math
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

import numpy as np
from pydantic import Field, ValidationError, create_model, model_validator

from agentpkg.manifests.base import BoundedData, StrictModel, format_validation_error
from agentpkg.manifests.errors import ManifestError, did_you_mean
from agentpkg.manifests.identifiers import Identifier, Text, check_file_path, check_identifier, show
from agentpkg.manifests.ports import MAX_JOINTS
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.stack import DEFAULT_TASK
from agentpkg.manifests.toml_safe import load_toml_file
from agentpkg.runtime.robots.description_checks import DOWN_TOLERANCE, workspace_problems
from agentpkg.runtime.robots.urdf_read import PYBULLET_DATA, Urdf, mesh_problems, read_urdf, urdf_location
from agentpkg.runtime.robots.urdf_tree import URDF
from agentpkg.runtime.tasks import get_task

ROBOT_FILE = "robot.toml"
ANGLE_MAX = 4 * math.pi
LENGTH_MAX = 10.0
VELOCITY_MAX = 100.0
EFFORT_MAX = 1e5
GRIPPER_JOINTS_MAX = 4

Angle = Annotated[float, Field(ge=-ANGLE_MAX, le=ANGLE_MAX, allow_inf_nan=False)]
Length = Annotated[float, Field(ge=-LENGTH_MAX, le=LENGTH_MAX, allow_inf_nan=False)]
Velocity = Annotated[float, Field(gt=0, le=VELOCITY_MAX, allow_inf_nan=False)]
Effort = Annotated[float, Field(gt=0, le=EFFORT_MAX, allow_inf_nan=False)]
Joints = Annotated[list[Identifier], Field(min_length=1, max_length=MAX_JOINTS)]


class ArmSpec(StrictModel):
    joints: Joints
    ready: list[Angle] | None = Field(default=None, max_length=MAX_JOINTS)  # required; `runtime robot ready` finds one
    lower: list[Angle] | None = Field(default=None, max_length=MAX_JOINTS)
    upper: list[Angle] | None = Field(default=None, max_length=MAX_JOINTS)
    velocity: list[Velocity] | None = Field(default=None, max_length=MAX_JOINTS)
    effort: list[Effort] | None = Field(default=None, max_length=MAX_JOINTS)

    @model_validator(mode="after")
    def _one_per_joint(self) -> "ArmSpec":
        if len(set(self.joints)) != len(self.joints):
            raise ValueError(f"joints lists a joint twice: {', '.join(self.joints)}")
        n = len(self.joints)
        wrong = [f"{key} has {len(values)} values" for key in ("ready", "lower", "upper", "velocity", "effort")
                 if (values := getattr(self, key)) is not None and len(values) != n]
        if wrong:
            raise ValueError(f"{'; '.join(wrong)}, but there are {n} joints: give one value per joint, in order")
        if self.lower is not None and self.upper is not None:
            bad = [f"{self.joints[i]} ({lo:g} >= {hi:g})" for i, (lo, hi) in enumerate(zip(self.lower, self.upper))
                   if lo >= hi]
            if bad:
                raise ValueError(f"lower must be below upper: {', '.join(bad)}")
        return self


class TcpSpec(StrictModel):
    link: Identifier
    offset: tuple[Length, Length, Length] = (0.0, 0.0, 0.0)


class GripperSpec(StrictModel):
    joints: Annotated[list[Identifier], Field(min_length=1, max_length=GRIPPER_JOINTS_MAX)]
    open: Angle
    closed: Angle
    force: Effort
    width_open: Annotated[float, Field(gt=0, le=LENGTH_MAX, allow_inf_nan=False)]
    width_closed: Annotated[float, Field(ge=0, le=LENGTH_MAX, allow_inf_nan=False)] = 0.0

    @model_validator(mode="after")
    def _open_differs(self) -> "GripperSpec":
        if self.open == self.closed:
            raise ValueError(f"open and closed are both {self.open:g}: the gripper would never move")
        if self.width_closed >= self.width_open:
            raise ValueError(f"width_closed {self.width_closed:g} m must be below width_open {self.width_open:g} m")
        return self


class BaseSpec(StrictModel):
    position: tuple[Length, Length, Length] = (0.0, 0.0, 0.0)
    rpy: tuple[Angle, Angle, Angle] = (0.0, 0.0, 0.0)


class RobotFile(StrictModel):
    """The schema of `robot.toml` (see the module docstring)."""

    format: Literal[1] = 1
    name: Identifier
    description: Text = ""
    urdf: Annotated[str, Field(min_length=1, max_length=300)]
    arm: ArmSpec
    tcp: TcpSpec
    gripper: GripperSpec | None = None
    base: BaseSpec = Field(default_factory=BaseSpec)
    # its task's table (`task = NAME` in it, else the default task): validated by that task's model, which
    # `robot_file_model` puts here (runtime.tasks; the stacking task's is runtime/tasks/stacking/workspace.py)
    workspace: BoundedData
    notes: Text = ""

    @model_validator(mode="after")
    def _urdf_path(self) -> "RobotFile":
        check_file_path(self.urdf.removeprefix(PYBULLET_DATA), "urdf path")
        return self


# ---- from the file to a RobotModel -------------------------------------------------------------
def _where(i: int, joints: list[str]) -> str:
    return f"[{i}] ({show(joints[i])})"


def _at(field: tuple[str | int, ...], label: str, message: str) -> Problem:
    """A robot file's problem at `field`, shown as `label: message`."""
    return Problem(Where(field=field, label=label), message)


def _limit(i: int, spec: RobotFile, urdf: Urdf, key: str, override: list[float] | None, bound: float,
           problems: list[Problem]) -> float:
    """One joint's limit: the robot file's override, else the URDF's; nan (and a problem) if neither."""
    name = spec.arm.joints[i]
    joint = urdf.joints[name]
    theirs = joint.limits[key]
    if override is not None:
        value = override[i]
        if theirs is not None and key in ("lower", "upper") and joint.kind != "continuous" and \
                (value < theirs - 1e-9 if key == "lower" else value > theirs + 1e-9):
            problems.append(_at(("arm", key, i), f"arm.{key}{_where(i, spec.arm.joints)}",
                                f"{value:g} is outside the URDF's own limit {theirs:g}: a robot file may narrow a "
                                "joint's range, not widen it"))
        return value
    field = {"lower": "arm.lower", "upper": "arm.upper", "velocity": "arm.velocity", "effort": "arm.effort"}[key]
    bad = [u for u in joint.unparsable if u.startswith(key + "=")]
    at, label = ("arm", "joints", i), f"arm.joints{_where(i, spec.arm.joints)}"
    if bad:
        problems.append(_at(at, label, f"the URDF's <limit {bad[0]}> is not a number: fix the URDF or set {field}"))
    elif joint.kind == "continuous" and key in ("lower", "upper"):
        # a continuous joint turns freely: URDF ignores its <limit lower/upper>, but keeps velocity and effort
        problems.append(_at(at, label, f"'{show(name)}' is a continuous joint, which has "
                        f"no {key} position limit in the URDF: set {field} (one value per joint; for example "
                        f"{'-' if key == 'lower' else ''}6.283 for a full turn each way)"))
    elif theirs is None or (key in ("velocity", "effort") and theirs <= 0):
        problems.append(_at(at, label, f"the URDF gives no {key} limit: set {field} (one value per joint)"))
    elif abs(theirs) > bound:
        problems.append(_at(at, label, f"the URDF's {key} limit {theirs:g} is beyond {bound:g}: set {field}"))
    else:
        return theirs
    return math.nan


def _names_problems(spec: RobotFile, urdf: Urdf) -> list[Problem]:
    problems = []
    movable = [n for n, j in urdf.joints.items() if j.kind in ("revolute", "continuous", "prismatic")]
    groups = [("arm", spec.arm.joints)] + ([("gripper", spec.gripper.joints)] if spec.gripper else [])
    for table, names in groups:
        for i, name in enumerate(names):
            joint = urdf.joints.get(name)
            if joint is None:
                problems.append(_at((table, "joints", i), f"{table}.joints[{i}]", f"no joint '{show(name)}' in "
                                    f"{urdf.path.name}{did_you_mean(name, urdf.joints)}"))
            elif name not in movable:
                problems.append(_at((table, "joints", i), f"{table}.joints[{i}]", f"'{show(name)}' is a "
                                    f"{show(joint.kind)} joint, it cannot move "
                                    f"(movable joints: {', '.join(movable[:12])})"))
    if spec.gripper:
        shared = set(spec.gripper.joints) & set(spec.arm.joints)
        if shared:
            problems.append(_at(("gripper", "joints"), "gripper.joints",
                                f"{', '.join(sorted(shared))} also listed in arm.joints"))
    if spec.tcp.link not in urdf.links:
        problems.append(_at(("tcp", "link"), "tcp.link", f"no link '{show(spec.tcp.link)}' in {urdf.path.name}"
                            f"{did_you_mean(spec.tcp.link, urdf.links)}"))
    return problems


def _gripper_problems(spec: RobotFile, urdf: Urdf) -> list[Problem]:
    problems = []
    for name in spec.gripper.joints if spec.gripper else []:
        joint = urdf.joints.get(name)
        lo, hi = (joint.limits["lower"], joint.limits["upper"]) if joint else (None, None)
        for key in ("open", "closed"):
            value = getattr(spec.gripper, key)
            if lo is not None and hi is not None and not lo - 1e-9 <= value <= hi + 1e-9:
                problems.append(_at(("gripper", key), f"gripper.{key}", f"{value:g} is outside {show(name)}'s limits "
                                    f"[{lo:g}, {hi:g}] in {urdf.path.name}"))
    return problems


def _arm_limits(spec: RobotFile, urdf: Urdf, problems: list[Problem], check_ready: bool = True) -> dict[str, np.ndarray]:
    """lower, upper, velocity, effort per arm joint: nan where a joint is unknown or has no usable limit."""
    arm, n = spec.arm, len(spec.arm.joints)
    limits = {}
    for key, bound in (("lower", ANGLE_MAX), ("upper", ANGLE_MAX), ("velocity", VELOCITY_MAX), ("effort", EFFORT_MAX)):
        limits[key] = np.array([_limit(i, spec, urdf, key, getattr(arm, key), bound, problems)
                                if arm.joints[i] in urdf.joints else math.nan for i in range(n)])
    lower, upper = limits["lower"], limits["upper"]
    inverted = [f"{arm.joints[i]} ({lower[i]:g} >= {upper[i]:g})" for i in range(n) if lower[i] >= upper[i]]
    if inverted:
        problems.append(_at(('arm',), "arm", f"lower limits must be below upper ones: {', '.join(inverted)}"))
    ready = np.array(arm.ready if arm.ready is not None and check_ready else [0.0] * n)
    outside = [f"{arm.joints[i]} = {ready[i]:g} not in [{lower[i]:g}, {upper[i]:g}]" for i in range(n)
               if check_ready and arm.ready is not None and not (np.isnan(lower[i]) or np.isnan(upper[i]))
               and not lower[i] - 1e-9 <= ready[i] <= upper[i] + 1e-9]
    if outside:
        problems.append(_at(("arm", "ready"), "arm.ready", f"outside the joint limits: {', '.join(outside)}"))
    return limits


def _movable_path(urdf: Urdf, tip: str) -> tuple[str, list[str]]:
    """(the root link, the movable joints from it to `tip`, in order), as the URDF says."""
    by_child = {joint.child: joint for joint in urdf.joints.values()}
    path, link, seen = [], tip, set()
    while link in by_child and link not in seen:  # `seen`: a cycle is reported by the URDF checks
        seen.add(link)
        path.append(by_child[link])
        link = by_child[link].parent
    return link, [joint.name for joint in reversed(path) if joint.kind != "fixed"]


def _chain(spec: RobotFile, urdf: Urdf, problems: list[Problem]):
    """The kinematic chain root -> TCP over the arm joints, or None with the reason in `problems`."""
    from agentpkg.runtime.robots.kinematics import JointsMismatch, KinematicChain

    root, movable = _movable_path(urdf, spec.tcp.link)
    if movable != list(spec.arm.joints):
        problems.append(_at(('arm', 'joints',), "arm.joints", f"you listed [{', '.join(spec.arm.joints)}], but the URDF's movable joints from "
                        f"{show(root)} to {show(spec.tcp.link)} are [{', '.join(map(show, movable))}]: list exactly "
                        "the movable joints from the URDF's root to the TCP link, in that order"))
        return None
    try:
        chain = KinematicChain(urdf.path, spec.tcp.link, list(spec.arm.joints), tip_offset=spec.tcp.offset)
    except JointsMismatch as error:
        problems.append(_at(('arm', 'joints',), "arm.joints", f"{error.detail}: list exactly the movable joints from the URDF's root to the TCP "
                        "link, in that order"))
        return None
    except ValueError as error:
        problems.append(Problem(URDF, f"the joints between the root and {show(spec.tcp.link)} cannot be read ({error})"))
        return None
    except (TypeError, AttributeError, IndexError) as error:
        problems.append(Problem(URDF, f"the joints between the root and {show(spec.tcp.link)} cannot be read "
                        f"({type(error).__name__}: an <origin> or <axis> of the wrong length, or a joint without "
                        "<parent>/<child>?)"))
        return None
    if not (np.isfinite(chain._origins).all() and np.isfinite(chain._axes).all()):
        problems.append(Problem(URDF, f"a joint <origin> or <axis> between the root and {show(spec.tcp.link)} is not finite"))
        return None
    return chain


def _ready_points_down(chain, ready: np.ndarray, problems: list[Problem]) -> None:
    _, rot = chain.forward(ready)
    z = rot[:, 2]
    if 1.0 + z[2] > DOWN_TOLERANCE:
        angle = math.degrees(math.acos(max(-1.0, min(1.0, -z[2]))))
        problems.append(_at(('arm', 'ready',), "arm.ready", f"the TCP's z axis is ({z[0]:.3f}, {z[1]:.3f}, {z[2]:.3f}) in base_link, "
                        f"{angle:.1f} degrees from straight down (0, 0, -1): give a ready pose with the tool pointing "
                        f"down, or a tcp.link whose z axis leaves the tool"))


def build_model(spec: RobotFile, urdf: Urdf, source: Path, sha256: str, problems: list[Problem], check_ready: bool = True):
    """The RobotModel for a schema-valid file, or None; every problem found is added to `problems`.

    Without `check_ready` (`runtime robot ready`, which finds one) the ready pose is neither required
    nor checked: a missing one is the joint values nearest 0 within the limits."""
    from agentpkg.runtime.robots.models import RobotModel

    names = _names_problems(spec, urdf)
    problems += names + _gripper_problems(spec, urdf)
    roll, pitch, yaw = spec.base.rpy
    if roll or pitch:
        problems.append(_at(('base', 'rpy',), "base.rpy", f"roll {roll:g} and pitch {pitch:g} must be 0: the base stands on the table "
                        "(z = 0 of base_link is the table top); only the yaw may turn it"))
    limits = _arm_limits(spec, urdf, problems, check_ready)
    if spec.arm.ready is None and check_ready:
        problems.append(_at(('arm', 'ready',), "arm.ready", f"required field is missing: `runtime robot ready {show(source, 120)}` finds a pose "
                        "with the tool pointing down over the workspace, to paste into [arm]"))
    if any(p.where.field[:2] in (("arm", "joints"), ("tcp", "link")) for p in names):
        return None  # without the chain's joints and tip there is no FK to check the rest with
    chain = _chain(spec, urdf, problems)
    if chain is None:
        return None
    if any(np.isnan(v).any() for v in limits.values()):
        if spec.arm.ready is not None and check_ready:
            _ready_points_down(chain, np.array(spec.arm.ready), problems)
        return None
    if spec.arm.ready is None:
        ready = np.clip(np.zeros(len(spec.arm.joints)), limits["lower"], limits["upper"])
    else:
        ready = np.array(spec.arm.ready)
    if check_ready and spec.arm.ready is not None:
        _ready_points_down(chain, ready, problems)
    ws, g = spec.workspace, spec.gripper
    return RobotModel(
        name=spec.name, urdf=urdf.path, arm_joints=tuple(spec.arm.joints), tcp_link=spec.tcp.link,
        lower=limits["lower"], upper=limits["upper"], velocity_limits=limits["velocity"],
        effort_limits=limits["effort"], ready=ready,
        finger_joints=tuple(g.joints) if g else (), finger_open=g.open if g else 0.0,
        finger_closed=g.closed if g else 0.0, gripper_width_open=g.width_open if g else 0.0,
        gripper_width_closed=g.width_closed if g else 0.0, finger_force=g.force if g else 0.0,
        workspace=workspace_from_robot(ws),
        base_position=tuple(spec.base.position),
        base_orientation=(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
        notes=spec.notes, tcp_offset=tuple(spec.tcp.offset), description=spec.description, source=source,
        sha256=sha256, urdf_sha256=urdf.sha256,
    )


def _tables(model: type[StrictModel]) -> dict[str, type[StrictModel]]:
    """The fields of `model` that are tables with a schema of their own (arm -> ArmSpec, ...)."""
    tables = {}
    for name, info in model.model_fields.items():
        for kind in (info.annotation, *get_args(info.annotation)):
            if isinstance(kind, type) and issubclass(kind, StrictModel):
                tables[name] = kind
    return tables


def _without_unknown_keys(model: type[StrictModel], data, where: str = "") -> tuple[object, list[Problem], set[str]]:
    """(`data` without the keys `model` does not know, one problem per such key with "did you mean", the
    fields those keys were probably meant for): the rest of the file is then still checked."""
    if not isinstance(data, dict):
        return data, [], set()
    known, tables = set(model.model_fields), _tables(model)
    kept, problems, meant = {}, [], set()
    for key, value in data.items():
        if key not in known:
            problems.append(Problem(Where(field=(*where.split("."), str(key)) if where else (str(key),), label=where),
                                    f"unknown field '{show(str(key))}'{did_you_mean(str(key)[:64], known)}; "
                                    f"allowed: {', '.join(sorted(known))}"))
            meant |= {f"{where + '.' if where else ''}{close}"  # the same match as did_you_mean's
                      for close in difflib.get_close_matches(str(key)[:64], list(known), n=1, cutoff=0.6)}
            continue
        if key in tables:
            value, found, also = _without_unknown_keys(tables[key], value, f"{where}.{key}" if where else key)
            problems, meant = problems + found, meant | also
        kept[key] = value
    return kept, problems, meant


@functools.cache
def robot_file_model(task_name: str) -> type[RobotFile]:
    """`RobotFile` with `[workspace]` validated by task `task_name`'s model (StackError for an unknown
    task, ManifestError for one that has no robot workspace)."""
    try:
        check_identifier(task_name, "task name")  # named by a file from outside: matched whole before it is shown
    except ValueError as error:
        raise ManifestError(f"workspace.task: {error}", hint="Name an installed task, or leave task out.") from None
    task = get_task(task_name, "workspace.task")
    if task.robot_workspace is None or task.workspace_from_robot is None:
        raise ManifestError(f"workspace.task: the task '{task_name}' does not say where an arm does it "
                            "(it registers no robot workspace)", hint="Name a task that does, or leave task out.")
    return create_model(f"RobotFile_{task_name}", __base__=RobotFile, workspace=(task.robot_workspace, ...))


def workspace_from_robot(table: Any) -> Any:
    """The object a RobotModel holds for a validated `[workspace]` table: its task's."""
    return get_task(getattr(table, "task", DEFAULT_TASK)).workspace_from_robot(table)  # type: ignore[misc]


def task_name(data: object) -> str:
    """The task a robot file's `[workspace]` names (`task = ...`), else the default task."""
    table = data.get("workspace") if isinstance(data, dict) else None
    name = table.get("task") if isinstance(table, dict) else None
    return name if isinstance(name, str) else DEFAULT_TASK


def _schema(data: dict) -> tuple[RobotFile | None, list[Problem]]:
    """The schema-valid file (unknown keys left out) or None, and every schema problem, unknown keys included.

    pydantic stops a table at its first unknown key; here every unknown key is named and the rest of
    the file validated without them, so that one misspelt key does not hide the other problems. The
    `[workspace]` table is its task's (`robot_file_model`)."""
    try:
        model = robot_file_model(task_name(data))
    except ManifestError as error:
        return None, [Problem(Where(field=("workspace", "task"), label="workspace.task"),
                              error.message.removeprefix("workspace.task: "), error.hint)]
    kept, problems, meant = _without_unknown_keys(model, data)
    try:
        return model.model_validate(kept), problems
    except ValidationError as error:
        lines = format_validation_error(error, kept)
    # "arm.ready: required field is missing" after "arm: unknown field 'redy' (did you mean 'ready'?)" says it twice
    return None, problems + [line for line in lines if line.where.label not in meant
                             or line.message != "required field is missing"]


def load_robot_file(path: str | Path, expected_name: str | None = None, check_workspace: bool = True,
                    check_ready: bool = True):
    """The validated `RobotModel` from a robot.toml, or one `ManifestError` listing every problem.

    `check_ready=False` (`runtime robot ready`): the ready pose is not required, nor checked."""
    path = Path(path)
    data, text = load_toml_file(path, "robot file", ManifestError)
    sha256 = hashlib.sha256(text.encode("utf-8")).hexdigest()
    spec, found = _schema(data)
    problems: list[Problem] = list(found)  # Problems, and the later stages' lines (a Problem is its line)
    if spec is None:
        raise ManifestError(f"{path}: invalid robot file ({len(problems)} problem{'s' if len(problems) != 1 else ''}):",
                            problems=problems, hint=f"Fix the fields above in {path} and try again.")
    if expected_name is not None and spec.name != expected_name:
        problems.append(_at(('name',), "name", f"'{show(spec.name)}', but the file was found as '{show(expected_name)}': a robot's "
                        "folder and its name must agree"))
    urdf_path, inside = urdf_location(spec.urdf, path.parent)
    urdf = read_urdf(urdf_path, inside, problems)
    model = None
    if urdf is not None:
        problems += mesh_problems(urdf, inside)
        model = build_model(spec, urdf, path, sha256, problems, check_ready)
    if model is not None and check_workspace:
        problems += workspace_problems(model)
    if problems:
        raise ManifestError(f"{path}: the robot '{show(spec.name)}' does not check out ({len(problems)} "
                            f"problem{'s' if len(problems) != 1 else ''}):", problems=problems,
                            hint="Fix the fields above (docs/robots.md, 'When a check fails'), then run "
                                 f"`runtime robot check {show(path, 120)}`.")
    return model

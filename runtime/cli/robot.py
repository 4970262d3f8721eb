"""`runtime robot ...`: robot descriptions (robot.toml beside a URDF, docs/robots.md).

    runtime robot list [--robots DIR]                 the robots found by name, and where
    runtime robot check NAME_OR_FILE [--robots DIR]   validates one: schema, URDF, limits, ready pose,
                                                      workspace reach by IK, PyBullet's FK
    runtime robot ready NAME_OR_FILE [--robots DIR]   finds a ready pose to paste into it (robot_ready.py)
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

from agentpkg.client.cli.output import print_json
from agentpkg.manifests.errors import AgentpkgError, ManifestError
from agentpkg.runtime.cli.app import app
from agentpkg.runtime.cli.robot_common import RobotsOption, _numbers, _say
from agentpkg.runtime.cli.robot_ready import ready

robot_app = typer.Typer(help="Robot descriptions: list them, check one, find its ready pose (docs/robots.md).",
                        no_args_is_help=True)
app.add_typer(robot_app, name="robot")
robot_app.command("ready")(ready)

def _where(path: Path) -> str:
    from agentpkg.runtime.robots.models import SHIPPED_DIR

    return "shipped" if path.resolve().is_relative_to(SHIPPED_DIR.resolve()) else "user"


def _relative(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def summary(model, fk: tuple[float, int]) -> dict:
    """What `check` prints (and `--json` gives), from a validated model."""
    from agentpkg.runtime.robots.description_checks import workspace_goals
    from agentpkg.runtime.robots.pin import description_digest

    pos, rot = model.fk(model.ready)
    ws = model.workspace
    return {
        "name": model.name, "file": str(model.source), "sha256": model.sha256, "urdf": str(model.urdf),
        "urdf_sha256": model.urdf_sha256, "description_sha256": description_digest(model), "dof": model.dof, "joints": list(model.arm_joints),
        "lower": model.lower.tolist(), "upper": model.upper.tolist(), "velocity": model.velocity_limits.tolist(),
        "effort": model.effort_limits.tolist(), "tcp_link": model.tcp_link, "tcp_offset": list(model.tcp_offset),
        "ready": model.ready.tolist(), "ready_tcp": [round(float(v), 4) for v in pos],
        "ready_tool_axis": [round(float(v), 4) for v in rot[:, 2]],
        "gripper": {"joints": list(model.finger_joints), "open": model.finger_open, "closed": model.finger_closed,
                    "force": model.finger_force, "width_open": model.gripper_width_open,
                    "width_closed": model.gripper_width_closed} if model.has_gripper else None,
        "base_position": list(model.base_position), "base_orientation": list(model.base_orientation),
        "workspace": {"center": list(ws.center), "pitch": ws.pitch, "cube_size": ws.cube_size, "levels": ws.levels,
                      "lift_clearance": ws.lift_clearance, "goals_reachable": len(workspace_goals(model))},
        "pybullet_fk_error_m": fk[0], "pybullet_configurations": fk[1],
    }


@robot_app.command("check")
def check(
    robot: str = typer.Argument(..., help="a robot name (`runtime robot list`), a robot.toml, or its folder"),
    robots: Optional[Path] = RobotsOption,
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """Validate a robot description and say what it describes; every problem is listed at once."""
    from agentpkg.runtime.robots.description_checks import pybullet_fk_error
    from agentpkg.runtime.robots.lookup import find_robot_file, get_robot

    path, _ = find_robot_file(robot, robots)
    model = get_robot(robot, robots)
    problems, worst, configs = pybullet_fk_error(model)
    if problems:
        raise ManifestError(f"{path}: the robot '{model.name}' does not check out in PyBullet:", problems=problems,
                            hint="See docs/robots.md, 'When a check fails'.")
    info = summary(model, (worst, configs))
    if json_out:
        print_json({"ok": True, **info})
        return
    ws, g = model.workspace, info["gripper"]
    yaw = 2 * math.atan2(model.base_orientation[2], model.base_orientation[3])
    _say(f"ok {model.name}: {_relative(path)} ({_where(path)}), sha256 {model.sha256[:16]}...")
    if model.description:
        _say(f"  {model.description}")
    _say(f"  urdf       {_relative(model.urdf)} (sha256 {model.urdf_sha256[:16]}...)")
    _say(f"  arm        {model.dof} joints: {', '.join(model.arm_joints)}")
    _say(f"  limits     lower {_numbers(model.lower)} rad")
    _say(f"             upper {_numbers(model.upper)} rad")
    _say(f"             velocity {_numbers(model.velocity_limits)} rad/s, effort {_numbers(model.effort_limits)} Nm")
    offset = "" if not any(model.tcp_offset) else f" + {_numbers(model.tcp_offset)} m"
    _say(f"  tcp        {model.tcp_link}{offset}; at ready {_numbers(info['ready_tcp'])} m, tool axis "
         f"{_numbers(info['ready_tool_axis'])} (down)")
    if g:
        _say(f"  gripper    {', '.join(g['joints'])}: open {g['open']:g}, closed {g['closed']:g}, force {g['force']:g}, "
             f"width {g['width_open']:g} .. {g['width_closed']:g} m")
    else:
        _say("  gripper    none: reach only (stacking stacks refuse this robot)")
    _say(f"  base       {_numbers(model.base_position)} m, yaw {float(yaw):.4g} rad")
    _say(f"  workspace  centre {_numbers(ws.center)} m, pitch {ws.pitch:g} m, cube {ws.cube_size:g} m, {ws.levels} "
         f"levels: all {info['workspace']['goals_reachable']} goals (9 cells x {ws.levels} levels + lift height, and "
         "the training region's 8 corners) reachable gripper-down")
    _say(f"  pybullet   loads; TCP equals the URDF FK on {configs} configurations (max difference {worst:.1e} m)")
    _say(f"  pinned as  description sha256 {info['description_sha256'][:16]}... (what agents trained on it record)")


@robot_app.command("list")
def list_(
    robots: Optional[Path] = RobotsOption,
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """The robots found by name: shipped ones first, then the user folders."""
    from agentpkg.runtime.robots.lookup import get_robot, list_robots

    rows = []
    for found in list_robots(robots):
        name, path, where = found.name, found.path, found.where
        row = {"name": name, "where": where, "file": str(path), "dof": None, "gripper": None, "problem": None,
               "shadowed_by": str(found.shadowed_by) if found.shadowed_by else None}
        if where != "shadowed":
            try:
                model = get_robot(name, robots)
                row.update(dof=model.dof, gripper=model.has_gripper)
            except AgentpkgError as error:
                row["problem"] = error.message
        rows.append(row)
    if json_out:
        print_json({"robots": rows})
        return
    if not rows:
        _say("no robots found")
    for row in rows:
        if row["where"] == "shadowed":
            by = Path(row["shadowed_by"])
            state = f"ignored: the shipped robot '{row['name']}' has this name" if _where(by) == "shipped" else \
                f"ignored: {_relative(by)} (a user folder searched first) has this name"
        elif row["problem"]:
            state = f"invalid: `runtime robot check {_relative(Path(row['file']))}` says why"
        else:
            state = f"{row['dof']} joints, {'gripper' if row['gripper'] else 'no gripper (reach only)'}"
        _say(f"{row['name']:<16} {row['where']:<8} {state}  {_relative(Path(row['file']))}")


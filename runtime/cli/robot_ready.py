"""`runtime robot ready NAME_OR_FILE`: a ready pose to paste into robot.toml (runtime/robots/ready_pose.py),
registered on `runtime robot` by runtime/cli/robot.py.

The description is loaded without its ready pose (it may be missing, or the one being replaced) and
without the workspace check; `runtime robot check` runs both once the pose is in the file.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from agentpkg.client.cli.output import print_json
from agentpkg.runtime.cli.robot_common import RobotsOption, _numbers, _say


def ready(
    robot: str = typer.Argument(..., help="a robot name (`runtime robot list`), a robot.toml, or its folder"),
    robots: Optional[Path] = RobotsOption,
    height: Optional[float] = typer.Option(None, "--height", help="the TCP's height in m (default: 5 cm above the "
                                                                  "workspace's lift height)"),
    restarts: int = typer.Option(64, "--restarts", min=1, max=4096, help="random IK starts"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """Find a ready pose: the tool pointing down over the workspace centre, the joints away from their limits."""
    from agentpkg.runtime.robots.description import load_robot_file
    from agentpkg.runtime.robots.lookup import find_robot_file
    from agentpkg.runtime.robots.ready_pose import find_ready_pose

    path, expected = find_robot_file(robot, robots)
    model = load_robot_file(path, expected_name=expected, check_workspace=False, check_ready=False)
    pose = find_ready_pose(model, height=height, restarts=restarts)
    if json_out:
        print_json({"name": model.name, "file": str(path), "ready": pose.q.tolist(), "target": pose.target.tolist(),
                    "tcp_error_m": pose.tcp_error_m, "tool_axis_degrees_from_down": pose.axis_degrees,
                    "margins": pose.margins.tolist(), "margin_fraction": pose.margin_fraction,
                    "tightest_joint": pose.tightest, "reached": pose.reached, "restarts": pose.restarts})
        return
    _say(pose.line())
    _say(f"  # paste into [arm] of {path}; then `runtime robot check {robot}`")
    _say(f"  target     TCP at {_numbers(pose.target)} m in base_link: over the workspace centre, "
         f"{'5 cm above the lift height' if height is None else f'at --height {height:g} m'}")
    _say(f"  reached    TCP {pose.tcp_error_m * 1000:.3f} mm from it, tool axis {pose.axis_degrees:.3f} degrees "
         "from straight down")
    _say(f"  margins    {_numbers(pose.margins)} to the nearer limit; tightest {pose.tightest}, "
         f"{pose.margin_fraction:.0%} of its half-range")
    _say(f"  restarts   {pose.reached} of {pose.restarts} IK starts reached the target; this one is furthest from "
         "the limits")

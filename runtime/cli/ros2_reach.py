"""`runtime ros2 reach`: how well a running reach node reaches, measured through ROS 2 topics only.

    runtime ros2 reach --robot NAME [--goals 100] [--seed 0] [--namespace NS] [--report FILE.json]

Publishes `runtime reach`'s goals (the same for a seed) on `goal` and reads `joint_states`, in the
namespace given; the reach node (`runtime ros2 node AGENT --robot NAME`, or `ik`) and the arm's
driver must be running in this ROS_DOMAIN_ID (runtime/ros2/reach.py says how it counts). The
report is `runtime reach`'s JSON (robot, episodes, within_5mm, within_10mm, median_time_s,
failures...), with `node`, the goal's subscriber; progress goes to stderr. Registers itself on
`runtime ros2` (runtime/cli/ros2.py imports it).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from agentpkg.client.cli.options import decimal_number, whole_number
from agentpkg.client.cli.output import safe_text
from agentpkg.client.cli.output_paths import check_outputs
from agentpkg.runtime.cli.ros2 import ros2_app

# runtime.ros2.reach's EPISODE_S and FIRST_STATE_S, for the defaults; not imported from there, which
# loads numpy: `runtime --help` must not (tests/test_cli_startup.py checks that they agree)
EPISODE_S = 3.0
FIRST_STATE_S = 10.0


@ros2_app.command()
def reach(
    robot: str = typer.Option(..., "--robot", help="a robot name (`runtime robot list`) or a robot.toml: the arm "
                                                   "the driver simulates or drives"),
    goals: int = typer.Option(100, "--goals", parser=whole_number(1), help="random goals in the stacking region"),
    seed: int = typer.Option(0, "--seed", parser=whole_number(), help="the goals' seed (as `runtime reach`'s)"),
    namespace: str = typer.Option("", "--namespace", help="the namespace of the reach node's topics"),
    episode_s: float = typer.Option(EPISODE_S, "--episode-s", parser=decimal_number(0.1),
                                    help="seconds each goal is held (the physics evaluation's)"),
    wait_s: float = typer.Option(FIRST_STATE_S, "--wait", parser=decimal_number(0.1),
                                 help="seconds to wait for the driver's first joint state and the reach node"),
    report: Optional[Path] = typer.Option(None, "--report", help="write the JSON report here (default: print it)"),
) -> None:
    """Measure a running reach node through its topics: goals out, joint states in, TCP by FK."""
    from agentpkg.runtime.robots import get_robot
    from agentpkg.runtime.robots.reach_eval import stacking_goals
    from agentpkg.runtime.ros2.reach import measure_reach

    outputs = check_outputs({"--report": report})
    model = get_robot(robot)
    result = measure_reach(model, stacking_goals(model, goals, seed), namespace=namespace, episode_s=episode_s,
                           first_state_s=wait_s, log=lambda line: typer.echo(safe_text(line, markup=False), err=True))
    from agentpkg.runtime.cli.reach import give_report

    give_report(result, report, outputs, f"{result['node'] or 'no node'} on {model.name} through ROS 2: {goals} goals")

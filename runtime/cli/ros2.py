"""`runtime ros2 ...`: agents on a ROS 2 graph. This file holds the `ros2` sub-app and `runtime ros2 node`.

    runtime ros2 node low_reach_ur5e@1.1.1
    runtime ros2 node ik --robot ur5e --namespace /arm1 --remap goal:=target
    runtime ros2 node low --stack examples/panda_stack.toml    # a node of `runtime run --transport ros2 --external low`

AGENT_SPEC is an agent folder, an `.agent` archive, a requirement (`name`, `name@version`)
resolved and installed from the registry as `runtime reach --low` does, or `ik` (the IK module,
which needs `--robot`). The node's topics, QoS and what it does with bad messages:
runtime/ros2/agent_node.py and docs/ros2.md. A mapping that cannot work is refused before
the node starts: every problem at once, exit status 2.

Other `runtime ros2` commands live in their own modules (`SUBCOMMANDS`) and register themselves
on `ros2_app` (`from agentpkg.runtime.cli.ros2 import ros2_app`).
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Optional

import typer

from agentpkg.client.cli.errors import HELP_OPTIONS, import_commands, report_error
from agentpkg.client.cli.options import RegistryOption, RequireSignedOption, decimal_number
from agentpkg.manifests.errors import ConfigError, InterfaceMismatch
from agentpkg.runtime.cli.app import app
from agentpkg.runtime.transport.ros2_bus import check_rclpy

ros2_app = typer.Typer(name="ros2", help="Run agents as ROS 2 nodes (needs the ros2 extra of agentpkg, or a ROS 2 of your own).",
                       no_args_is_help=True, context_settings={"help_option_names": HELP_OPTIONS})
app.add_typer(ros2_app, name="ros2")

SUBCOMMANDS = ["ros2_reach"]
MAPPING_REFUSED = 2  # the exit status of a mapping refused before the node starts


def _load(spec: str, robot: str | None, workdir: Path, registry: str | None, require_signed: bool):
    """(NodeSpec, controller) for AGENT_SPEC and --robot."""
    from agentpkg.runtime.robots import get_robot
    from agentpkg.runtime.ros2.controllers import agent_node, ik_node

    if spec == "ik":
        if robot is None:
            raise ConfigError("AGENT_SPEC 'ik' (the IK module) needs --robot NAME_OR_FILE: the arm it solves for.",
                              hint="e.g. runtime ros2 node ik --robot ur5e (`runtime robot list` shows the names).")
        return ik_node(get_robot(robot))
    from agentpkg.manifests.manifest import load_manifest
    from agentpkg.runtime.cli.reach import agent_folder

    folder = agent_folder(spec, workdir, registry, require_signed, option="AGENT_SPEC")
    manifest = load_manifest(folder / "agent.toml")
    name = robot or (manifest.embodiment.robot if manifest.embodiment is not None else None)
    return agent_node(manifest, folder, None if name is None else get_robot(name))


@ros2_app.command()
def node(
    agent_spec: str = typer.Argument(..., metavar="AGENT_SPEC",
                                     help="an agent folder, .agent archive, NAME or NAME@VERSION from the registry, or 'ik'"),
    robot: Optional[str] = typer.Option(None, "--robot", metavar="NAME_OR_FILE",
                                        help="the robot file (a name or a robot.toml); default: the agent's "
                                             "embodiment. Needed for 'ik'"),
    namespace: str = typer.Option("", "--namespace", metavar="NS", help="prefixes every topic (e.g. /arm1)"),
    remap: list[str] = typer.Option([], "--remap", metavar="PORT:=TOPIC",
                                    help="subscribe or publish PORT on TOPIC (joint_states:=TOPIC for the "
                                         "JointState topic); a computed input remapped is subscribed"),
    name: Optional[str] = typer.Option(None, "--name", help="the node's name (default: the agent's name, or 'ik')"),
    stale_after: Optional[float] = typer.Option(None, "--stale-after", metavar="SECONDS", parser=decimal_number(),
                                                help="drop observations older than this (default: 3 periods of "
                                                     "the agent's rate)"),
    event_driven: bool = typer.Option(False, "--event-driven",
                                      help="compute a command on every valid JointState instead of on the timer"),
    use_sim_time: bool = typer.Option(False, "--use-sim-time", help="run on /clock (ROS 2's use_sim_time)"),
    stack: Optional[Path] = typer.Option(None, "--stack", metavar="STACK",
                                         help="run the node AGENT_SPEC of this stack file in the lockstep of "
                                              "`runtime run STACK --transport ros2 --external AGENT_SPEC`"),
    registry: RegistryOption = None,
    require_signed: RequireSignedOption = False,
) -> None:
    """Run an installed agent (or the IK module) as a ROS 2 node until SIGINT or SIGTERM."""
    check_rclpy("runtime ros2 node")
    if stack is not None:  # a node of a stack, driven by its run's coordinator over ROS 2
        from agentpkg.runtime.transport.bus import ROS2_ENDPOINT
        from agentpkg.runtime.transport.node_process import run_node

        run_node(str(stack), agent_spec, [], [ROS2_ENDPOINT])
        return
    from agentpkg.runtime.ros2.plan import plan_node

    if namespace and not namespace.startswith("/"):
        namespace = "/" + namespace
    with tempfile.TemporaryDirectory(prefix="runtime-ros2-") as tmp:
        spec, controller = _load(agent_spec, robot, Path(tmp), registry, require_signed)
        try:
            plan = plan_node(spec, list(remap), stale_after, name, namespace)
        except InterfaceMismatch as error:
            report_error(error)
            raise typer.Exit(MAPPING_REFUSED) from None
    from agentpkg.runtime.ros2.agent_node import NodeOptions, run

    def ready(line: str) -> None:
        print(line, flush=True)

    run(plan, controller, NodeOptions(name or spec.name, namespace, event_driven, use_sim_time), ready)
    sys.stdout.flush()


import_commands("agentpkg.runtime.cli", SUBCOMMANDS)

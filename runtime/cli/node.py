"""`runtime node NODE stack.toml`: run one node of a stack on its own, for a stack spread over hosts."""
from __future__ import annotations

from pathlib import Path

import typer

from manifests.stack import WORLD, load_stack
from runtime.cli.app import app
from runtime.transport.node_process import run_node
from runtime.transport.zenoh_session import DEFAULT_PORT


@app.command()
def node(
    name: str = typer.Argument(..., help=f"the node to run ('{WORLD}' or a name under [nodes])"),
    stack: Path = typer.Argument(..., help="the stack file (the same one the coordinator runs)"),
    connect: list[str] = typer.Option([], "--connect", help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.5:7447"),
    listen: list[str] = typer.Option([], "--listen", help="also listen here (this process becomes a Zenoh router)"),
    gui: bool = typer.Option(False, "--gui", help="show the PyBullet GUI (the world only)"),
    parent: int | None = typer.Option(None, "--parent", hidden=True, help="exit when this process is gone"),
) -> None:
    """Run one node; it waits for the run's coordinator (`runtime run --transport zenoh`) to drive it."""
    if not connect and not listen:
        spec = load_stack(stack)[0].nodes.get(name)
        # the stack file may say where this node connects; else the default port on this machine
        connect = [spec.endpoint if spec is not None and spec.endpoint else f"tcp/127.0.0.1:{DEFAULT_PORT}"]
    run_node(str(stack), name, list(listen), list(connect), parent_pid=parent, gui=gui)

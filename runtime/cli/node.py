"""`runtime node NODE stack.toml`: run one node of a stack on its own, for a stack spread over hosts."""
from __future__ import annotations

from pathlib import Path

import typer

from agentpkg.client.cli.options import whole_number
from agentpkg.runtime.cli.app import app

# manifests.stack.WORLD and runtime.transport.zenoh_session.DEFAULT_PORT, for the help text and the
# default endpoint; not imported from there because those load numpy and zenoh
# (tests/test_cli_startup.py checks that they agree)
WORLD = "world"
DEFAULT_PORT = 7447


@app.command()
def node(
    name: str = typer.Argument(..., help=f"the node to run ('{WORLD}' or a name under [nodes])"),
    stack: Path = typer.Argument(..., help="the stack file (the same one the coordinator runs)"),
    connect: list[str] = typer.Option([], "--connect", help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.5:7447"),
    listen: list[str] = typer.Option([], "--listen", help="also listen here (this process becomes a Zenoh router)"),
    gui: bool = typer.Option(False, "--gui", help="show the PyBullet GUI (the world only)"),
    parent: int | None = typer.Option(None, "--parent", hidden=True, parser=whole_number(), help="exit when this process is gone"),
) -> None:
    """Run one node; it waits for the run's coordinator (`runtime run --transport zenoh`) to drive it."""
    from agentpkg.manifests.stack import load_stack
    from agentpkg.runtime.transport.node_process import run_node

    if not connect and not listen:
        spec = load_stack(stack)[0].nodes.get(name)
        # the stack file may say where this node connects; else the default port on this machine
        connect = [spec.endpoint if spec is not None and spec.endpoint else f"tcp/127.0.0.1:{DEFAULT_PORT}"]
    run_node(str(stack), name, list(listen), list(connect), parent_pid=parent, gui=gui)

"""`agentpkg list`: the agents installed in the local store."""
from __future__ import annotations

import typer
from rich.table import Table

from client.cli.app import app
from client.cli.output import console, print_json
from client.store import list_installed


@app.command(name="list")
def list_command(json_out: bool = typer.Option(False, "--json", help="print the installed agents as JSON")) -> None:
    """List installed agents."""
    agents = list_installed()
    if json_out:
        print_json([a.to_dict() for a in agents])
        return
    if not agents:
        console.print("no agents installed (`agentpkg install NAME`)")
        return
    table = Table()
    for column in ("name", "version", "sha256", "path"):
        table.add_column(column)
    for agent in agents:
        table.add_row(agent.name, agent.version, agent.sha256[:12], str(agent.path))
    console.print(table)

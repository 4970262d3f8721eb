"""`agentpkg list`: the agents installed in the local store."""
from __future__ import annotations

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.output import console, print_json, safe_text


@app.command(name="list")
def list_command(json_out: bool = typer.Option(False, "--json", help="print the installed agents as JSON")) -> None:
    """List installed agents."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client.store import list_installed

    agents = list_installed()
    if json_out:
        print_json([a.to_dict() for a in agents])
        return
    if not agents:
        console.print("no agents installed (`agentpkg install NAME`)")
        return
    from rich.table import Table  # only for a table: `--json` and an empty answer need none

    table = Table()
    for column in ("name", "version", "kind", "sha256", "path"):
        table.add_column(column)
    for agent in agents:
        # the install marker's fields are package text: shown as text, never as markup or escape codes
        table.add_row(safe_text(agent.name), safe_text(agent.version), safe_text(agent.kind),
                      safe_text(agent.sha256[:12]), safe_text(agent.path))
    console.print(table)

"""`agentpkg search [TEXT] [--level] [--robot] [--goal] [--action] [--observation] [--kind]`: find agents."""
from __future__ import annotations

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption
from agentpkg.client.cli.output import console, print_json, safe_text


@app.command()
def search(
    text: str | None = typer.Argument(None, help="text in the name or description"),
    level: str | None = typer.Option(None, "--level", help="high or low"),
    robot: str | None = typer.Option(None, "--robot", help="the embodiment's robot, e.g. ur5e"),
    goal: str | None = typer.Option(None, "--goal", help="a goal port of this type, e.g. position3d"),
    action: str | None = typer.Option(None, "--action", help="an action port of this type, e.g. joint_velocities"),
    observation: str | None = typer.Option(None, "--observation", help="an observation port of this type"),
    kind: str | None = typer.Option(None, "--kind", help="packages of this kind (agent)"),
    json_out: bool = typer.Option(False, "--json", help="print the hits as JSON"),
    registry_choice: RegistryOption = None,
) -> None:
    """Search the registry by name, level, robot and port types."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client.registry import open_registry

    with open_registry(registry=registry_choice) as registry:
        hits = registry.search(text, level=level, robot=robot, goal=goal, action=action, observation=observation,
                               kind=kind)
    if json_out:
        print_json(hits)
        return
    if not hits:
        console.print("no agents match")
        return
    from rich.table import Table  # only for a table: `--json` and an empty answer need none

    table = Table()
    for column in ("name", "version", "level", "robot", "learned from", "description"):
        table.add_column(column)
    for hit in hits:
        # a registry's answer is someone else's text: shown as text, never as markup or escape codes
        table.add_row(*(safe_text(hit.get(key)) for key in ("name", "version", "level", "robot")),
                      safe_text(learned_from(hit)), safe_text(hit.get("description")))
    console.print(table)


def learned_from(hit: dict) -> str:
    """What an agent learned from (`training.method`), "not recorded" where its manifest does not say (an
    older manifest, an export that cannot tell, an older registry's answer); "-" for a composite."""
    if hit.get("kind") == "stack":
        return "-"
    return hit.get("training_method") or "not recorded"

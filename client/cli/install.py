"""`agentpkg install NAME[@REQ]...`: resolve, download (cached, digest-checked) and install."""
from __future__ import annotations

import typer
from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TransferSpeedColumn

from client.cli.app import app
from client.cli.errors import err_console
from client.cli.output import console, print_json
from client.registry import open_registry


@app.command()
def install(
    requirements: list[str] = typer.Argument(..., help="NAME, NAME@1.2.3, NAME@^1.2 or 'NAME@>=1,<2'"),
    json_out: bool = typer.Option(False, "--json", help="print what was installed as JSON"),
) -> None:
    """Install agents into the local store (the highest non-yanked version that matches)."""
    done = []
    progress = Progress(TextColumn("{task.description}"), BarColumn(), DownloadColumn(), TransferSpeedColumn(),
                        console=err_console, transient=True, disable=json_out)
    with open_registry() as registry, progress:
        for requirement in requirements:
            task = progress.add_task(f"{requirement}", total=None)
            agent = registry.install(requirement, lambda got, total, t=task: progress.update(t, completed=got,
                                                                                            total=total or None))
            progress.remove_task(task)
            done.append(agent)
    if json_out:
        print_json([a.to_dict() for a in done])
        return
    for agent in done:
        console.print(f"installed {agent.name} {agent.version} -> {agent.path}  (sha256 {agent.sha256[:12]}...)")

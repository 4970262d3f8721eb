"""`agentpkg install NAME[@REQ]...`: resolve, download (cached, digest-checked) and install."""
from __future__ import annotations

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.errors import err_console
from agentpkg.client.cli.options import OfflineOption, RegistryOption, RequireSignedOption
from agentpkg.client.cli.output import console, print_json, safe_text


@app.command()
def install(
    requirements: list[str] = typer.Argument(..., help="NAME, NAME@1.2.3, NAME@^1.2 or 'NAME@>=1,<2'"),
    json_out: bool = typer.Option(False, "--json", help="print what was installed as JSON"),
    registry: RegistryOption = None,
    offline: OfflineOption = False,
    require_signed: RequireSignedOption = False,
) -> None:
    """Install agents into the local store (the highest non-yanked version that matches)."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TransferSpeedColumn

    from agentpkg.client.registry import open_registry

    done = []
    progress = Progress(TextColumn("{task.description}"), BarColumn(), DownloadColumn(), TransferSpeedColumn(),
                        console=err_console, transient=True,
                        disable=json_out or not err_console.is_terminal)  # no bars into pipes and logs
    notes: list[str] = []  # yanked pins, offline fallbacks: to stderr once the progress bars are gone
    try:
        with open_registry(registry=registry, offline=offline or None, notify=notes.append) as opened, progress:
            where = "the store and the cache (offline)" if opened.backend is None else opened.location
            for requirement in requirements:
                task = progress.add_task(f"{requirement}", total=None)
                # called only while this install runs, so `task` is still this requirement's
                agent = opened.install(requirement, lambda got, total: progress.update(task, completed=got,
                                                                                        total=total or None),
                                       require_signed=require_signed or None)
                progress.remove_task(task)
                done.append(agent)
    finally:
        for note in notes:
            err_console.print(safe_text(note, markup=False), markup=False, highlight=False)
    if json_out:
        print_json([{**a.to_dict(), "registry": where} for a in done])
        return
    for agent in done:
        signed = "" if agent.signer == "unsigned" else f", signed by {agent.signer}"
        console.print(f"installed {agent.name} {agent.version} -> {agent.path}  "
                      f"(sha256 {agent.sha256[:12]}...{signed})",
                      markup=False, soft_wrap=True)
    console.print(f"registry: {where}", markup=False, soft_wrap=True)

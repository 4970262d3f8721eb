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
    """Install agents or composites into the local store (the highest non-yanked version that matches); a
    composite comes with every package it pins."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TransferSpeedColumn

    from agentpkg.client.dependencies import install_closure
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
                # a composite comes with every package it pins (client/dependencies.py)
                closure = install_closure(opened, requirement, lambda got, total: progress.update(
                    task, completed=got, total=total or None), require_signed=require_signed or None)
                progress.remove_task(task)
                done.append(closure)
                notes += closure.notes
    finally:
        for note in notes:
            err_console.print(safe_text(note, markup=False), markup=False, highlight=False)
    if json_out:
        print_json([{**c.root.to_dict(), "registry": where,
                     **({"dependencies": [a.to_dict() for a in c.added[1:]]} if c.root.kind != "agent" else {})}
                    for c in done])
        return
    for closure in done:
        agent = closure.root
        signed = "" if agent.signer == "unsigned" else f", signed by {agent.signer}"
        kind = "" if agent.kind == "agent" else f" ({agent.kind})"
        console.print(f"installed {agent.name} {agent.version}{kind} -> {agent.path}  "
                      f"(sha256 {agent.sha256[:12]}...{signed})",
                      markup=False, soft_wrap=True)
        if agent.kind != "agent" and len(closure.added) == 1:
            console.print("  it pins no packages (its nodes are logic nodes)", markup=False, soft_wrap=True)
        elif agent.kind != "agent":
            fresh = sum(a.fresh for a in closure.added[1:])
            console.print(f"  with {len(closure.added) - 1} pinned packages ({fresh} added, "
                          f"{len(closure.added) - 1 - fresh} already installed):", markup=False, soft_wrap=True)
            for added in closure.added[1:]:
                got = added.installed
                console.print(f"  {'  ' * (added.depth - 1)}{'+' if added.fresh else '='} {got.name} {got.version}"
                              f"{'' if got.kind == 'agent' else ' (' + got.kind + ')'}  for {added.needed_by}",
                              markup=False, soft_wrap=True)
    console.print(f"registry: {where}", markup=False, soft_wrap=True)

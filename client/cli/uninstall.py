"""`agentpkg uninstall NAME[@VERSION]`: remove installed versions, keeping what installed composites need."""
from __future__ import annotations

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.output import console, print_json, safe_text


@app.command()
def uninstall(
    ref: str = typer.Argument(..., help="NAME (every installed version) or NAME@VERSION"),
    with_dependencies: bool = typer.Option(False, "--with-dependencies",
                                           help="also remove what a composite pinned, unless another installed "
                                                "composite still needs it"),
    force: bool = typer.Option(False, "--force", help="remove it although an installed composite pins it"),
    json_out: bool = typer.Option(False, "--json", help="print what was removed and kept as JSON"),
) -> None:
    """Remove a package from the local store; refused while an installed composite needs it."""
    from agentpkg.client.dependencies import uninstall as remove
    from agentpkg.manifests.errors import ConfigError
    from agentpkg.manifests.identifiers import check_agent_name
    from agentpkg.manifests.semver import version_problem

    name, _, version = ref.partition("@")
    try:
        check_agent_name(name, "name")
    except ValueError as error:
        raise ConfigError(f"uninstall: {error}", hint="Give NAME or NAME@VERSION (an exact version).") from None
    if version and version_problem(version) is not None:
        raise ConfigError(f"uninstall: '{version[:40]}' is not an exact version: {version_problem(version)}",
                          hint="Give NAME (every installed version) or NAME@VERSION, e.g. low_reach_ur5e@1.2.0.")
    result = remove(name, version or None, with_dependencies=with_dependencies, force=force)
    if json_out:
        print_json({"removed": result.removed, "kept": [{"package": p, "needed_by": who} for p, who in result.kept]})
        return
    for removed in result.removed:
        console.print(safe_text(f"removed {removed}", markup=False), markup=False)
    for package, who in result.kept:
        console.print(safe_text(f"kept {package}: still needed by {', '.join(who)}", markup=False), markup=False)

"""`agentpkg yank NAME@VERSION --reason TEXT [--undo]`: hide a version from version ranges."""
from __future__ import annotations

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption
from agentpkg.client.cli.output import console, print_json, safe_text
from agentpkg.manifests.errors import AgentpkgError


@app.command()
def yank(
    ref: str = typer.Argument(..., help="NAME@VERSION (exact)"),
    reason: str | None = typer.Option(None, "--reason", help="why (shown to users who pin it)"),
    undo: bool = typer.Option(False, "--undo", help="unyank: let version ranges pick it again"),
    json_out: bool = typer.Option(False, "--json", help="print the version as JSON"),
    registry: RegistryOption = None,
) -> None:
    """Yank a version: exact pins still install it, ranges never pick it."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client.registry import open_registry
    from agentpkg.manifests.semver import Requirement

    wanted = Requirement.parse(ref)
    if wanted.exact is None:
        raise AgentpkgError(f"yank takes NAME@VERSION with an exact version, not '{ref}'",
                            hint="e.g. agentpkg yank low_reach_ur5e@1.2.0 --reason 'wrong joint limits'")
    with open_registry(registry=registry) as opened:
        found = opened.yank(wanted.name, wanted.exact, reason, undo)
        where = opened.location
    if json_out:
        print_json({**found, "registry": where})
        return
    if undo:
        console.print(f"unyanked {found['name']} {found['version']} (registry: {where})", markup=False, soft_wrap=True)
    else:
        console.print(f"yanked {found['name']} {found['version']}: {safe_text(found['yank_reason'], markup=False)} (registry: {where})",
                      markup=False, soft_wrap=True)

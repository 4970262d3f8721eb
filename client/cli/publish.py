"""`agentpkg publish DIR|FILE`: verify, pack (streamed into a temp file), and upload to the registry."""
from __future__ import annotations

from pathlib import Path

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption
from agentpkg.client.cli.output import console, print_json


@app.command()
def publish(
    source: Path = typer.Argument(..., help="an agent folder (holding agent.toml) or an .agent archive"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
    sign: bool = typer.Option(False, "--sign", help="sign it with your key (`agentpkg key generate`, `key register`)"),
    registry: RegistryOption = None,
) -> None:
    """Publish an agent version (verified here and again by the registry)."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client.registry import open_registry

    with open_registry(registry=registry) as opened:
        result = opened.publish(source, sign=sign)
        where = opened.location
    if json_out:
        print_json({**result.__dict__, "registry": where})
        return
    verb = "published" if result.created else "already published (identical bytes, nothing to do):"
    console.print(f"{verb} {result.name} {result.version} to {where}", markup=False, soft_wrap=True)
    console.print(f"size {result.size:,} bytes  sha256 {result.sha256}", soft_wrap=True)
    if result.signer:
        console.print(f"signed with key {result.signer}", soft_wrap=True)

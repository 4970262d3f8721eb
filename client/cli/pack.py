"""`agentpkg pack DIR [-o FILE]`: verify an agent folder, then write its reproducible archive."""
from __future__ import annotations

from pathlib import Path

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.output import console, print_json


@app.command()
def pack(
    folder: Path = typer.Argument(..., help="the agent folder (holding agent.toml)"),
    output: Path | None = typer.Option(None, "--output", "-o", help="archive path or folder"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """Verify an agent folder and write its archive (same files, same bytes)."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client.package import pack_folder

    result = pack_folder(folder, output)
    if json_out:
        print_json({"path": str(result.path), "name": result.manifest.name, "version": result.manifest.version,
                    "size": result.size, "sha256": result.sha256})
        return
    console.print(f"packed {result.manifest.name} {result.manifest.version} -> {result.path}")
    console.print(f"size {result.size:,} bytes  sha256 {result.sha256}")

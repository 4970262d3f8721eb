"""`agentpkg verify PATH`: every package check on a folder or archive, every problem listed, then any warnings."""
from __future__ import annotations

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.output import console, print_json, safe_text


@app.command()
def verify(
    path: str = typer.Argument(..., help="an agent folder or an .agent archive"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """Check the manifest, digests and the ONNX graph against the declared ports."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client.package import verify_path

    package, verified = verify_path(path)
    m = verified.manifest
    if json_out:
        print_json({"ok": True, "name": m.name, "version": m.version, "sha256": package.archive_sha256,
                    "files": sorted(package.files), "warnings": verified.warnings})
        return
    for warning in verified.warnings:  # package text: shown inert
        console.print(f"[yellow]warning:[/yellow] {safe_text(warning)}")
    console.print(f"[green]ok[/green] {m.name} {m.version}: manifest valid, {len(package.files)} files"
                  f"{', digests match' if package.archive_sha256 else ''}, ONNX graph matches the ports and runs")

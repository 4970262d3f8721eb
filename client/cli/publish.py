"""`agentpkg publish DIR|FILE`: verify, pack (streamed into a temp file), and upload to the registry."""
from __future__ import annotations

from pathlib import Path

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption
from agentpkg.client.cli.output import console, print_json


@app.command()
def publish(
    source: Path = typer.Argument(..., help="an agent folder (holding agent.toml), an .agent archive, or a stack "
                                            "file with a [package] table (a composite)"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
    sign: bool = typer.Option(False, "--sign", help="sign it with your key (`agentpkg key generate`, `key register`)"),
    registry: RegistryOption = None,
) -> None:
    """Publish an agent version or a composite stack (verified here and again by the registry)."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (pydantic models, the registry) would make every one of them slow to start
    from agentpkg.client.registry import open_registry

    with open_registry(registry=registry) as opened:
        # a stack file is checked and pinned by the runtime, found by kind (runtime/composite/pack.py)
        upload = _packed_stack(source, registry) if source.suffix == ".toml" and source.is_file() else source
        result = opened.publish(upload, sign=sign)
        where = opened.location
    if json_out:
        print_json({**result.__dict__, "registry": where})
        return
    verb = "published" if result.created else "already published (identical bytes, nothing to do):"
    console.print(f"{verb} {result.name} {result.version} to {where}", markup=False, soft_wrap=True)
    console.print(f"size {result.size:,} bytes  sha256 {result.sha256}", soft_wrap=True)
    if result.signer:
        console.print(f"signed with key {result.signer}", soft_wrap=True)


def _packed_stack(source: Path, registry: str | None) -> bytes:
    """The archive of a composite's stack file, by the packer installed for the `stack` kind."""
    from importlib.metadata import entry_points

    from agentpkg.manifests.errors import ConfigError

    found = [ep for ep in entry_points(group="agentpkg.packers") if ep.name == "stack"]
    if not found:
        raise ConfigError(f"{source}: publishing a stack file needs the runtime, which packs composites",
                          hint="Install agentpkg with its runtime (`pip install agentpkg`).")
    return found[0].load()(source, registry=registry)
